//! Dense RGB-D alignment of the rigid region: the last step of the pose stage, after the
//! flow refinement of section 4.2 (eq. 7).
//!
//! Eq. 7 takes its correspondences from the optical flow, so the camera motion can be
//! no better than the flow on the static part of the scene. Where the static part is
//! weakly textured or sits beside large moving objects, a patch-based flow (DIS) drags
//! the moving objects' flow into it, and the pose inherits that error. This step uses
//! the pixels themselves instead: from the flow-refined pose it minimises, over C1,
//!
//! ```text
//! Σ_x  ρ(I₁(π(C1 x₀)) − I₀(u))  +  ρ((D₁(π(C1 x₀)) − [C1 x₀]_z) / σ_z)
//! ```
//!
//! over the rigid, unoccluded pixels u of frame t (x₀ = π⁻¹(u, D₀(u))): the photometric
//! error of the grey images and the depth error of frame t+1's depth map against the
//! moved point, as in dense RGB-D odometry (Kerl, Sturm and Cremers, "Robust odometry
//! estimation for RGB-D cameras", ICRA 2013; Steinbrücker et al., ICCVW 2011).
//!
//! - ρ is Tukey's biweight, so pixels that break the model (moving objects the mask
//!   missed, occlusions, specularities) get no weight instead of a bounded one;
//! - σ_z = `depth_sigma_m` · max(z, 1 m) puts depth errors on the scale of sensor noise;
//! - coarse to fine on a pyramid of 2×2 means, iteratively reweighted Gauss-Newton with
//!   Levenberg-Marquardt damping on the left perturbation `C1 ← exp(ξ) C1`;
//! - the result is kept only if its robust cost at the finest level is lower than the
//!   starting pose's and enough pixels agree with it; otherwise the flow pose stands.
//!
//! Normal equations are summed in f64 over fixed chunks of pixels (in parallel) and the
//! chunk sums added in chunk order, so the result does not depend on the thread count.

use nalgebra::{Matrix3, Matrix6, Point3, Vector3, Vector6};
use rayon::prelude::*;

use super::gauss_newton::{minimise, Normal, Stopping};
use super::masks::is_rigid;
use super::problem::{check_size, RefineError};
use crate::camera::{Intrinsics, Se3};
use crate::flow::gray::to_gray;
use crate::frame::{ColorImage, DepthImage, Mask};

/// Settings of the dense alignment; [`Default`] gives the values the pose stage uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectConfig {
    /// Pyramid levels (1 = full resolution only).
    pub levels: usize,
    /// Gauss-Newton iterations per level at most.
    pub max_iterations: usize,
    /// At most this many pixels per level enter the sums (a regular grid thins them).
    pub max_pixels_per_level: usize,
    /// Tukey cut-off of the photometric residual, grey levels (0-255).
    pub photometric_cutoff: f64,
    /// Tukey cut-off of the depth residual, in units of σ_z.
    pub depth_cutoff: f64,
    /// Depth noise per metre of depth (σ_z = this · max(z, 1 m)), metres.
    pub depth_sigma_m: f64,
    /// Nearest usable depth, metres.
    pub min_depth_m: f64,
    /// Farthest usable depth, metres.
    pub max_depth_m: f64,
    /// Fewest usable pixels at a level; a coarser level with fewer is skipped, and fewer
    /// at the finest level leaves the starting pose.
    pub min_pixels: usize,
    /// Fraction of the finest level's pixels that must agree with the result (residual
    /// within the photometric cut-off) for it to be kept.
    pub min_inlier_fraction: f64,
}

impl Default for DirectConfig {
    fn default() -> Self {
        Self {
            levels: 3,
            max_iterations: 10,
            max_pixels_per_level: 12_000,
            photometric_cutoff: 8.0,
            depth_cutoff: 4.0,
            depth_sigma_m: 0.01,
            min_depth_m: 0.01,
            max_depth_m: 500.0,
            min_pixels: 200,
            min_inlier_fraction: 0.2,
        }
    }
}

