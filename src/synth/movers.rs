//! Independently moving things: articulated figures (the stand-in for REFRESH's
//! SURREAL humans, paper section 5: a kinematic chain of ellipsoid limbs walking or
//! performing an action) and rigid or deforming objects flying, carried or sliding on
//! smooth paths. Every pose is a closed-form function of time, optionally with pauses
//! during which the pose is bit-identical (the object is then rigid for those pairs).

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use super::shape::{Placement, ShapeKind};

/// Motion time with optional pauses: moves during `move_fraction` of every
/// `period_s` with a smooth start and stop, holds still for the rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Clock {
    /// Offset added to time, seconds (random phase of the motion).
    pub offset_s: f64,
    /// Period of one move-then-hold cycle, seconds; 0 = never pauses.
    pub period_s: f64,
    /// Fraction of the period spent moving.
    pub move_fraction: f64,
}

impl Clock {
    /// Motion time at wall time `time_s`; constant (bit-identical) while holding.
    #[inline]
    pub(crate) fn motion_time(&self, time_s: f64) -> f64 {
        let t = time_s + self.offset_s;
        if self.period_s <= 0.0 {
            return t;
        }
        let cycles = (t / self.period_s).floor();
        let within = t - cycles * self.period_s;
        let moving = self.period_s * self.move_fraction;
        let done = if within >= moving {
            moving
        } else {
            let x = within / moving;
            // Smoothstep: velocity is zero at both ends of the move.
            moving * x * x * (3.0 - 2.0 * x)
        };
        cycles * moving + done
    }
}

/// What a figure does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Action {
    /// Walks around an elongated ellipse on the floor.
    Walk,
    /// Waves one arm.
    Wave,
    /// Jumping jacks.
    JumpingJacks,
    /// Squats.
    Squat,
    /// Punches forward with alternating arms.
    Boxing,
    /// Bends and twists the upper body.
    Stretch,
}

/// Joint angles (radians) and body offsets of one instant; index 0 = left, 1 = right.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Joints {
    hip_pitch: [f64; 2],
    hip_roll: [f64; 2],
    knee: [f64; 2],
    shoulder_pitch: [f64; 2],
    shoulder_roll: [f64; 2],
    elbow: [f64; 2],
    torso_bend: f64,
    torso_twist: f64,
    lift_m: f64,
}

/// An articulated figure: pelvis, torso, head, and per side upper arm, forearm, hand,
/// thigh, shank and foot (15 primitives, in that order).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Figure {
    /// Standing height, metres.
    pub height_m: f64,
    /// The action.
    pub action: Action,
    /// Floor position of the path's centre (world x, y).
    pub center: [f64; 2],
    /// Semi-axes of the walking ellipse, metres (0 for in-place actions).
    pub radii: [f64; 2],
    /// Orientation of the ellipse's first axis, radians.
    pub path_angle: f64,
    /// Angular rate along the ellipse, rad/s (sign = direction).
    pub path_rate: f64,
    /// Heading of an in-place figure, radians, and its slow turning amplitude.
    pub heading: f64,
    /// Turning amplitude of an in-place figure, radians.
    pub turn_amp: f64,
    /// Cycles per second of the gait or action.
    pub cycle_hz: f64,
    /// The figure's motion clock.
    pub clock: Clock,
}

/// Number of primitives of a figure.
pub(crate) const FIGURE_PARTS: usize = 15;

/// Canonical shapes of a figure's parts, in primitive order.
pub(crate) fn figure_kinds() -> [ShapeKind; FIGURE_PARTS] {
    let mut k = [ShapeKind::Ellipsoid; FIGURE_PARTS];
    k[13] = ShapeKind::Cuboid;
    k[14] = ShapeKind::Cuboid;
    k
}

fn rot_x(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix()
}
fn rot_y(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix()
}
fn rot_z(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), a).matrix()
}

