//! The motion fields of a frame pair (paper section 3, equations 3-5): ego-motion flow,
//! projected scene flow and 3D scene flow, from depth, optical flow and the camera
//! motion C1 (frame-t camera coordinates → frame-(t+1) camera coordinates).
//!
//! With `π` the projection, `π⁻¹(u, z)` the back-projection at depth `z`, `x₀ = π⁻¹(u₀, z₀)`
//! the frame-t point of pixel `u₀` and `δu^of` the optical flow:
//!
//! - eq. 3, 3D scene flow: `δx = C1⁻¹ π⁻¹(u₀ + δu^of, z₁) − π⁻¹(u₀, z₀)`, metres in
//!   frame-t camera coordinates (zero for a static point);
//! - eq. 4, ego-motion flow: `δu^cm = π(C1 x₀) − π(x₀)`, the flow the pixel would have if
//!   its point were static;
//! - eq. 5, projected scene flow: `δu^sf = δu^of − δu^cm`, the 2D flow due to scene motion
//!   alone.
//!
//! Every field is NaN where it is unknown: invalid depth (0 by the [`DepthImage`]
//! convention, or not finite), a point behind the camera, a flow target outside frame t+1.

use nalgebra::Point3;
use rayon::prelude::*;
use thiserror::Error;

use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, FlowField, Plane};

/// 3D scene flow in metres, frame-t camera coordinates, `[dx, dy, dz]` per pixel.
pub type SceneFlowField = Plane<[f32; 3]>;

/// Above this ratio between the largest and smallest of the four depths around a
/// sub-pixel position, [`sample_depth_m`] takes the nearest pixel instead of
/// interpolating, so that no point is invented between a foreground and a background.
pub const DEPTH_DISCONTINUITY_RATIO: f64 = 1.1;

/// The three motion fields of a frame pair, all on the pixel grid of frame t.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionFields {
    /// Eq. 4: flow induced by the camera motion alone, pixels; NaN where depth is invalid.
    pub ego_motion_flow: FlowField,
    /// Eq. 5: optical flow minus ego-motion flow, pixels; NaN where either is unknown.
    pub projected_scene_flow: FlowField,
    /// Eq. 3: 3D scene flow, metres in frame-t camera coordinates; NaN where unknown.
    pub scene_flow_m: SceneFlowField,
}

/// Why the motion fields could not be computed.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum MotionError {
    /// An input plane's size differs from frame t's depth.
    #[error("{what} is {found:?} pixels but the frame-t depth is {expected:?}")]
    SizeMismatch {
        /// Which input.
        what: &'static str,
        /// `(width, height)` of the frame-t depth.
        expected: (usize, usize),
        /// `(width, height)` of the offending input.
        found: (usize, usize),
    },
    /// Focal lengths not positive or parameters not finite.
    #[error("invalid camera intrinsics {0:?}")]
    InvalidIntrinsics(Intrinsics),
}

/// True for a usable depth reading (the [`DepthImage`] convention: 0 marks invalid).
#[inline]
pub(crate) fn valid_depth(depth_m: f32) -> bool {
    // Without branching (it runs four times per sample): NaN fails both comparisons.
    (depth_m > 0.0) & (depth_m < f32::INFINITY)
}

fn check_size<T>(
    what: &'static str,
    plane: &Plane<T>,
    expected: (usize, usize),
) -> Result<(), MotionError> {
    plane
        .check_size(expected)
        .map_err(|found| MotionError::SizeMismatch {
            what,
            expected,
            found,
        })
}

fn check_intrinsics(intrinsics: &Intrinsics) -> Result<(), MotionError> {
    if intrinsics.is_valid() {
        Ok(())
    } else {
        Err(MotionError::InvalidIntrinsics(*intrinsics))
    }
}

/// True when `depth_m` is a well-formed image and sub-pixel position `(x, y)` lies on it
/// (within half a pixel of a pixel centre); false for NaN coordinates too.
#[inline]
fn covers(depth_m: &DepthImage, x: f64, y: f64) -> bool {
    let (w, h) = (depth_m.width, depth_m.height);
    // NaN fails every comparison, so NaN coordinates are outside.
    w > 0
        && h > 0
        && depth_m.data.len() == w * h
        && x >= -0.5
        && y >= -0.5
        && x < w as f64 - 0.5
        && y < h as f64 - 0.5
}