/// The two frames and the support of the alignment.
#[derive(Clone, Copy, Debug)]
pub struct DirectInput<'a> {
    /// Pinhole intrinsics of both frames.
    pub intrinsics: Intrinsics,
    /// Frame-t colour.
    pub color0: &'a ColorImage,
    /// Frame-(t+1) colour.
    pub color1: &'a ColorImage,
    /// Frame-t depth, metres (0 = invalid).
    pub depth0_m: &'a DepthImage,
    /// Frame-(t+1) depth, metres (0 = invalid).
    pub depth1_m: &'a DepthImage,
    /// Frame-t pixels that may enter (rigid, ≥ 128); `None` = every pixel.
    pub rigidity0: Option<&'a Mask>,
    /// Frame-t pixels to leave out (occluded or flow-inconsistent, ≥ 128).
    pub occlusion: Option<&'a Mask>,
}

/// The outcome of an alignment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectResult {
    /// The camera motion C1: the aligned one when `accepted`, else the starting one.
    pub cam1_from_cam0: Se3,
    /// Whether the aligned pose was kept (lower cost and enough agreeing pixels).
    pub accepted: bool,
    /// Pixels of the finest level that entered the sums.
    pub pixels_used: usize,
    /// Fraction of them within the photometric cut-off at the returned pose.
    pub inlier_fraction: f64,
    /// Gauss-Newton steps taken, all levels together.
    pub iterations: usize,
}

impl DirectConfig {
    fn validate(&self) -> Result<(), RefineError> {
        let bad = |why| Err(RefineError::InvalidConfig(why));
        if self.levels == 0 || self.max_pixels_per_level == 0 {
            return bad("levels and max_pixels_per_level must be at least 1");
        }
        if !(self.photometric_cutoff > 0.0 && self.depth_cutoff > 0.0 && self.depth_sigma_m > 0.0) {
            return bad("cut-offs and depth_sigma_m must be positive");
        }
        if !(self.min_depth_m > 0.0 && self.min_depth_m < self.max_depth_m) {
            return bad("need 0 < min_depth_m < max_depth_m");
        }
        if !(0.0..=1.0).contains(&self.min_inlier_fraction) {
            return bad("min_inlier_fraction must be in [0, 1]");
        }
        Ok(())
    }
}

impl DirectInput<'_> {
    fn validate(&self) -> Result<(), RefineError> {
        if !self.intrinsics.is_valid() {
            return Err(RefineError::InvalidIntrinsics(self.intrinsics));
        }
        let expected = (self.depth0_m.width, self.depth0_m.height);
        check_size("frame-t colour", self.color0, expected)?;
        check_size("frame-(t+1) colour", self.color1, expected)?;
        check_size("frame-(t+1) depth", self.depth1_m, expected)?;
        if let Some(m) = self.rigidity0 {
            check_size("frame-t rigidity", m, expected)?;
        }
        if let Some(m) = self.occlusion {
            check_size("occlusion", m, expected)?;
        }
        Ok(())
    }
}

/// One pyramid level of both frames: frame t as intensity, depth and support; frame t+1
/// as intensity and depth (sampled bilinearly, with the interpolant's gradient).
struct Level {
    width: usize,
    height: usize,
    intrinsics: Intrinsics,
    gray0: Vec<f32>,
    depth0: Vec<f32>,
    support0: Vec<bool>,
    gray1: Vec<f32>,
    depth1: Vec<f32>,
}

/// Grey value of each pixel, 0-255: the flow's BT.601 luma (OpenCV's `cvtColor`).
fn gray(image: &ColorImage) -> Vec<f32> {
    to_gray(image).data.iter().map(|&v| f32::from(v)).collect()
}

