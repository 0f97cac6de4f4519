//! Exact ground truth of a frame pair from the two renders: optical flow, occlusion and
//! rigidity (paper section 3, equations 3-5: the flow of a static point is its
//! reprojection through depth and the camera motion C1; the flow of a moving point
//! follows its object's motion).
//!
//! Each pixel of the source frame knows the primitive it hit; the affine map of that
//! primitive from source-camera to destination-camera coordinates (its placement at
//! the destination time composed with the inverse of its placement at the source
//! time) moves the hit point exactly. The point is visible in the destination frame
//! when it projects into the image, faces the camera there, and is the first hit of
//! the destination ray through its projection: the four pixels around the projection
//! showing the same convex primitive prove it, four pixels showing other surfaces
//! clearly in front of it disprove it, and otherwise a ray is cast there.

use nalgebra::{Matrix3, Vector3};

use super::raycast::{FrameGeometry, NEAR_M, NO_HIT};
use super::render::RenderBuffers;
use crate::camera::Intrinsics;
use crate::frame::{FlowField, Mask};

/// Occlusion-mask value of a pixel not visible in the other frame.
pub(crate) const OCCLUDED: u8 = 255;
/// Rigidity-mask value of a static pixel.
pub(crate) const RIGID: u8 = 255;
/// Rigidity-mask value of a pixel on a moving object.
pub(crate) const MOVING: u8 = 0;

/// Relative tolerance of the depth comparison of the exact visibility test.
const DEPTH_TOLERANCE: f64 = 1e-6;
/// Relative depth margin by which surfaces around a projection must be nearer for the
/// point to count as hidden without casting a ray.
const CLEARLY_IN_FRONT: f64 = 0.01;

/// Affine map of one primitive from source-camera to destination-camera coordinates.
#[derive(Clone, Copy, Debug)]
struct RelativeMotion {
    linear: Matrix3<f64>,
    translation: Vector3<f64>,
    /// Inverse transpose of `linear`, for normals.
    normal: Matrix3<f64>,
}

fn relative_motions(src: &FrameGeometry, dst: &FrameGeometry) -> Vec<RelativeMotion> {
    src.prims
        .iter()
        .zip(&dst.prims)
        .map(|(s, d)| {
            let linear = d.cam_from_canon * s.canon_from_cam;
            let inverse = s.cam_from_canon * d.canon_from_cam;
            RelativeMotion {
                linear,
                translation: d.center - linear * s.center,
                normal: inverse.transpose(),
            }
        })
        .collect()
}

/// Forward flow of the source frame into the destination frame and the source
/// frame's occlusion mask (`OCCLUDED` = not visible in the destination frame). Flow is
/// NaN where a point ends up behind the camera or nothing was hit.
pub(crate) fn flow_and_occlusion(
    intrinsics: &Intrinsics,
    src_geometry: &FrameGeometry,
    src: &RenderBuffers,
    dst_geometry: &FrameGeometry,
    dst: &RenderBuffers,
) -> (FlowField, Mask) {
    let (w, h) = (src_geometry.width(), src_geometry.height());
    let motions = relative_motions(src_geometry, dst_geometry);
    let mut flow = FlowField::filled(w, h, [f32::NAN, f32::NAN]);
    let mut occlusion = Mask::filled(w, h, OCCLUDED);
    let k = intrinsics;
    let (max_u, max_v) = ((w - 1) as f64, (h - 1) as f64);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let prim = src.prim[i];
            if prim == NO_HIT {
                continue;
            }
            let m = &motions[prim as usize];
            let p = src_geometry.ray(x as f64, y as f64) * src.depth_m[i];
            let q = m.linear * p + m.translation;
            if q.z < NEAR_M {
                continue;
            }
            let inv_z = 1.0 / q.z;
            let u = k.fx * q.x * inv_z + k.cx;
            let v = k.fy * q.y * inv_z + k.cy;
            flow.data[i] = [(u - x as f64) as f32, (v - y as f64) as f32];
            if !(0.0..=max_u).contains(&u) || !(0.0..=max_v).contains(&v) {
                continue;
            }
            let [nx, ny, nz] = src.normal[i];
            let n = m.normal * Vector3::new(f64::from(nx), f64::from(ny), f64::from(nz));
            if n.dot(&q) >= 0.0 {
                // Turned away from the camera: hidden behind its own primitive.
                continue;
            }
            // u, v >= 0 here, so truncation is the floor.
            let x0 = u as usize;
            let y0 = v as usize;
            let x1 = (x0 + 1).min(w - 1);
            let y1 = (y0 + 1).min(h - 1);
            let corners = [y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1];
            if corners.iter().all(|&c| dst.prim[c] == prim) {
                occlusion.data[i] = 0;
                continue;
            }
            // All four pixels around the projection show other surfaces clearly in
            // front of the point: it is hidden (up to sub-pixel gaps between them).
            let hidden = corners
                .iter()
                .all(|&c| dst.prim[c] != prim && dst.depth_m[c] < q.z * (1.0 - CLEARLY_IN_FRONT));
            if hidden {
                continue;
            }
            let visible = dst_geometry.cast(u, v).is_some_and(|hit| {
                hit.prim == prim && (hit.t - q.z).abs() <= DEPTH_TOLERANCE * q.z + 1e-9
            });
            if visible {
                occlusion.data[i] = 0;
            }
        }
    }
    (flow, occlusion)
}

/// Rigidity mask of a render: `MOVING` on primitives of moving objects, `RIGID`
/// elsewhere (including pixels where nothing was hit).
pub(crate) fn rigidity_mask(
    buffers: &RenderBuffers,
    width: usize,
    height: usize,
    prim_moving: &[bool],
) -> Mask {
    let data = buffers
        .prim
        .iter()
        .map(|&p| {
            if p != NO_HIT && prim_moving[p as usize] {
                MOVING
            } else {
                RIGID
            }
        })
        .collect();
    Mask {
        width,
        height,
        data,
    }
}