/// Depth of `depth_m` at sub-pixel position `(x, y)` (pixel centres at integers), metres;
/// `None` outside the image or without a valid reading.
///
/// Interpolates *inverse* depth bilinearly when the four surrounding pixels are valid and
/// within [`DEPTH_DISCONTINUITY_RATIO`] of one another: inverse depth is affine in the
/// pixel coordinates on a plane, so this is exact on planar surfaces. Otherwise (an edge
/// of the image, an invalid neighbour, a depth discontinuity) it takes the nearest pixel.
pub fn sample_depth_m(depth_m: &DepthImage, x: f64, y: f64) -> Option<f64> {
    if !covers(depth_m, x, y) {
        return None;
    }
    let (w, h) = (depth_m.width, depth_m.height);
    if let Some(z) = interpolated_depth_m(depth_m, x, y) {
        return Some(z);
    }
    let data = &depth_m.data;
    let xn = ((x + 0.5) as usize).min(w - 1);
    let yn = ((y + 0.5) as usize).min(h - 1);
    let d = data[yn * w + xn];
    valid_depth(d).then_some(d as f64)
}

/// The inverse-depth interpolation of [`sample_depth_m`] at `(x, y)`, which must be inside
/// the image: `Some` only where the four surrounding pixels exist, are valid and lie
/// within [`DEPTH_DISCONTINUITY_RATIO`] of one another (then the position is on no depth
/// edge either, [`straddles_depth_edge`]).
#[inline]
fn interpolated_depth_m(depth_m: &DepthImage, x: f64, y: f64) -> Option<f64> {
    let w = depth_m.width;
    let data = &depth_m.data;
    // Four neighbours exist for 0 ≤ x < w − 1 and 0 ≤ y < h − 1; there truncation is
    // floor. This runs for every pixel of every pair (eq. 3), so it is branch-light and
    // divides once.
    if !(x >= 0.0 && y >= 0.0 && x < (w - 1) as f64 && y < (depth_m.height - 1) as f64) {
        return None;
    }
    let (ix, iy) = (x as usize, y as usize);
    let i = iy * w + ix;
    let [a, b, c, d] = [data[i], data[i + 1], data[i + w], data[i + w + 1]];
    if !(valid_depth(a) & valid_depth(b) & valid_depth(c) & valid_depth(d)) {
        return None;
    }
    let lo = a.min(b).min(c.min(d)) as f64;
    let hi = a.max(b).max(c.max(d)) as f64;
    if hi > lo * DEPTH_DISCONTINUITY_RATIO {
        return None;
    }
    let (ax, ay) = (x - ix as f64, y - iy as f64);
    let [a, b, c, d] = [a, b, c, d].map(f64::from);
    // 1 / Σ wᵢ/dᵢ over a common denominator: abcd / Σ wᵢ·(abcd/dᵢ).
    let (ab, cd) = (a * b, c * d);
    let weighted =
        (1.0 - ay) * ((1.0 - ax) * b * cd + ax * a * cd) + ay * ((1.0 - ax) * ab * d + ax * ab * c);
    Some(ab * cd / weighted)
}

/// [`sample_depth_m`] where `(x, y)` is not on a depth edge ([`straddles_depth_edge`]),
/// `None` where it is: the depth of the flow target in eq. 3. The common case (four valid
/// pixels within the ratio) reads the pixels once.
#[inline]
pub fn sample_depth_off_edge_m(depth_m: &DepthImage, x: f64, y: f64) -> Option<f64> {
    if !covers(depth_m, x, y) {
        return None;
    }
    if let Some(z) = interpolated_depth_m(depth_m, x, y) {
        return Some(z);
    }
    if straddles_depth_edge(depth_m, x, y) {
        return None;
    }
    sample_depth_m(depth_m, x, y)
}

/// `edges[y * w + x]`: the 2×2 block with top-left pixel `(x, y)` (clamped at the
/// right and bottom borders) straddles a depth edge, as [`straddles_depth_edge`] at
/// `(x, y)` decides; for [`on_depth_edge_in`], once per image instead of twice a pixel.
pub fn depth_edge_blocks(depth_m: &DepthImage) -> Vec<bool> {
    let (w, h) = (depth_m.width, depth_m.height);
    let mut edges = vec![false; w * h];
    if w == 0 || h == 0 || depth_m.data.len() != w * h {
        return edges;
    }
    edges.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let y1 = (y + 1).min(h - 1);
        let (top, bottom) = (depth_m.row(y), depth_m.row(y1));
        for (x, e) in row.iter_mut().enumerate() {
            let x1 = (x + 1).min(w - 1);
            *e = spans_depth_edge([top[x], top[x1], bottom[x], bottom[x1]]);
        }
    });
    edges
}

