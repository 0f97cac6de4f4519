//! Smooth camera trajectories like those of real RGB-D sequences (the REFRESH camera
//! follows recorded BundleFusion trajectories, paper section 5): hand-held (a sum of
//! low-frequency sinusoids plus a little shake), robot (planar, no roll) and pan-tilt
//! (fixed position, sweeping view). The camera looks at a moving target, so its
//! rotation is smooth too. Per-frame motion at 30 frames/s stays within a few
//! centimetres and a few degrees.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::camera::Se3;

/// One sinusoid `amp · sin(2π f τ + phase)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SinTerm {
    /// Amplitude (metres or radians).
    pub amp: f64,
    /// Frequency, Hz.
    pub freq_hz: f64,
    /// Phase, radians.
    pub phase: f64,
}

impl SinTerm {
    fn random(rng: &mut ChaCha8Rng, amp: (f64, f64), freq_hz: (f64, f64)) -> Self {
        Self {
            amp: rng.random_range(amp.0..=amp.1),
            freq_hz: rng.random_range(freq_hz.0..=freq_hz.1),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }

    #[inline]
    fn at(&self, time_s: f64) -> f64 {
        self.amp * (std::f64::consts::TAU * self.freq_hz * time_s + self.phase).sin()
    }
}

fn sum(terms: &[SinTerm], time_s: f64) -> f64 {
    terms.iter().map(|t| t.at(time_s)).sum()
}

#[cfg(test)]
fn bound(terms: &[SinTerm]) -> f64 {
    terms.iter().map(|t| t.amp.abs()).sum()
}

/// How the camera is carried.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CameraRig {
    /// Hand-held: 6-DoF wander with shake and roll.
    HandHeld,
    /// On a wheeled robot: planar motion at a fixed height, no roll.
    Robot,
    /// On a pan-tilt head: rotation only.
    PanTilt,
}

/// A smooth camera trajectory in world coordinates (z up, metres, seconds).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CameraPath {
    /// The rig.
    pub rig: CameraRig,
    base: Vector3<f64>,
    position: [Vec<SinTerm>; 3],
    target_base: Vector3<f64>,
    target: [Vec<SinTerm>; 3],
    roll: Vec<SinTerm>,
    /// Hand-held turns about the camera's own x, y, z axes (radians), empty unless
    /// [`CameraPath::with_handheld_turns`] added them.
    turns: [Vec<SinTerm>; 3],
    /// Hand-held sway of the camera centre per world axis (metres), likewise.
    sway: [Vec<SinTerm>; 3],
}

/// Where the camera may be and where it should look.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CameraZone {
    /// Mean camera position.
    pub base: Vector3<f64>,
    /// Largest excursion from `base` per axis the trajectory may make.
    pub reach: Vector3<f64>,
    /// Mean point looked at.
    pub look_at: Vector3<f64>,
}

