//! The camera trajectory of `/tf`: the pairs' camera motions composed into poses
//! (world = the first frame's camera; [`CameraTrajectory`], paper section 3), each
//! frame's pose given once at the frame's own stamp. Across a break in the chain of pairs
//! (a frame that could not be read) the pose is held: the motion there is unknown.

use crate::camera::Se3;
use crate::viz::CameraTrajectory;

/// Frame poses, pair by pair.
#[derive(Debug, Default)]
pub struct FramePoses {
    trajectory: CameraTrajectory,
    /// Frame t+1's stamp of the last pair: that frame's pose is not given out yet.
    pending_ns: Option<u64>,
}

impl FramePoses {
    /// The poses to write for the pair `stamp_ns` → `stamp_next_ns` with motion
    /// `cam1_from_cam0`, as `(stamp_ns, world_from_cam)`, oldest first: frame t's (and,
    /// after a break, the pose of the frame before it); frame t+1's waits for the next
    /// pair or [`FramePoses::finish`].
    pub fn pair(
        &mut self,
        stamp_ns: u64,
        stamp_next_ns: u64,
        cam1_from_cam0: &Se3,
    ) -> Vec<(u64, Se3)> {
        let mut out = Vec::with_capacity(2);
        if let Some(s) = self.pending_ns.filter(|&s| s < stamp_ns) {
            out.push((s, *self.trajectory.current()));
        }
        out.push((
            stamp_ns,
            self.trajectory
                .pose_then_advance(stamp_ns, stamp_next_ns, cam1_from_cam0),
        ));
        self.pending_ns = Some(stamp_next_ns);
        out
    }

    /// The last frame's pose, once the last pair is in.
    pub fn finish(&mut self) -> Option<(u64, Se3)> {
        let s = self.pending_ns.take()?;
        Some((s, *self.trajectory.current()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A camera moving 1 m forward a pair (C1 moves points 1 m back) is at z = k after
    /// k pairs; a break holds the pose; every frame is given exactly once, in order.
    #[test]
    fn motions_compose_into_poses() {
        let c1 = Se3::from_parts(
            Translation3::new(0.0, 0.0, -1.0),
            UnitQuaternion::identity(),
        );
        let mut t = FramePoses::default();
        let mut poses = Vec::new();
        poses.extend(t.pair(10, 20, &c1));
        poses.extend(t.pair(20, 30, &c1));
        // Frame 40 could not be read: 30 and 50 do not pair.
        poses.extend(t.pair(50, 60, &c1));
        poses.extend(t.finish());
        let z: Vec<(u64, f64)> = poses.iter().map(|(s, p)| (*s, p.translation.z)).collect();
        assert_eq!(z, [(10, 0.0), (20, 1.0), (30, 2.0), (50, 2.0), (60, 3.0)]);
        assert!(t.finish().is_none());
    }
}