/// [`on_depth_edge`] from the image's [`depth_edge_blocks`]: the block up and left of
/// pixel `(x, y)` (clamped at the top-left border) or the block it starts, where that one
/// is inside the image.
#[inline]
pub fn on_depth_edge_in(edges: &[bool], (w, h): (usize, usize), x: usize, y: usize) -> bool {
    let (ux, uy) = (x.saturating_sub(1), y.saturating_sub(1));
    edges[uy * w + ux] || (x + 1 < w && y + 1 < h && edges[y * w + x])
}

/// True when the valid depths of the (up to) four pixels around sub-pixel position
/// `(x, y)` differ by more than [`DEPTH_DISCONTINUITY_RATIO`]: the position lies on a
/// depth edge, where the depth of the surface it belongs to is not known. Positions
/// outside the image are not on an edge (they have no depth at all).
#[inline]
pub fn straddles_depth_edge(depth_m: &DepthImage, x: f64, y: f64) -> bool {
    if !covers(depth_m, x, y) {
        return false;
    }
    let (w, h) = (depth_m.width, depth_m.height);
    // x, y ≥ -0.5 here: the floor of a clamped non-negative value.
    let x0 = (x.max(0.0) as usize).min(w - 1);
    let y0 = (y.max(0.0) as usize).min(h - 1);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let at = |px: usize, py: usize| depth_m.data[py * w + px];
    spans_depth_edge([at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1)])
}

/// True when the valid ones of a 2×2 block's depths differ by more than
/// [`DEPTH_DISCONTINUITY_RATIO`] (the test of [`straddles_depth_edge`] and
/// [`depth_edge_blocks`]).
#[inline]
fn spans_depth_edge(depths_m: [f32; 4]) -> bool {
    let (mut lo, mut hi) = (f32::INFINITY, 0.0f32);
    for d in depths_m {
        if valid_depth(d) {
            lo = lo.min(d);
            hi = hi.max(d);
        }
    }
    hi > 0.0 && f64::from(hi) > f64::from(lo) * DEPTH_DISCONTINUITY_RATIO
}

/// True when pixel `(x, y)` lies on a depth edge of `depth_m`: the 2×2 blocks it shares
/// with its upper-left and its lower-right neighbours ([`straddles_depth_edge`]).
#[inline]
pub fn on_depth_edge(depth_m: &DepthImage, x: usize, y: usize) -> bool {
    let (x, y) = (x as f64, y as f64);
    straddles_depth_edge(depth_m, x - 0.5, y - 0.5)
        || straddles_depth_edge(depth_m, x + 0.5, y + 0.5)
}

/// Eq. 4 at one pixel: the ego-motion flow of pixel `(u, v)` at depth `depth_m`, i.e.
/// `π(C1 π⁻¹(u, z)) − u`; `None` when the moved point is behind the camera.
#[inline]
pub fn ego_motion_flow_at(
    intrinsics: &Intrinsics,
    cam1_from_cam0: &Se3,
    u: f64,
    v: f64,
    depth_m: f64,
) -> Option<[f64; 2]> {
    let p0 = intrinsics.unproject(u, v, depth_m);
    let uv1 = intrinsics.project(&(cam1_from_cam0 * p0))?;
    Some([uv1.x - u, uv1.y - v])
}

/// Eq. 3 at one pixel: the 3D scene flow of pixel `(u, v)` with frame-t depth `depth0_m`
/// and optical flow `flow`, the frame-(t+1) depth sampled at the flow target; `None`
/// where the target is outside frame t+1, has no valid depth or lies on a depth edge.
#[inline]
pub fn scene_flow_at(
    intrinsics: &Intrinsics,
    cam0_from_cam1: &Se3,
    depth1_m: &DepthImage,
    u: f64,
    v: f64,
    depth0_m: f64,
    flow: [f64; 2],
) -> Option<[f64; 3]> {
    let (u1, v1) = (u + flow[0], v + flow[1]);
    let z1 = sample_depth_off_edge_m(depth1_m, u1, v1)?;
    let p1_in_cam0: Point3<f64> = cam0_from_cam1 * intrinsics.unproject(u1, v1, z1);
    let d = p1_in_cam0 - intrinsics.unproject(u, v, depth0_m);
    Some([d.x, d.y, d.z])
}