impl CameraPath {
    /// A random trajectory of a random rig inside `zone`; `intensity` scales speeds
    /// (1 = typical hand-held recording).
    pub(crate) fn random(rng: &mut ChaCha8Rng, zone: &CameraZone) -> Self {
        let r = rng.random_range(0.0..1.0);
        let rig = if r < 0.6 {
            CameraRig::HandHeld
        } else if r < 0.85 {
            CameraRig::Robot
        } else {
            CameraRig::PanTilt
        };
        let intensity = rng.random_range(0.5..1.6);
        let mut base = zone.base;
        let mut position: [Vec<SinTerm>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut target: [Vec<SinTerm>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut roll = Vec::new();
        let slow = (0.03, 0.16);
        match rig {
            CameraRig::HandHeld => {
                for (axis, terms) in position.iter_mut().enumerate() {
                    let share = if axis == 2 { 0.25 } else { 0.45 };
                    for _ in 0..2 {
                        terms.push(SinTerm::random(rng, (0.0, zone.reach[axis] * share), slow));
                    }
                    // Hand shake: millimetres at a few hertz.
                    terms.push(SinTerm::random(
                        rng,
                        (0.0005, 0.003 * intensity),
                        (1.0, 3.0),
                    ));
                }
                roll.push(SinTerm::random(rng, (0.0, 0.07), (0.03, 0.2)));
                roll.push(SinTerm::random(rng, (0.0, 0.004 * intensity), (1.0, 2.5)));
            }
            CameraRig::Robot => {
                base.z = rng.random_range(0.3..1.1);
                for (axis, terms) in position.iter_mut().enumerate().take(2) {
                    for _ in 0..2 {
                        terms.push(SinTerm::random(rng, (0.0, zone.reach[axis] * 0.45), slow));
                    }
                }
                // Small bumps of the floor.
                position[2].push(SinTerm::random(rng, (0.0, 0.002 * intensity), (0.8, 2.0)));
            }
            CameraRig::PanTilt => {}
        }
        let sweep = match rig {
            CameraRig::PanTilt => 1.6,
            _ => 1.0,
        };
        let lateral = rng.random_range(0.3..1.4) * sweep;
        target[0].push(SinTerm::random(rng, (0.2 * lateral, lateral), slow));
        target[0].push(SinTerm::random(rng, (0.0, 0.3 * lateral), (0.1, 0.3)));
        target[1].push(SinTerm::random(rng, (0.0, 0.6), slow));
        let vertical = if rig == CameraRig::Robot { 0.15 } else { 0.5 };
        target[2].push(SinTerm::random(rng, (0.0, vertical), slow));
        target[2].push(SinTerm::random(rng, (0.0, 0.2 * vertical), (0.1, 0.3)));
        // Speed: scale every frequency by the intensity.
        for terms in position.iter_mut().chain(target.iter_mut()) {
            for t in terms.iter_mut() {
                if t.freq_hz < 0.5 {
                    t.freq_hz *= intensity;
                }
            }
        }
        let mut target_base = zone.look_at;
        if rig == CameraRig::Robot {
            target_base.z = base.z + rng.random_range(-0.2..0.4);
        }
        Self {
            rig,
            base,
            position,
            target_base,
            target,
            roll,
            turns: Default::default(),
            sway: Default::default(),
        }
    }

    /// This path with the turns and sway of a camera held in the hand (drawn from `rng`
    /// alone): about the camera's own axes, 0.3-1.2 Hz, so that at 30 frames/s a frame
    /// turns up to about 4° (1.5° on average) and moves up to about 5 cm, as hand-held
    /// recordings do (TUM fr1: 2.5-3.4° a frame).
    pub(crate) fn with_handheld_turns(mut self, rng: &mut ChaCha8Rng) -> Self {
        for axis in 0..3 {
            // Roll (about the optical axis) is the smallest of a held camera's turns.
            let amp = if axis == 2 { 0.1 } else { 0.22 };
            self.turns[axis].push(SinTerm::random(rng, (0.02, amp), (0.3, 1.2)));
            self.turns[axis].push(SinTerm::random(rng, (0.0, 0.3 * amp), (1.2, 2.5)));
            self.sway[axis].push(SinTerm::random(rng, (0.0, 0.05), (0.3, 1.5)));
        }
        self
    }

    /// Camera centre in the world at `time_s`.
    pub(crate) fn position(&self, time_s: f64) -> Vector3<f64> {
        Vector3::new(
            self.base.x + sum(&self.position[0], time_s) + sum(&self.sway[0], time_s),
            self.base.y + sum(&self.position[1], time_s) + sum(&self.sway[1], time_s),
            self.base.z + sum(&self.position[2], time_s) + sum(&self.sway[2], time_s),
        )
    }

    /// Per-axis bound of `|position(τ) - base|` over all times.
    #[cfg(test)]
    pub(crate) fn reach(&self) -> Vector3<f64> {
        Vector3::new(
            bound(&self.position[0]) + bound(&self.sway[0]),
            bound(&self.position[1]) + bound(&self.sway[1]),
            bound(&self.position[2]) + bound(&self.sway[2]),
        )
    }

    /// The mean camera position.
    #[cfg(test)]
    pub(crate) fn base(&self) -> Vector3<f64> {
        self.base
    }

    /// Pose of the optical frame (x right, y down, z forward) in the world at `time_s`.
    pub(crate) fn world_from_camera(&self, time_s: f64) -> Se3 {
        let eye = self.position(time_s);
        let look = Vector3::new(
            self.target_base.x + sum(&self.target[0], time_s),
            self.target_base.y + sum(&self.target[1], time_s),
            self.target_base.z + sum(&self.target[2], time_s),
        );
        let mut forward = look - eye;
        if forward.norm() < 1e-6 {
            forward = Vector3::y();
        }
        let forward = forward.normalize();
        let up = Vector3::z();
        let mut right = forward.cross(&up);
        if right.norm() < 1e-6 {
            right = Vector3::x();
        }
        let right = right.normalize();
        let down = forward.cross(&right);
        let r = Matrix3::from_columns(&[right, down, forward]);
        let roll = sum(&self.roll, time_s);
        let turn = |axis: usize| sum(&self.turns[axis], time_s);
        let rot = Rotation3::from_matrix_unchecked(r)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
            * Rotation3::from_euler_angles(turn(0), turn(1), turn(2));
        Se3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn zone() -> CameraZone {
        CameraZone {
            base: Vector3::new(0.0, -2.0, 1.4),
            reach: Vector3::new(0.6, 0.5, 0.2),
            look_at: Vector3::new(0.0, 1.5, 1.0),
        }
    }

    #[test]
    fn per_frame_motion_is_like_a_real_rgbd_recording() {
        // Proves the trajectories are smooth and bounded: at 30 frames/s no pair moves
        // more than 6 cm or turns more than 5 degrees, and the camera does move.
        for seed in 0..40 {
            let path = CameraPath::random(&mut ChaCha8Rng::seed_from_u64(seed), &zone());
            let mut total = 0.0;
            for i in 0..300 {
                let a = path.world_from_camera(i as f64 / 30.0);
                let b = path.world_from_camera((i + 1) as f64 / 30.0);
                let rel = b.inverse() * a;
                let dt = rel.translation.vector.norm();
                let da = rel.rotation.angle().to_degrees();
                assert!(dt < 0.06, "seed {seed} frame {i}: {dt} m");
                assert!(da < 5.0, "seed {seed} frame {i}: {da} deg");
                total += dt + da.to_radians();
            }
            assert!(total > 0.05, "seed {seed} does not move");
        }
    }

    #[test]
    fn handheld_turns_turn_like_a_handheld_recording() {
        // Proves the hand-held turns reach real hand-held motion (TUM fr1: 2.5-3.4° a
        // frame) without leaving it: at 30 frames/s the mean turn a frame is 0.8-2.5°,
        // at least 5 % of the frames turn more than 2.5°, none more than 6° or 6 cm.
        let (mut turns, mut over) = (Vec::new(), 0);
        for seed in 0..40 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let path = CameraPath::random(&mut rng, &zone()).with_handheld_turns(&mut rng);
            for i in 0..150 {
                let a = path.world_from_camera(i as f64 / 30.0);
                let b = path.world_from_camera((i + 1) as f64 / 30.0);
                let rel = b.inverse() * a;
                let da = rel.rotation.angle().to_degrees();
                assert!(da < 6.0, "seed {seed} frame {i}: {da} deg");
                assert!(rel.translation.vector.norm() < 0.06);
                over += usize::from(da > 2.5);
                turns.push(da);
            }
        }
        let mean = turns.iter().sum::<f64>() / turns.len() as f64;
        assert!((0.8..2.5).contains(&mean), "mean turn {mean} deg");
        assert!(
            over * 20 >= turns.len(),
            "{over} of {} above 2.5 deg",
            turns.len()
        );
    }

    #[test]
    fn optical_frame_is_right_down_forward_and_stays_in_reach() {
        // Proves the look-at convention (z toward the target, y pointing down) and that
        // reach() bounds the position.
        let path = CameraPath::random(&mut ChaCha8Rng::seed_from_u64(5), &zone());
        for i in 0..100 {
            let tau = i as f64 * 0.37;
            let pose = path.world_from_camera(tau);
            let down = pose.rotation * Vector3::y();
            assert!(down.z < 0.0, "y axis must point down");
            let p = path.position(tau) - path.base();
            let reach = path.reach();
            for a in 0..3 {
                assert!(p[a].abs() <= reach[a] + 1e-12);
            }
        }
    }
}