/// The 5-tap binomial blur `[1 4 6 4 1] / 16` along rows and then columns (σ ≈ 1 px),
/// borders clamped. Rendered and sharp images alias at edges, and interpolating an
/// aliased image at sub-pixel positions biases the alignment towards whole pixels; the
/// blur removes most of it, as a camera's optics would.
fn blur(values: &[f32], width: usize, height: usize) -> Vec<f32> {
    if width == 0 || height == 0 {
        return values.to_vec();
    }
    // Along the rows, then across them a whole row at a time (contiguous, so the
    // vertical pass runs as fast as the horizontal one); rows in parallel.
    let mut rows = vec![0.0f32; values.len()];
    rows.par_chunks_mut(width)
        .zip(values.par_chunks(width))
        .for_each(|(out, line)| {
            for (i, o) in out.iter_mut().enumerate() {
                let at = |d: isize| line[(i as isize + d).clamp(0, width as isize - 1) as usize];
                *o = binomial([at(-2), at(-1), at(0), at(1), at(2)]);
            }
        });
    let mut out = vec![0.0f32; values.len()];
    out.par_chunks_mut(width).enumerate().for_each(|(y, o)| {
        let row = |d: isize| {
            let r = (y as isize + d).clamp(0, height as isize - 1) as usize;
            &rows[r * width..(r + 1) * width]
        };
        let (a, b, c, d, e) = (row(-2), row(-1), row(0), row(1), row(2));
        for (x, o) in o.iter_mut().enumerate() {
            *o = binomial([a[x], b[x], c[x], d[x], e[x]]);
        }
    });
    out
}

/// The 5-tap binomial (1 4 6 4 1) / 16 of five neighbours along a line, the ends
/// clamped to the line by the caller.
#[inline]
fn binomial([m2, m1, c, p1, p2]: [f32; 5]) -> f32 {
    (m2 + p2) * (1.0 / 16.0) + (m1 + p1) * (4.0 / 16.0) + c * (6.0 / 16.0)
}

/// Half-size image: each 2×2 block (odd last rows and columns dropped) reduced to one
/// value by `reduce`, given the block as [top-left, top-right, bottom-left, bottom-right].
fn half<T: Copy, U>(
    values: &[T],
    width: usize,
    height: usize,
    reduce: impl Fn([T; 4]) -> U,
) -> Vec<U> {
    let (w, h) = (width / 2, height / 2);
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let (r0, r1) = (2 * y * width, (2 * y + 1) * width);
        for x in 0..w {
            out.push(reduce([
                values[r0 + 2 * x],
                values[r0 + 2 * x + 1],
                values[r1 + 2 * x],
                values[r1 + 2 * x + 1],
            ]));
        }
    }
    out
}

/// True when four neighbouring depths are valid and within 5 % of each other: one
/// surface, so a mean or an interpolation of them is a depth of that surface (across a
/// depth edge it belongs to neither).
fn one_surface(d: [f32; 4]) -> bool {
    let lo = d[0].min(d[1]).min(d[2]).min(d[3]);
    let hi = d[0].max(d[1]).max(d[2]).max(d[3]);
    lo > 0.0 && lo.is_finite() && hi <= 1.05 * lo
}

fn mean4(v: [f32; 4]) -> f32 {
    0.25 * (v[0] + v[1] + v[2] + v[3])
}

/// Half-size depth: the mean of a block on [`one_surface`], else 0 (invalid).
fn half_depth(depth: &[f32], width: usize, height: usize) -> Vec<f32> {
    half(depth, width, height, |d| {
        if one_surface(d) {
            mean4(d)
        } else {
            0.0
        }
    })
}