/// Eq. 4 over the image: the ego-motion flow of frame t under camera motion
/// `cam1_from_cam0`, NaN where the depth is invalid or the moved point is behind the
/// camera.
pub fn ego_motion_flow(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    cam1_from_cam0: &Se3,
) -> Result<FlowField, MotionError> {
    check_intrinsics(intrinsics)?;
    let size = (depth0_m.width, depth0_m.height);
    check_size("frame-t depth", depth0_m, size)?;
    let mut out = FlowField::filled(size.0, size.1, [f32::NAN; 2]);
    if size.0 == 0 {
        return Ok(out);
    }
    out.data
        .par_chunks_mut(size.0)
        .zip(depth0_m.data.par_chunks(size.0))
        .enumerate()
        .for_each(|(y, (out_row, depth_row))| {
            for (x, (o, &d)) in out_row.iter_mut().zip(depth_row).enumerate() {
                if !valid_depth(d) {
                    continue;
                }
                if let Some([du, dv]) =
                    ego_motion_flow_at(intrinsics, cam1_from_cam0, x as f64, y as f64, d as f64)
                {
                    *o = [du as f32, dv as f32];
                }
            }
        });
    Ok(out)
}

/// Eq. 5 over the image: optical flow minus ego-motion flow (NaN propagates).
pub fn projected_scene_flow(
    optical_flow: &FlowField,
    ego_motion_flow: &FlowField,
) -> Result<FlowField, MotionError> {
    let size = (ego_motion_flow.width, ego_motion_flow.height);
    check_size("ego-motion flow", ego_motion_flow, size)?;
    check_size("optical flow", optical_flow, size)?;
    let data = optical_flow
        .data
        .iter()
        .zip(&ego_motion_flow.data)
        .map(|(of, cm)| [of[0] - cm[0], of[1] - cm[1]])
        .collect();
    Ok(FlowField {
        width: size.0,
        height: size.1,
        data,
    })
}

/// Eq. 3 over the image: 3D scene flow in metres, frame-t camera coordinates, from the
/// depths of both frames, the optical flow t → t+1 and the camera motion; NaN where the
/// frame-t depth is invalid or on a depth edge ([`on_depth_edge`]), the flow is not
/// finite, or the flow target is outside frame t+1, has no valid depth or lies on a
/// depth edge.
pub fn scene_flow(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    depth1_m: &DepthImage,
    optical_flow: &FlowField,
    cam1_from_cam0: &Se3,
) -> Result<SceneFlowField, MotionError> {
    check_intrinsics(intrinsics)?;
    let size = (depth0_m.width, depth0_m.height);
    check_size("frame-t depth", depth0_m, size)?;
    check_size("frame-(t+1) depth", depth1_m, size)?;
    check_size("optical flow", optical_flow, size)?;
    let cam0_from_cam1 = cam1_from_cam0.inverse();
    let mut out = SceneFlowField::filled(size.0, size.1, [f32::NAN; 3]);
    if size.0 == 0 {
        return Ok(out);
    }
    out.data
        .par_chunks_mut(size.0)
        .enumerate()
        .for_each(|(y, out_row)| {
            for (x, o) in out_row.iter_mut().enumerate() {
                let d0 = *depth0_m.at(x, y);
                let [du, dv] = *optical_flow.at(x, y);
                if !valid_depth(d0)
                    || !du.is_finite()
                    || !dv.is_finite()
                    || on_depth_edge(depth0_m, x, y)
                {
                    continue;
                }
                let flow = [du as f64, dv as f64];
                if let Some(sf) = scene_flow_at(
                    intrinsics,
                    &cam0_from_cam1,
                    depth1_m,
                    x as f64,
                    y as f64,
                    d0 as f64,
                    flow,
                ) {
                    *o = [sf[0] as f32, sf[1] as f32, sf[2] as f32];
                }
            }
        });
    Ok(out)
}