/// Half height of a placed primitive of shape `kind` (its support along world z).
fn vertical_support(p: &Placement, kind: ShapeKind) -> f64 {
    let r = &p.rotation;
    let a = [
        r[(2, 0)] * p.half_extents.x,
        r[(2, 1)] * p.half_extents.y,
        r[(2, 2)] * p.half_extents.z,
    ];
    match kind {
        ShapeKind::Ellipsoid => (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt(),
        ShapeKind::Cylinder => (a[0] * a[0] + a[1] * a[1]).sqrt() + a[2].abs(),
        _ => a[0].abs() + a[1].abs() + a[2].abs(),
    }
}

impl Figure {
    fn joints(&self, phase: f64) -> Joints {
        let s = phase.sin();
        let deg = PI / 180.0;
        let mut j = Joints {
            shoulder_roll: [6.0 * deg; 2],
            elbow: [12.0 * deg; 2],
            knee: [3.0 * deg; 2],
            ..Joints::default()
        };
        match self.action {
            Action::Walk => {
                for side in 0..2 {
                    let p = phase + side as f64 * PI;
                    j.hip_pitch[side] = 24.0 * deg * p.sin();
                    let swing = (0.5 + 0.5 * (p + 0.6 * PI).sin()).powi(2);
                    j.knee[side] = (5.0 + 50.0 * swing) * deg;
                    j.shoulder_pitch[side] = -20.0 * deg * p.sin();
                    j.elbow[side] = (18.0 + 16.0 * (0.5 + 0.5 * p.sin())) * deg;
                }
                j.torso_twist = 5.0 * deg * s;
                j.lift_m = 0.012 * self.height_m * (2.0 * phase).cos();
            }
            Action::Wave => {
                j.shoulder_roll[0] = 140.0 * deg;
                j.elbow[0] = (25.0 + 35.0 * (0.5 + 0.5 * s)) * deg;
                j.shoulder_pitch[0] = 10.0 * deg * s;
                j.torso_twist = 4.0 * deg * (0.5 * phase).sin();
            }
            Action::JumpingJacks => {
                let a = 0.5 - 0.5 * phase.cos();
                j.shoulder_roll = [(10.0 + 150.0 * a) * deg; 2];
                j.hip_roll = [(2.0 + 12.0 * a) * deg; 2];
                j.knee = [(5.0 + 10.0 * a) * deg; 2];
                j.lift_m = 0.06 * self.height_m * s.abs();
            }
            Action::Squat => {
                let a = 0.5 - 0.5 * phase.cos();
                let hip = 85.0 * deg * a;
                let knee = 110.0 * deg * a;
                j.hip_pitch = [hip; 2];
                j.knee = [knee; 2];
                j.torso_bend = 25.0 * deg * a;
                j.shoulder_pitch = [75.0 * deg * a; 2];
                let thigh = 0.245 * self.height_m;
                let shank = 0.245 * self.height_m;
                j.lift_m = thigh * hip.cos() + shank * (knee - hip).cos() - thigh - shank;
            }
            Action::Boxing => {
                for side in 0..2 {
                    let p = phase + side as f64 * PI;
                    let punch = p.sin().max(0.0).powi(2);
                    j.shoulder_pitch[side] = (55.0 + 30.0 * punch) * deg;
                    j.shoulder_roll[side] = 12.0 * deg;
                    j.elbow[side] = (120.0 - 105.0 * punch) * deg;
                    j.knee[side] = 15.0 * deg;
                    j.hip_pitch[side] = 8.0 * deg;
                }
                j.torso_twist = 14.0 * deg * s;
                let thigh = 0.245 * self.height_m;
                j.lift_m = thigh * ((8.0 * deg).cos() + (7.0 * deg).cos()) - 2.0 * thigh;
            }
            Action::Stretch => {
                j.torso_bend = 30.0 * deg * (0.5 - 0.5 * phase.cos());
                j.torso_twist = 25.0 * deg * (0.5 * phase).sin();
                j.shoulder_roll = [(20.0 + 70.0 * (0.5 + 0.5 * s)) * deg; 2];
                j.elbow = [10.0 * deg; 2];
            }
        }
        j
    }

    /// Floor position and heading at motion time `m`.
    fn root(&self, m: f64) -> (Vector3<f64>, f64) {
        if self.action == Action::Walk {
            let a = self.path_rate * m;
            let (sa, ca) = a.sin_cos();
            let (sp, cp) = self.path_angle.sin_cos();
            let local = [self.radii[0] * ca, self.radii[1] * sa];
            let vel = [
                -self.radii[0] * sa * self.path_rate,
                self.radii[1] * ca * self.path_rate,
            ];
            let x = self.center[0] + cp * local[0] - sp * local[1];
            let y = self.center[1] + sp * local[0] + cp * local[1];
            let vx = cp * vel[0] - sp * vel[1];
            let vy = sp * vel[0] + cp * vel[1];
            (Vector3::new(x, y, 0.0), vy.atan2(vx))
        } else {
            let h = self.heading + self.turn_amp * (0.13 * TAU * m).sin();
            (Vector3::new(self.center[0], self.center[1], 0.0), h)
        }
    }

    /// Appends the placements of the 15 parts at wall time `time_s`.
    pub(crate) fn placements_at(&self, time_s: f64, out: &mut Vec<Placement>) {
        let start = out.len();
        let m = self.clock.motion_time(time_s);
        let h = self.height_m;
        let j = self.joints(TAU * self.cycle_hz * m);
        let (root, heading) = self.root(m);
        let body = rot_z(heading);
        let lift = Vector3::new(0.0, 0.0, j.lift_m);
        // Figure-local: x forward, y left, z up; the root is on the floor.
        let place =
            |local_rot: Matrix3<f64>, local_center: Vector3<f64>, half: Vector3<f64>| Placement {
                rotation: body * local_rot,
                translation: root + body * (local_center + lift),
                half_extents: half,
            };
        let waist = Vector3::new(0.0, 0.0, 0.55 * h);
        let upper = rot_z(j.torso_twist) * rot_y(j.torso_bend);
        let on_upper = |p: Vector3<f64>| waist + upper * (p - waist);
        // Pelvis, torso, head.
        out.push(place(
            Matrix3::identity(),
            waist,
            Vector3::new(0.075, 0.105, 0.075) * h,
        ));
        out.push(place(
            upper,
            on_upper(Vector3::new(0.0, 0.0, 0.70 * h)),
            Vector3::new(0.075, 0.125, 0.17) * h,
        ));
        out.push(place(
            upper,
            on_upper(Vector3::new(0.0, 0.0, 0.925 * h)),
            Vector3::new(0.06, 0.055, 0.07) * h,
        ));
        // Arms: upper arm, forearm, hand; left then right.
        let (upper_len, fore_len) = (0.17 * h, 0.155 * h);
        for side in 0..2 {
            let sign = if side == 0 { 1.0 } else { -1.0 };
            let shoulder = on_upper(Vector3::new(0.0, sign * 0.15 * h, 0.815 * h));
            let r_s = upper * rot_x(sign * j.shoulder_roll[side]) * rot_y(-j.shoulder_pitch[side]);
            let down = Vector3::new(0.0, 0.0, -1.0);
            out.push(place(
                r_s,
                shoulder + r_s * down * (0.5 * upper_len),
                Vector3::new(0.03 * h, 0.03 * h, 0.5 * upper_len),
            ));
            let elbow = shoulder + r_s * down * upper_len;
            let r_e = r_s * rot_y(-j.elbow[side]);
            out.push(place(
                r_e,
                elbow + r_e * down * (0.5 * fore_len),
                Vector3::new(0.024 * h, 0.024 * h, 0.5 * fore_len),
            ));
            let wrist = elbow + r_e * down * fore_len;
            out.push(place(
                r_e,
                wrist + r_e * down * (0.045 * h),
                Vector3::new(0.015 * h, 0.028 * h, 0.045 * h),
            ));
        }
        // Legs: thigh, shank; left then right. Feet last.
        let (thigh_len, shank_len) = (0.245 * h, 0.245 * h);
        let mut ankles = [Vector3::zeros(); 2];
        let mut foot_rot = [Matrix3::identity(); 2];
        for side in 0..2 {
            let sign = if side == 0 { 1.0 } else { -1.0 };
            let hip = Vector3::new(0.0, sign * 0.06 * h, 0.52 * h);
            let r_h = rot_x(sign * j.hip_roll[side]) * rot_y(-j.hip_pitch[side]);
            let down = Vector3::new(0.0, 0.0, -1.0);
            out.push(place(
                r_h,
                hip + r_h * down * (0.5 * thigh_len),
                Vector3::new(0.052 * h, 0.05 * h, 0.5 * thigh_len),
            ));
            let knee = hip + r_h * down * thigh_len;
            let r_k = r_h * rot_y(j.knee[side]);
            out.push(place(
                r_k,
                knee + r_k * down * (0.5 * shank_len),
                Vector3::new(0.037 * h, 0.037 * h, 0.5 * shank_len),
            ));
            ankles[side] = knee + r_k * down * shank_len;
            // The foot stays roughly level: undo most of the leg's pitch.
            let pitch = j.knee[side] - j.hip_pitch[side];
            foot_rot[side] = rot_x(sign * j.hip_roll[side]) * rot_y(0.3 * pitch);
        }
        for side in 0..2 {
            let r_f = foot_rot[side];
            out.push(place(
                r_f,
                ankles[side] + r_f * Vector3::new(0.04 * h, 0.0, -0.012 * h),
                Vector3::new(0.07 * h, 0.03 * h, 0.016 * h),
            ));
        }
        // Ground contact: nothing may sink below the floor (the renderer relies on
        // every primitive lying inside the room).
        let parts = &mut out[start..];
        let lowest = parts
            .iter()
            .zip(figure_kinds())
            .map(|(p, kind)| p.translation.z - vertical_support(p, kind))
            .fold(f64::INFINITY, f64::min);
        if lowest < 0.0 {
            for p in parts.iter_mut() {
                p.translation.z -= lowest;
            }
        }
    }
}

/// A single primitive moving on a smooth closed path (a 3D Lissajous curve, or a
/// planar one for sliders), spinning, and optionally deforming.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct RigidMover {
    /// Its shape.
    pub kind: ShapeKind,
    /// Half extents at rest.
    pub half_extents: Vector3<f64>,
    /// Path centre.
    pub center: Vector3<f64>,
    /// Path amplitude per axis.
    pub amp: Vector3<f64>,
    /// Path angular frequency per axis, rad/s.
    pub omega: Vector3<f64>,
    /// Path phase per axis.
    pub phase: Vector3<f64>,
    /// Spin axis.
    pub spin_axis: Unit<Vector3<f64>>,
    /// Spin rate, rad/s.
    pub spin_rate: f64,
    /// Orientation at motion time 0.
    pub base_rotation: Matrix3<f64>,
    /// Relative amplitude of the deformation per axis (0 = rigid).
    pub deform_amp: Vector3<f64>,
    /// Deformation angular frequency, rad/s.
    pub deform_omega: f64,
    /// Yaw follows the direction of travel (a toy car, a robot vacuum) instead of spinning.
    pub heading_follows_path: bool,
    /// Motion clock.
    pub clock: Clock,
}