/// The pyramid, finest level first; it stops early where a level would be under 16
/// pixels on a side.
fn pyramid(cfg: &DirectConfig, input: &DirectInput) -> Vec<Level> {
    let (w, h) = (input.depth0_m.width, input.depth0_m.height);
    let usable = |d: f32| f64::from(d) >= cfg.min_depth_m && f64::from(d) <= cfg.max_depth_m;
    let clean = |d: &DepthImage| -> Vec<f32> {
        d.data
            .iter()
            .map(|&v| if v.is_finite() && usable(v) { v } else { 0.0 })
            .collect()
    };
    let support0 = (0..w * h)
        .map(|i| {
            input.rigidity0.is_none_or(|m| is_rigid(m.data[i]))
                && input.occlusion.is_none_or(|m| m.data[i] < 128)
        })
        .collect();
    let mut levels = vec![Level {
        width: w,
        height: h,
        intrinsics: input.intrinsics,
        gray0: blur(&gray(input.color0), w, h),
        depth0: clean(input.depth0_m),
        support0,
        gray1: blur(&gray(input.color1), w, h),
        depth1: clean(input.depth1_m),
    }];
    while levels.len() < cfg.levels {
        let last = &levels[levels.len() - 1];
        let (lw, lh) = (last.width, last.height);
        if lw / 2 < 16 || lh / 2 < 16 {
            break;
        }
        let next = Level {
            width: lw / 2,
            height: lh / 2,
            // A 2×2 mean puts the coarse pixel centre at the middle of its block.
            intrinsics: last.intrinsics.scaled(0.5, 0.5),
            gray0: half(&last.gray0, lw, lh, mean4),
            depth0: half_depth(&last.depth0, lw, lh),
            support0: half(&last.support0, lw, lh, |b| b.iter().all(|&v| v)),
            gray1: half(&last.gray1, lw, lh, mean4),
            depth1: half_depth(&last.depth1, lw, lh),
        };
        levels.push(next);
    }
    levels
}

/// A frame-t pixel of a level that enters the sums: its point and intensity.
#[derive(Clone, Copy)]
struct Sample {
    p0: Point3<f64>,
    gray0: f64,
}

/// The supported pixels of a level with valid depth, thinned to a regular grid of at most
/// `max_pixels` (raster order, so the result is reproducible).
fn samples(level: &Level, max_pixels: usize) -> Vec<Sample> {
    let (w, h) = (level.width, level.height);
    let stride = ((w * h) as f64 / max_pixels as f64).sqrt().ceil().max(1.0) as usize;
    let k = level.intrinsics;
    let mut out = Vec::new();
    for y in (1..h.saturating_sub(1)).step_by(stride) {
        for x in (1..w.saturating_sub(1)).step_by(stride) {
            let i = y * w + x;
            let d = level.depth0[i];
            if d > 0.0 && level.support0[i] {
                out.push(Sample {
                    p0: k.unproject(x as f64, y as f64, f64::from(d)),
                    gray0: f64::from(level.gray0[i]),
                });
            }
        }
    }
    out
}

/// Frame t+1 at a warped point: intensity and its gradient, and depth and its gradient
/// when the four depths around the point are valid and agree.
struct Warped {
    gray: f64,
    gray_grad: [f64; 2],
    depth: Option<(f64, [f64; 2])>,
}

/// Bilinear sample of frame t+1 at `(u, v)`; `None` outside the image's interior.
fn sample_at(level: &Level, u: f64, v: f64) -> Option<Warped> {
    let (w, h) = (level.width, level.height);
    // One pixel of margin on each side.
    if !(u >= 1.0 && v >= 1.0 && u < w.saturating_sub(2) as f64 && v < h.saturating_sub(2) as f64) {
        return None;
    }
    let (x0, y0) = (u as usize, v as usize);
    let (ax, ay) = (u - x0 as f64, v - y0 as f64);
    let i = y0 * w + x0;
    let corners = |img: &[f32]| {
        let (top, bottom) = (&img[i..i + 2], &img[i + w..i + w + 2]);
        [top[0], top[1], bottom[0], bottom[1]]
    };
    // The value of the bilinear interpolant and its exact gradient, so that the
    // Gauss-Newton model matches the cost the residual sees.
    let interpolate = |c: [f32; 4]| {
        let c = c.map(f64::from);
        let top = c[0] + ax * (c[1] - c[0]);
        let bottom = c[2] + ax * (c[3] - c[2]);
        let value = top + ay * (bottom - top);
        let dx = (c[1] - c[0]) + ay * ((c[3] - c[2]) - (c[1] - c[0]));
        let dy = (c[2] - c[0]) + ax * ((c[3] - c[1]) - (c[2] - c[0]));
        (value, [dx, dy])
    };
    let (gray, gray_grad) = interpolate(corners(&level.gray1));
    let d = corners(&level.depth1);
    let depth = one_surface(d).then(|| interpolate(d));
    Some(Warped {
        gray,
        gray_grad,
        depth,
    })
}