/// All three motion fields of a pair (equations 3-5), from the intrinsics, the depths of
/// frames t and t+1 (metres, 0 = invalid), the optical flow t → t+1 and the camera
/// motion C1 (`cam1_from_cam0`, e.g. the refined pose). The scene flow is NaN where its
/// eq. 3 has no answer: invalid depth, a pixel on a depth edge of frame t
/// ([`on_depth_edge`]), unknown flow, a flow target outside frame t+1, without depth
/// there, or on a depth edge of frame t+1 ([`straddles_depth_edge`]).
/// The pipeline adds the pixels the forward-backward check calls occluded
/// (`refine::pair`).
pub fn compose(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    depth1_m: &DepthImage,
    optical_flow: &FlowField,
    cam1_from_cam0: &Se3,
) -> Result<MotionFields, MotionError> {
    check_intrinsics(intrinsics)?;
    let (w, h) = (depth0_m.width, depth0_m.height);
    check_size("frame-t depth", depth0_m, (w, h))?;
    check_size("frame-(t+1) depth", depth1_m, (w, h))?;
    check_size("optical flow", optical_flow, (w, h))?;
    let mut ego_motion_flow = FlowField::filled(w, h, [f32::NAN; 2]);
    let mut projected_scene_flow = FlowField::filled(w, h, [f32::NAN; 2]);
    let mut scene_flow_m = SceneFlowField::filled(w, h, [f32::NAN; 3]);
    if w == 0 {
        return Ok(MotionFields {
            ego_motion_flow,
            projected_scene_flow,
            scene_flow_m,
        });
    }
    // One pass over the pixels for the three fields, with the motions as matrices and
    // the back-projection's per-column factor computed once.
    let forward = RigidMap::new(cam1_from_cam0);
    let backward = RigidMap::new(&cam1_from_cam0.inverse());
    let k = intrinsics;
    let column: Vec<f64> = (0..w).map(|x| (x as f64 - k.cx) / k.fx).collect();
    let edges0 = depth_edge_blocks(depth0_m);
    ego_motion_flow
        .data
        .par_chunks_mut(w)
        .zip(projected_scene_flow.data.par_chunks_mut(w))
        .zip(scene_flow_m.data.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((ego_row, psf_row), sf_row))| {
            let row = (y as f64 - k.cy) / k.fy;
            let depth_row = depth0_m.row(y);
            let flow_row = optical_flow.row(y);
            for x in 0..w {
                let d0 = depth_row[x];
                if !valid_depth(d0) {
                    continue;
                }
                let z0 = d0 as f64;
                let p0 = [column[x] * z0, row * z0, z0];
                // Eq. 4: π(C1 x₀) − u₀.
                let q = forward.apply(p0);
                let [du, dv] = flow_row[x];
                if q[2] > 0.0 {
                    let inv_z = 1.0 / q[2];
                    let ego = [
                        (k.fx * q[0] * inv_z + k.cx - x as f64) as f32,
                        (k.fy * q[1] * inv_z + k.cy - y as f64) as f32,
                    ];
                    ego_row[x] = ego;
                    // Eq. 5 (NaN flow stays NaN).
                    psf_row[x] = [du - ego[0], dv - ego[1]];
                }
                // Eq. 3: C1⁻¹ π⁻¹(u₀ + δu, z₁) − x₀.
                if !(du.is_finite() && dv.is_finite()) {
                    continue;
                }
                // A pixel on a depth edge of frame t: its depth may be either side's
                // (or a mix), and the flow there follows one or the other.
                if on_depth_edge_in(&edges0, (w, h), x, y) {
                    continue;
                }
                let (u1, v1) = (x as f64 + du as f64, y as f64 + dv as f64);
                // Across a depth edge z₁ is not known: the flow target may be the
                // foreground or the background, and either choice draws metres of
                // motion that never happened.
                let Some(z1) = sample_depth_off_edge_m(depth1_m, u1, v1) else {
                    continue;
                };
                let p1 = k.unproject(u1, v1, z1);
                let p1_in_cam0 = backward.apply([p1.x, p1.y, p1.z]);
                sf_row[x] = [
                    (p1_in_cam0[0] - p0[0]) as f32,
                    (p1_in_cam0[1] - p0[1]) as f32,
                    (p1_in_cam0[2] - p0[2]) as f32,
                ];
            }
        });
    Ok(MotionFields {
        ego_motion_flow,
        projected_scene_flow,
        scene_flow_m,
    })
}

