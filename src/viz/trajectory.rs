//! The camera trajectory shown at `world/camera`: the per-pair camera motions C1 of the
//! paper (section 3, eq. 1: `p_{t+1} = C1 · p_t` for a static point in camera coordinates)
//! composed into poses in a world that is frame 0's camera:
//!
//! `world_from_cam(0) = I`, `world_from_cam(t+1) = world_from_cam(t) · C1(t)⁻¹`.

use crate::camera::Se3;

/// Composes camera motions into camera poses, pair by pair.
#[derive(Clone, Debug)]
pub struct CameraTrajectory {
    world_from_cam: Se3,
    /// Frame t+1's stamp of the last pair composed: the stamp the next pair must start at
    /// for the chain to be unbroken.
    next_stamp_ns: Option<u64>,
    /// Pairs whose frame t was not the previous pair's frame t+1.
    gaps: u64,
}

impl Default for CameraTrajectory {
    fn default() -> Self {
        Self::new()
    }
}

impl CameraTrajectory {
    /// A trajectory whose world is the first frame's camera.
    pub fn new() -> Self {
        Self {
            world_from_cam: Se3::identity(),
            next_stamp_ns: None,
            gaps: 0,
        }
    }

    /// The pose of frame t (stamped `stamp0_ns`) before composing its pair, then the pair's
    /// camera motion `cam1_from_cam0` moves the trajectory on to frame t+1 (`stamp1_ns`).
    ///
    /// When frame t is not the previous pair's frame t+1 (a frame was skipped), nothing
    /// relates the two and the last pose is kept: the trajectory stays continuous and
    /// [`CameraTrajectory::gaps`] counts the break.
    pub fn pose_then_advance(
        &mut self,
        stamp0_ns: u64,
        stamp1_ns: u64,
        cam1_from_cam0: &Se3,
    ) -> Se3 {
        if self.next_stamp_ns.is_some_and(|s| s != stamp0_ns) {
            self.gaps += 1;
        }
        let world_from_cam0 = self.world_from_cam;
        self.world_from_cam = world_from_cam0 * cam1_from_cam0.inverse();
        self.next_stamp_ns = Some(stamp1_ns);
        world_from_cam0
    }

    /// The pose of the last frame t+1 composed (identity before any pair).
    pub fn current(&self) -> &Se3 {
        &self.world_from_cam
    }

    /// Breaks in the chain of pairs seen so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

/// `first⁻¹ · world_from_camera`: a pose in some world (e.g. `synth`'s ground truth) as a
/// pose relative to the first frame's camera, the world of every rigidflow recording.
pub fn relative_to_first(first_world_from_camera: &Se3, world_from_camera: &Se3) -> Se3 {
    first_world_from_camera.inverse() * world_from_camera
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    fn pose(k: f64) -> Se3 {
        Se3::from_parts(
            Translation3::new(0.1 * k, -0.05 * k * k, 0.3 * k),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.02 * k, 0.1 * k.sin(), -0.03)),
        )
    }

    #[test]
    fn composing_camera_motions_recovers_the_poses() {
        // Camera motions made from known poses (C1 = cam(t+1)_from_cam(t)) must compose
        // back into those poses relative to frame 0, to rounding.
        let truth: Vec<Se3> = (0..6).map(|k| pose(k as f64)).collect();
        let mut traj = CameraTrajectory::new();
        for t in 0..truth.len() - 1 {
            let c1 = truth[t + 1].inverse() * truth[t];
            let got = traj.pose_then_advance(t as u64, t as u64 + 1, &c1);
            let want = relative_to_first(&truth[0], &truth[t]);
            let d = got.inverse() * want;
            assert!(d.translation.vector.norm() < 1e-12, "pair {t}: {d:?}");
            assert!(d.rotation.angle() < 1e-12, "pair {t}");
        }
        let last = relative_to_first(&truth[0], &truth[5]);
        assert!((traj.current().translation.vector - last.translation.vector).norm() < 1e-12);
        assert_eq!(traj.gaps(), 0);
    }

    #[test]
    fn a_static_point_stays_put_in_the_world() {
        // The defining property of eq. 1: a static world point seen in frame t moves by C1
        // into frame t+1's camera; mapped back through the composed poses it is the same.
        let c1 = pose(1.0);
        let mut traj = CameraTrajectory::new();
        let p_cam0 = Point3::new(0.4, -0.2, 2.5);
        let w0 = traj.pose_then_advance(0, 1, &c1);
        let w1 = *traj.current();
        let p_cam1 = c1 * p_cam0;
        assert!((w0 * p_cam0 - w1 * p_cam1).norm() < 1e-12);
    }

    #[test]
    fn a_skipped_frame_is_counted_and_keeps_the_pose() {
        // Pair (2, 3) after pair (0, 1): the chain is broken; the pose of frame 2 is taken
        // as the last known one and the gap is counted.
        let c1 = pose(1.0);
        let mut traj = CameraTrajectory::new();
        traj.pose_then_advance(0, 1, &c1);
        let before = *traj.current();
        let got = traj.pose_then_advance(2, 3, &c1);
        assert_eq!(got, before);
        assert_eq!(traj.gaps(), 1);
    }
}