/// Tukey's biweight: cost `c²/6 · (1 − (1 − (r/c)²)³)` (flat `c²/6` beyond `c`) and IRLS
/// weight `(1 − (r/c)²)²` (0 beyond `c`).
#[inline]
fn tukey(r: f64, c: f64) -> (f64, f64) {
    let s = r / c;
    if s.abs() >= 1.0 {
        (c * c / 6.0, 0.0)
    } else {
        let t = 1.0 - s * s;
        (c * c / 6.0 * (1.0 - t * t * t), t * t)
    }
}

/// Normal equations and robust cost of a pose, and its agreeing pixels.
struct Linearisation {
    normal: Normal,
    inliers: usize,
}

impl Linearisation {
    fn zero() -> Self {
        Self {
            normal: Normal::zero(),
            inliers: 0,
        }
    }
}

/// Pixels per partial sum; fixed so that the sums do not depend on the thread count.
const CHUNK: usize = 1024;

fn linearise(cfg: &DirectConfig, level: &Level, pts: &[Sample], pose: &Se3) -> Linearisation {
    let rotation: Matrix3<f64> = pose.rotation.to_rotation_matrix().into_inner();
    let translation = pose.translation.vector;
    let partial: Vec<Linearisation> = pts
        .par_chunks(CHUNK)
        .map(|chunk| linearise_chunk(cfg, level, chunk, &rotation, &translation))
        .collect();
    let mut total = Linearisation::zero();
    for p in &partial {
        total.normal.cost += p.normal.cost;
        total.normal.hessian += p.normal.hessian;
        total.normal.gradient += p.normal.gradient;
        total.inliers += p.inliers;
    }
    total
}

fn linearise_chunk(
    cfg: &DirectConfig,
    level: &Level,
    pts: &[Sample],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
) -> Linearisation {
    let k = level.intrinsics;
    let (ci, cz) = (cfg.photometric_cutoff, cfg.depth_cutoff);
    // A pixel that leaves the image or the camera costs as much as an outlier of both
    // terms, so that costs of different poses over the same pixels compare.
    let outside = ci * ci / 6.0 + cz * cz / 6.0;
    let mut lin = Linearisation::zero();
    let mut upper = [[0.0f64; 6]; 6];
    let mut add = |j: &[f64; 6], weight: f64, r: f64, gradient: &mut Vector6<f64>| {
        for a in 0..6 {
            let wa = weight * j[a];
            for b in a..6 {
                upper[a][b] += wa * j[b];
            }
            gradient[a] += wa * r;
        }
    };
    for s in pts {
        let q = rotation * s.p0.coords + translation;
        if q.z < 1e-6 {
            lin.normal.cost += outside;
            continue;
        }
        let iz = 1.0 / q.z;
        let (u, v) = (k.fx * q.x * iz + k.cx, k.fy * q.y * iz + k.cy);
        let Some(warped) = sample_at(level, u, v) else {
            lin.normal.cost += outside;
            continue;
        };
        // d(u, v)/dq for the pinhole projection.
        let du = Vector3::new(k.fx * iz, 0.0, -k.fx * q.x * iz * iz);
        let dv = Vector3::new(0.0, k.fy * iz, -k.fy * q.y * iz * iz);
        // A residual's derivative g = dr/dq becomes dr/dξ = [g, q × g] for the left
        // perturbation exp(ξ) q ≈ q + v + ω × q.
        let jacobian = |g: Vector3<f64>| {
            let c = q.cross(&g);
            [g.x, g.y, g.z, c.x, c.y, c.z]
        };
        let r_gray = warped.gray - s.gray0;
        let (cost, weight) = tukey(r_gray, ci);
        lin.normal.cost += cost;
        if weight > 0.0 {
            lin.inliers += 1;
            let g = du * warped.gray_grad[0] + dv * warped.gray_grad[1];
            add(&jacobian(g), weight, r_gray, &mut lin.normal.gradient);
        }
        match warped.depth {
            Some((depth, grad)) => {
                let sigma = cfg.depth_sigma_m * q.z.max(1.0);
                let r_depth = (depth - q.z) / sigma;
                let (cost, weight) = tukey(r_depth, cz);
                lin.normal.cost += cost;
                if weight > 0.0 {
                    let g = (du * grad[0] + dv * grad[1] - Vector3::z()) / sigma;
                    add(&jacobian(g), weight, r_depth, &mut lin.normal.gradient);
                }
            }
            None => lin.normal.cost += cz * cz / 6.0,
        }
    }
    lin.normal.hessian = Matrix6::from_fn(|a, b| upper[a.min(b)][a.max(b)]);
    lin
}