/// A rigid motion as a rotation matrix and a translation (cheaper per point than the
/// quaternion form when applied to every pixel).
struct RigidMap {
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

impl RigidMap {
    fn new(motion: &Se3) -> Self {
        let r = motion.rotation.to_rotation_matrix();
        let t = motion.translation.vector;
        Self {
            rotation: [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)])),
            translation: [t.x, t.y, t.z],
        }
    }

    #[inline]
    fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let (r, t) = (&self.rotation, &self.translation);
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::test_scene::Scene;
    use nalgebra::Vector3;

    /// Frame-t pixels inside one surface (their 3×3 neighbourhood sees the same surface)
    /// whose flow target lies inside that surface of frame t+1 (all four neighbours of
    /// the target see it), i.e. where depth sampling is exact, the pixel is not occluded
    /// and not on a depth edge.
    fn interior(scene: &Scene) -> Vec<(usize, usize)> {
        let (f0, f1) = (scene.render(0), scene.render(1));
        let mut out = Vec::new();
        for y in 0..scene.height {
            for x in 0..scene.width {
                let [du, dv] = *f0.flow.at(x, y);
                let (u, v) = (x as f64 + du as f64, y as f64 + dv as f64);
                if !(u >= 0.0
                    && v >= 0.0
                    && u < (scene.width - 1) as f64
                    && v < (scene.height - 1) as f64)
                {
                    continue;
                }
                let id = *f0.surface.at(x, y);
                let inside = (x.saturating_sub(1)..=(x + 1).min(scene.width - 1)).all(|a| {
                    (y.saturating_sub(1)..=(y + 1).min(scene.height - 1))
                        .all(|b| *f0.surface.at(a, b) == id)
                });
                if !inside {
                    continue;
                }
                let (x0, y0) = (u.floor() as usize, v.floor() as usize);
                let same = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)]
                    .iter()
                    .all(|&(a, b)| *f1.surface.at(a, b) == id);
                if same {
                    out.push((x, y));
                }
            }
        }
        out
    }

    #[test]
    fn static_pixels_have_ego_flow_equal_to_flow_and_zero_scene_flow() {
        // Proves eqs. 3-5 on the static scene: ego-motion flow equals the exact optical
        // flow, projected scene flow is zero, and 3D scene flow is zero within 1e-4 m.
        let scene = Scene::room(
            160,
            120,
            (0.75, 0.65),
            Se3::new(
                Vector3::new(0.12, -0.05, 0.08),
                Vector3::new(0.0, 0.05, 0.0),
            ),
        );
        let (f0, f1) = (scene.render(0), scene.render(1));
        let m = compose(
            &scene.intrinsics,
            &f0.depth,
            &f1.depth,
            &f0.flow,
            &scene.cam1_from_cam0,
        )
        .unwrap();
        let mut checked = 0;
        for (x, y) in interior(&scene) {
            if *f0.rigidity.at(x, y) != 255 {
                continue;
            }
            let (of, cm) = (f0.flow.at(x, y), m.ego_motion_flow.at(x, y));
            let psf = m.projected_scene_flow.at(x, y);
            let sf = m.scene_flow_m.at(x, y);
            assert!(
                (of[0] - cm[0]).abs() < 1e-3 && (of[1] - cm[1]).abs() < 1e-3,
                "({x},{y})"
            );
            assert!(psf[0].abs() < 1e-3 && psf[1].abs() < 1e-3);
            assert!(sf.iter().all(|c| c.abs() < 1e-4), "({x},{y}) {sf:?}");
            checked += 1;
        }
        assert!(checked > 8000, "{checked}");
    }

    /// The per-image edge blocks decide each pixel as [`on_depth_edge`] does, and the
    /// fused sampler is [`sample_depth_m`] off the edges and `None` on them, on a depth
    /// image with holes, steps and borders, at integer, half and random positions.
    #[test]
    fn the_fast_edge_tests_agree_with_the_reference() {
        let (w, h) = (23, 17);
        let data: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                match (x * 7 + y * 13) % 11 {
                    0 => 0.0,
                    1 | 2 => 4.0 + (x as f32) * 0.01,
                    _ => 1.0 + (y as f32) * 0.02,
                }
            })
            .collect();
        let depth = DepthImage::from_vec(w, h, data).unwrap();
        let edges = depth_edge_blocks(&depth);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(
                    on_depth_edge_in(&edges, (w, h), x, y),
                    on_depth_edge(&depth, x, y),
                    "({x}, {y})"
                );
            }
        }
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64) * (w as f64 + 2.0) - 1.5
        };
        for _ in 0..5000 {
            let (x, y) = (next(), next() * h as f64 / w as f64);
            let want = if straddles_depth_edge(&depth, x, y) {
                None
            } else {
                sample_depth_m(&depth, x, y)
            };
            assert_eq!(sample_depth_off_edge_m(&depth, x, y), want, "({x}, {y})");
        }
    }

    #[test]
    fn moving_pixels_have_the_objects_own_3d_displacement() {
        // Proves eq. 3 separates object from camera motion: on the moving panel the 3D
        // scene flow equals M x₀ − x₀ (M the panel's motion in frame-t coordinates), and
        // the projected scene flow is the optical flow minus the ego-motion flow, clearly
        // non-zero.
        let motion = Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        );
        let scene = Scene::room(160, 120, (0.75, 0.65), motion);
        let (f0, f1) = (scene.render(0), scene.render(1));
        let k = scene.intrinsics;
        let m = compose(&k, &f0.depth, &f1.depth, &f0.flow, &scene.cam1_from_cam0).unwrap();
        let mut checked = 0;
        for (x, y) in interior(&scene) {
            if *f0.rigidity.at(x, y) != 0 {
                continue;
            }
            let p0 = k.unproject(x as f64, y as f64, *f0.depth.at(x, y) as f64);
            let truth = motion * p0 - p0;
            let sf = m.scene_flow_m.at(x, y);
            for c in 0..3 {
                assert!(
                    (sf[c] as f64 - truth[c]).abs() < 1e-4,
                    "({x},{y}) {sf:?} vs {truth:?}"
                );
            }
            let (of, cm, psf) = (
                f0.flow.at(x, y),
                m.ego_motion_flow.at(x, y),
                m.projected_scene_flow.at(x, y),
            );
            assert_eq!(*psf, [of[0] - cm[0], of[1] - cm[1]]);
            assert!(psf[0].hypot(psf[1]) > 2.0);
            checked += 1;
        }
        assert!(checked > 4000, "{checked}");
    }

    #[test]
    fn the_fused_pass_equals_the_three_fields_computed_apart() {
        // Proves `compose` (one pass, matrices) is eqs. 3-5 as the per-field functions
        // (quaternions) compute them, NaN for NaN, to 1e-5 px / 1e-6 m, on a scene with a
        // moving panel, invalid depth and flow leaving the image.
        let motion = Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        );
        let scene = Scene::room(96, 72, (0.75, 0.65), motion);
        let (f0, f1) = (scene.render(0), scene.render(1));
        let mut depth0 = f0.depth.clone();
        *depth0.at_mut(10, 10) = 0.0;
        *depth0.at_mut(11, 10) = f32::NAN;
        let k = scene.intrinsics;
        let c1 = scene.cam1_from_cam0;
        let m = compose(&k, &depth0, &f1.depth, &f0.flow, &c1).unwrap();
        let ego = ego_motion_flow(&k, &depth0, &c1).unwrap();
        let psf = projected_scene_flow(&f0.flow, &ego).unwrap();
        let sf = scene_flow(&k, &depth0, &f1.depth, &f0.flow, &c1).unwrap();
        let same = |a: f32, b: f32, tol: f32| (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol;
        for i in 0..ego.len() {
            for c in 0..2 {
                assert!(
                    same(m.ego_motion_flow.data[i][c], ego.data[i][c], 1e-5),
                    "ego {i}"
                );
                assert!(same(
                    m.projected_scene_flow.data[i][c],
                    psf.data[i][c],
                    1e-5
                ));
            }
            for c in 0..3 {
                assert!(
                    same(m.scene_flow_m.data[i][c], sf.data[i][c], 1e-6),
                    "sf {i}"
                );
            }
        }
        assert!(m.ego_motion_flow.at(10, 10)[0].is_nan());
        assert!(m.scene_flow_m.at(11, 10)[0].is_nan());
    }

    #[test]
    fn unknown_inputs_give_nan_and_bad_sizes_give_errors() {
        // Proves the NaN convention (invalid depth at t, target outside t+1, invalid
        // depth at the target) and the size check.
        let k = Intrinsics::new(10.0, 10.0, 1.5, 1.5);
        let mut d0 = DepthImage::filled(4, 4, 1.0);
        *d0.at_mut(0, 0) = 0.0;
        let mut d1 = DepthImage::filled(4, 4, 1.0);
        *d1.at_mut(3, 3) = 0.0;
        let mut flow = FlowField::filled(4, 4, [0.0, 0.0]);
        *flow.at_mut(1, 0) = [10.0, 0.0];
        let m = compose(&k, &d0, &d1, &flow, &Se3::identity()).unwrap();
        assert!(m.ego_motion_flow.at(0, 0)[0].is_nan());
        assert!(m.scene_flow_m.at(0, 0)[0].is_nan());
        assert!(m.scene_flow_m.at(1, 0)[0].is_nan()); // target outside frame t+1
        assert!(m.scene_flow_m.at(3, 3)[2].is_nan()); // no depth at the target
        assert_eq!(*m.scene_flow_m.at(2, 2), [0.0, 0.0, 0.0]);
        assert!(m.projected_scene_flow.at(0, 0)[1].is_nan());
        let small = DepthImage::filled(3, 4, 1.0);
        assert!(matches!(
            compose(&k, &d0, &small, &flow, &Se3::identity()),
            Err(MotionError::SizeMismatch {
                what: "frame-(t+1) depth",
                ..
            })
        ));
        let bad = Intrinsics::new(0.0, 10.0, 1.5, 1.5);
        assert!(matches!(
            ego_motion_flow(&bad, &d0, &Se3::identity()),
            Err(MotionError::InvalidIntrinsics(_))
        ));
    }

    #[test]
    fn depth_sampling_is_exact_on_planes_and_nearest_across_edges() {
        // Proves sample_depth_m: inverse-depth bilinear reproduces a tilted plane
        // exactly between pixels, takes the nearest pixel across a discontinuity, and
        // refuses positions outside the image.
        let k = Intrinsics::new(50.0, 50.0, 4.5, 4.5);
        // Plane 0.2 x + z = 2 → 1/z = (1 + 0.2 (u - cx)/fx) / 2.
        let z = |u: f64| 2.0 / (1.0 + 0.2 * (u - k.cx) / k.fx);
        let mut d = DepthImage::filled(10, 10, 0.0);
        for y in 0..10 {
            for x in 0..10 {
                *d.at_mut(x, y) = z(x as f64) as f32;
            }
        }
        let s = sample_depth_m(&d, 3.3, 4.7).unwrap();
        assert!((s - z(3.3)).abs() < 1e-6, "{s} vs {}", z(3.3));
        for y in 0..10 {
            for x in 5..10 {
                *d.at_mut(x, y) = 5.0;
            }
        }
        assert_eq!(sample_depth_m(&d, 4.6, 2.0), Some(5.0));
        assert_eq!(sample_depth_m(&d, 4.4, 2.0), Some(z(4.0) as f32 as f64));
        assert_eq!(sample_depth_m(&d, -0.6, 2.0), None);
        assert_eq!(sample_depth_m(&d, 2.0, f64::NAN), None);
        assert_eq!(sample_depth_m(&d, 9.4, 9.4), Some(5.0));
    }

    #[test]
    fn a_flow_target_on_a_depth_edge_has_no_scene_flow() {
        // Frame t+1: a wall at 4 m with a box at 1 m in columns 5.. . A pixel whose flow
        // lands between columns 4 and 5 straddles the edge: its z₁ could be 1 m or 4 m,
        // so its scene flow is unknown (NaN), not a 3 m streak. A target inside either
        // surface keeps its scene flow, and so does one next to a hole (invalid depth).
        let k = Intrinsics::new(50.0, 50.0, 4.5, 4.5);
        let d0 = DepthImage::filled(10, 10, 4.0);
        let mut d1 = DepthImage::filled(10, 10, 4.0);
        for y in 0..10 {
            for x in 5..10 {
                *d1.at_mut(x, y) = 1.0;
            }
        }
        *d1.at_mut(1, 1) = 0.0;
        let mut flow = FlowField::filled(10, 10, [0.0, 0.0]);
        *flow.at_mut(4, 3) = [0.5, 0.0]; // target x = 4.5: on the edge
        *flow.at_mut(2, 3) = [0.5, 0.0]; // target x = 2.5: on the wall
        *flow.at_mut(7, 3) = [0.5, 0.0]; // target x = 7.5: on the box
        *flow.at_mut(1, 2) = [0.0, -0.5]; // target beside the hole at (1, 1)
        let m = compose(&k, &d0, &d1, &flow, &Se3::identity()).unwrap();
        assert!(m.scene_flow_m.at(4, 3).iter().all(|c| c.is_nan()));
        assert!(m.scene_flow_m.at(2, 3).iter().all(|c| c.is_finite()));
        assert!(m.scene_flow_m.at(7, 3).iter().all(|c| c.is_finite()));
        assert!(m.scene_flow_m.at(1, 2).iter().all(|c| c.is_finite()));
        // The box pixel moved 3 m towards the camera; the wall pixel did not move.
        assert!((m.scene_flow_m.at(7, 3)[2] + 3.0).abs() < 1e-4);
        assert!(m.scene_flow_m.at(2, 3)[2].abs() < 1e-4);
        assert!(straddles_depth_edge(&d1, 4.5, 3.0));
        assert!(!straddles_depth_edge(&d1, 20.0, 3.0));
        assert!(!straddles_depth_edge(&d1, 0.5, 0.5));
    }
}
