//! The 3D entities: frame t's pixels back-projected with their depth (the pinhole model of
//! section 3) into the world, and the 3D scene flow of equation 3 drawn as arrows from the
//! moving points. Both are subsampled on a regular pixel grid, row-major, so the same
//! input gives the same points in the same order.

use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, Mask};
use crate::motion::SceneFlowField;
use crate::refine::is_rigid;

use super::images::{MOVING_CLASS, RIGID_CLASS};

/// Points in the world with their rigidity class.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldPoints {
    /// Positions in the world, metres.
    pub positions: Vec<[f32; 3]>,
    /// [`RIGID_CLASS`] or [`MOVING_CLASS`] per point (rigid when there is no mask).
    pub class_ids: Vec<u16>,
}

/// Arrows in the world.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldArrows {
    /// Tails: the moving points at frame t, metres.
    pub origins: Vec<[f32; 3]>,
    /// The 3D motion of each point to frame t+1, metres.
    pub vectors: Vec<[f32; 3]>,
}

fn to_f32(v: &nalgebra::Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Every `stride`-th pixel (each side) with valid depth, back-projected through `k` and
/// mapped by `world_from_cam`; classed by `rigidity` when given (same size as the depth).
pub fn back_project(
    depth_m: &DepthImage,
    k: &Intrinsics,
    rigidity: Option<&Mask>,
    stride: usize,
    world_from_cam: &Se3,
) -> WorldPoints {
    let s = stride.max(1);
    let mut out = WorldPoints::default();
    for y in (0..depth_m.height).step_by(s) {
        for x in (0..depth_m.width).step_by(s) {
            let d = *depth_m.at(x, y);
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let p = world_from_cam * k.unproject(x as f64, y as f64, f64::from(d));
            out.positions.push(to_f32(&p.coords));
            let rigid = rigidity.is_none_or(|m| is_rigid(*m.at(x, y)));
            out.class_ids
                .push(u16::from(if rigid { RIGID_CLASS } else { MOVING_CLASS }));
        }
    }
    out
}

/// Arrows of the scene flow (frame-t camera coordinates, metres) at every `stride`-th
/// pixel that is moving in `rigidity`, has valid depth and a finite scene flow; tails and
/// vectors in the world.
pub fn scene_flow_arrows(
    depth_m: &DepthImage,
    k: &Intrinsics,
    rigidity: &Mask,
    scene_flow_m: &SceneFlowField,
    stride: usize,
    world_from_cam: &Se3,
) -> WorldArrows {
    let s = stride.max(1);
    let mut out = WorldArrows::default();
    for y in (0..depth_m.height).step_by(s) {
        for x in (0..depth_m.width).step_by(s) {
            let d = *depth_m.at(x, y);
            let f = scene_flow_m.at(x, y);
            if is_rigid(*rigidity.at(x, y))
                || !(d.is_finite() && d > 0.0)
                || !f.iter().all(|c| c.is_finite())
            {
                continue;
            }
            let p = world_from_cam * k.unproject(x as f64, y as f64, f64::from(d));
            let v = world_from_cam.rotation
                * nalgebra::Vector3::new(f64::from(f[0]), f64::from(f[1]), f64::from(f[2]));
            out.origins.push(to_f32(&p.coords));
            out.vectors.push(to_f32(&v));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn k() -> Intrinsics {
        Intrinsics::new(100.0, 100.0, 1.5, 1.5)
    }

    #[test]
    fn points_are_the_pinhole_back_projection_in_the_world() {
        // A pixel at depth 2 m through K, then moved by a known pose, must land where the
        // geometry says; invalid depth is skipped and the stride is honoured.
        let mut depth = Plane::filled(4, 4, 2.0f32);
        *depth.at_mut(2, 0) = 0.0;
        let mut mask = Plane::filled(4, 4, 255u8);
        *mask.at_mut(0, 2) = 0;
        let pose = Se3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0)),
        );
        let pts = back_project(&depth, &k(), Some(&mask), 2, &pose);
        // Pixels (0,0), (0,2), (2,2); (2,0) has no depth.
        assert_eq!(pts.positions.len(), 3);
        assert_eq!(
            pts.class_ids,
            vec![
                u16::from(RIGID_CLASS),
                u16::from(MOVING_CLASS),
                u16::from(RIGID_CLASS)
            ]
        );
        // (0,0) at 2 m: camera (-0.03, -0.03, 2); rotated 90° about y: (2, -0.03, 0.03) + t.
        let p = pts.positions[0];
        assert!(
            (p[0] - 3.0).abs() < 1e-6 && (p[1] + 0.03).abs() < 1e-6 && (p[2] - 0.03).abs() < 1e-6,
            "{p:?}"
        );
        let none = back_project(&depth, &k(), None, 1, &Se3::identity());
        assert_eq!(none.positions.len(), 15);
        assert!(none.class_ids.iter().all(|&c| c == u16::from(RIGID_CLASS)));
    }

    #[test]
    fn arrows_only_for_moving_points_with_known_flow() {
        // Rigid pixels, NaN scene flow and missing depth give no arrow; a moving pixel's
        // vector is rotated into the world but not translated.
        let depth = Plane::filled(2, 2, 1.0f32);
        let mask = Mask::from_vec(2, 2, vec![0, 255, 0, 0]).unwrap();
        let flow = Plane::from_vec(
            2,
            2,
            vec![
                [0.1, 0.0, 0.0],
                [0.5, 0.0, 0.0],
                [f32::NAN, 0.0, 0.0],
                [0.0, 0.2, 0.0],
            ],
        )
        .unwrap();
        let pose = Se3::from_parts(
            Translation3::new(5.0, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        );
        let a = scene_flow_arrows(&depth, &k(), &mask, &flow, 1, &pose);
        assert_eq!(a.origins.len(), 2);
        // x-motion 0.1 rotated 90° about z becomes y-motion 0.1.
        let v = a.vectors[0];
        assert!(v[0].abs() < 1e-7 && (v[1] - 0.1).abs() < 1e-7, "{v:?}");
        let v = a.vectors[1];
        assert!((v[0] + 0.2).abs() < 1e-7 && v[1].abs() < 1e-7, "{v:?}");
        assert!((a.origins[0][0] - (5.0 + 0.015)).abs() < 1e-6);
    }
}