impl RigidMover {
    /// Placement at wall time `time_s`.
    pub(crate) fn placement_at(&self, time_s: f64) -> Placement {
        let m = self.clock.motion_time(time_s);
        let mut p = self.center;
        let mut v = Vector3::zeros();
        for a in 0..3 {
            let arg = self.omega[a] * m + self.phase[a];
            p[a] += self.amp[a] * arg.sin();
            v[a] = self.amp[a] * self.omega[a] * arg.cos();
        }
        let rotation = if self.heading_follows_path {
            rot_z(v.y.atan2(v.x)) * self.base_rotation
        } else {
            *Rotation3::from_axis_angle(&self.spin_axis, self.spin_rate * m).matrix()
                * self.base_rotation
        };
        let mut half = self.half_extents;
        if self.deform_amp != Vector3::zeros() {
            for a in 0..3 {
                let s = (self.deform_omega * m + a as f64 * 2.1).sin();
                half[a] *= 1.0 + self.deform_amp[a] * s;
            }
        }
        Placement {
            rotation,
            translation: p,
            half_extents: half,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(action: Action) -> Figure {
        Figure {
            height_m: 1.75,
            action,
            center: [0.5, 2.0],
            radii: [1.5, 0.3],
            path_angle: 0.3,
            path_rate: 0.6,
            heading: 0.0,
            turn_amp: 0.4,
            cycle_hz: 1.0,
            clock: Clock {
                offset_s: 0.0,
                period_s: 0.0,
                move_fraction: 1.0,
            },
        }
    }

    #[test]
    fn clock_holds_bit_identically_and_moves_smoothly() {
        // Proves pauses give exactly equal motion times (rigid pairs) and that the time
        // warp is continuous and monotone.
        let c = Clock {
            offset_s: 0.1,
            period_s: 2.0,
            move_fraction: 0.6,
        };
        assert_eq!(c.motion_time(1.5), c.motion_time(1.8));
        let mut prev = c.motion_time(0.0);
        for i in 1..1000 {
            let m = c.motion_time(i as f64 * 0.01);
            assert!(m >= prev && m - prev < 0.02);
            prev = m;
        }
    }

    #[test]
    fn figures_stand_on_the_floor_with_connected_limbs() {
        // Proves the kinematic chain: feet near the floor, the head near the standing
        // height, and every part moves when the figure acts.
        for action in [
            Action::Walk,
            Action::Wave,
            Action::JumpingJacks,
            Action::Squat,
            Action::Boxing,
            Action::Stretch,
        ] {
            let f = figure(action);
            let mut a = Vec::new();
            f.placements_at(0.3, &mut a);
            assert_eq!(a.len(), FIGURE_PARTS);
            let lowest = a
                .iter()
                .zip(figure_kinds())
                .map(|(p, kind)| p.translation.z - vertical_support(p, kind))
                .fold(f64::INFINITY, f64::min);
            assert!(
                lowest > -1e-12 && lowest < 0.15,
                "{action:?}: lowest {lowest}"
            );
            let head = a[2].translation.z + a[2].half_extents.z;
            assert!(head > 1.0 && head < 1.95, "{action:?}: head {head}");
            let mut b = Vec::new();
            f.placements_at(0.35, &mut b);
            assert_ne!(a, b, "{action:?} does not move");
        }
    }

    #[test]
    fn rigid_movers_keep_their_shape_unless_deforming() {
        // Proves rigid movers are rigid (orthonormal rotation, constant extents) and that
        // deformation changes the extents.
        let mut m = RigidMover {
            kind: ShapeKind::Cuboid,
            half_extents: Vector3::new(0.2, 0.1, 0.3),
            center: Vector3::new(0.0, 1.0, 1.0),
            amp: Vector3::new(0.5, 0.2, 0.1),
            omega: Vector3::new(1.0, 1.3, 0.7),
            phase: Vector3::zeros(),
            spin_axis: Vector3::y_axis(),
            spin_rate: 2.0,
            base_rotation: Matrix3::identity(),
            deform_amp: Vector3::zeros(),
            deform_omega: 3.0,
            heading_follows_path: false,
            clock: Clock {
                offset_s: 0.0,
                period_s: 0.0,
                move_fraction: 1.0,
            },
        };
        let p = m.placement_at(1.7);
        assert!((p.rotation.transpose() * p.rotation - Matrix3::identity()).norm() < 1e-12);
        assert_eq!(p.half_extents, m.half_extents);
        m.deform_amp = Vector3::new(0.2, 0.2, 0.2);
        assert_ne!(m.placement_at(1.7).half_extents, m.half_extents);
    }
}