/// A step shorter than this (metres and radians together: 10 µm, 0.0006°) changes no
/// motion field measurably; the level has converged.
const MIN_STEP: f64 = 1e-5;
/// A step that lowers the robust cost by less than this fraction ends the level.
const RELATIVE_DECREASE: f64 = 1e-4;

/// Damped Gauss-Newton at one level from `init`; returns the pose and the steps taken.
fn solve_level(cfg: &DirectConfig, level: &Level, pts: &[Sample], init: &Se3) -> (Se3, usize) {
    let stopping = Stopping {
        max_iterations: cfg.max_iterations,
        relative_decrease: RELATIVE_DECREASE,
        min_step: MIN_STEP,
    };
    let (pose, _, iterations) = minimise(init, &stopping, |pose| {
        linearise(cfg, level, pts, pose).normal
    });
    (pose, iterations)
}

/// Aligns frame t+1 to frame t from `init` (the flow-refined camera motion) and returns
/// the better of the two poses by the robust cost at full resolution.
pub fn align(
    cfg: &DirectConfig,
    input: &DirectInput<'_>,
    init: &Se3,
) -> Result<DirectResult, RefineError> {
    cfg.validate()?;
    input.validate()?;
    let levels = pyramid(cfg, input);
    let mut pose = *init;
    let mut iterations = 0;
    let mut finest = Vec::new();
    for (index, level) in levels.iter().enumerate().rev() {
        let pts = samples(level, cfg.max_pixels_per_level);
        if index == 0 {
            finest = pts;
            if finest.len() < cfg.min_pixels {
                break;
            }
            let (p, n) = solve_level(cfg, level, &finest, &pose);
            pose = p;
            iterations += n;
        } else if pts.len() >= cfg.min_pixels {
            let (p, n) = solve_level(cfg, level, &pts, &pose);
            pose = p;
            iterations += n;
        }
    }
    let keep_init = |inliers: usize| DirectResult {
        cam1_from_cam0: *init,
        accepted: false,
        pixels_used: finest.len(),
        inlier_fraction: inliers as f64 / finest.len().max(1) as f64,
        iterations,
    };
    if finest.len() < cfg.min_pixels {
        return Ok(keep_init(0));
    }
    let before = linearise(cfg, &levels[0], &finest, init);
    let after = linearise(cfg, &levels[0], &finest, &pose);
    let fraction = after.inliers as f64 / finest.len() as f64;
    if after.normal.cost < before.normal.cost && fraction >= cfg.min_inlier_fraction {
        Ok(DirectResult {
            cam1_from_cam0: pose,
            accepted: true,
            pixels_used: finest.len(),
            inlier_fraction: fraction,
            iterations,
        })
    } else {
        Ok(keep_init(before.inliers))
    }
}

#[cfg(test)]
mod tests;
