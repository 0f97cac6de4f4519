//! Which pixels a camera motion explains, judged in the optical flow's own error (the
//! calibrated decision that completes the paper's section 4.2 on real sensors).
//!
//! A static pixel's optical flow equals its ego-motion flow (eq. 4) up to the flow's
//! error, so the residual `|flow − ego|` of a static pixel is about as large as that
//! error, whatever the sensor. A threshold in pixels fixed on synthetic data (exact
//! textures, sharp frames) is far too strict on a real, blurred, noisy frame, where a
//! good flow is off by half a pixel: the network's false "moving" then survives every
//! check. Here the flow's error is read off the flows themselves:
//!
//! - each pixel's forward-backward round trip `e(x) = |F(x) + B(x + F(x))|` (both flows'
//!   errors added, about √2 times one flow's error);
//! - the pair's noise floor, the median round trip of the consistent pixels turned into
//!   a per-component standard deviation, raised to a motion's own fit on the static
//!   pixels where that is larger ([`FlowUncertainty::model_floor_px`]: a real camera is
//!   not the model's pinhole);
//! - a pixel whose round trip misses by more than a few pixels (occluded, or leaving the
//!   image) has no usable flow: nothing can explain it, nothing refute it.
//!
//! The residual of a static pixel is then about Rayleigh-distributed with
//! `σ(x)² = σ_floor² + e(x)² / 2`, and a pixel is *explained* by a motion when its
//! residual is within `k σ(x)` (k = 3.5: a static pixel fails with probability
//! `exp(−k²/2)` ≈ 0.2 %); a pixel without depth when its flow lands on its epipolar
//! segment ([`motion_residuals_px`]). The pose stage (`refine::pair`) compares motions
//! by the pixels they explain ([`FlowUncertainty::compare_motions`]) and judges the
//! output mask's moving regions as a whole ([`calibrated_rigidity`]): real static
//! surfaces have heavier tails than the Rayleigh, slow movers lighter ones, so a region's
//! majority says more than any pixel.
//!
//! Pure functions of planes.

use rayon::prelude::*;

use crate::camera::{Intrinsics, Se3};
use crate::flow::consistency::round_trip_error_px;
use crate::frame::{DepthImage, FlowField, Mask, Plane};
use crate::motion;
use crate::refine::is_rigid;
use crate::refine::photometric::WarpEvidence;
use crate::refine::regions::{MovingRegions, NO_REGION};

/// Median of the Rayleigh distribution divided by its σ: `√(2 ln 2)`.
const RAYLEIGH_MEDIAN_PER_SIGMA: f32 = 1.177_410_1;

/// Settings of the calibrated test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExplainConfig {
    /// A pixel is explained when its residual is within this many of its σ.
    pub k_sigma: f32,
    /// Flows whose round trip is within this measure the noise floor and vote when
    /// motions are compared, px (the refinement's consistency threshold,
    /// [`crate::flow::consistency::DEFAULT_THRESHOLD_PX`], by default).
    pub consistency_threshold_px: f32,
    /// Smallest noise floor, px: exact flows (ground truth) still carry float rounding
    /// and the depth's quantisation.
    pub min_floor_px: f32,
    /// Round trips above this leave a pixel's flow unusable, px. Larger than the
    /// consistency threshold: a real, blurred frame's good flow often misses it, and its
    /// round trip then widens the pixel's own σ instead.
    pub usable_round_trip_px: f32,
    /// Where frame t has no depth, a static pixel's flow target lies on its epipolar
    /// segment for the depths from this to infinity, m.
    pub nearest_depth_m: f64,
}

impl Default for ExplainConfig {
    fn default() -> Self {
        Self {
            k_sigma: 3.5,
            consistency_threshold_px: crate::flow::consistency::DEFAULT_THRESHOLD_PX,
            min_floor_px: 0.02,
            usable_round_trip_px: 3.0,
            nearest_depth_m: 0.2,
        }
    }
}

/// The optical flow's own error at each pixel of frame t.
#[derive(Clone, Debug)]
pub struct FlowUncertainty {
    /// Each pixel's forward-backward round trip, px; NaN where the flow is unusable (the
    /// round trip exceeds [`ExplainConfig::usable_round_trip_px`] or leaves the image).
    pub round_trip_px: Plane<f32>,
    /// The pair's noise floor: one flow component's σ shared by every pixel, px.
    pub floor_px: f32,
    /// The k of [`ExplainConfig::k_sigma`] the tests use.
    pub k_sigma: f32,
    /// The consistency threshold of [`ExplainConfig`]: the pixels whose flow is good
    /// enough to measure the floor by.
    pub consistency_threshold_px: f32,
}

/// The flow's uncertainty from its two directions (see the module comment). The same
/// flows give the same result whatever the thread count.
pub fn flow_uncertainty(
    forward: &FlowField,
    backward: &FlowField,
    cfg: &ExplainConfig,
) -> FlowUncertainty {
    uncertainty_from_round_trip(round_trip_error_px(forward, backward), cfg)
}

/// [`flow_uncertainty`] from the round trips [`round_trip_error_px`] measured on the
/// same flows.
pub fn uncertainty_from_round_trip(round_trip: Plane<f32>, cfg: &ExplainConfig) -> FlowUncertainty {
    let mut consistent: Vec<f32> = round_trip
        .data
        .iter()
        .copied()
        .filter(|e| *e <= cfg.consistency_threshold_px)
        .collect();
    let floor_px = median(&mut consistent)
        .map(|m| m / (std::f32::consts::SQRT_2 * RAYLEIGH_MEDIAN_PER_SIGMA))
        .unwrap_or(0.0)
        .max(cfg.min_floor_px);
    let mut round_trip_px = round_trip;
    for e in &mut round_trip_px.data {
        // NaN (no round trip) is unusable too.
        if e.is_nan() || *e > cfg.usable_round_trip_px {
            *e = f32::NAN;
        }
    }
    FlowUncertainty {
        round_trip_px,
        floor_px,
        k_sigma: cfg.k_sigma,
        consistency_threshold_px: cfg.consistency_threshold_px,
    }
}

/// A verdict of [`FlowUncertainty::verdicts`]: the motion explains the pixel's flow.
pub const EXPLAINED: u8 = 2;
/// A verdict: the pixel's flow is beyond its error from the motion's.
pub const UNEXPLAINED: u8 = 1;
/// A verdict: the pixel has no usable flow (or no ego-motion flow).
pub const UNKNOWN: u8 = 0;

/// Each pixel's residual under the camera motion `cam1_from_cam0`, px: `|flow − ego|`
/// where frame t has depth (`ego_motion_flow` is eq. 4 of that motion); where it has
/// none, the distance of the flow's target from the pixel's epipolar segment, the image
/// of its ray's points from `nearest_depth_m` to infinity, so a static pixel of unknown
/// depth is judged too (the segment is short when the camera mostly turns). NaN where
/// the flow is not finite or the segment leaves the front of the camera.
pub fn motion_residuals_px(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    optical_flow: &FlowField,
    ego_motion_flow: &FlowField,
    cam1_from_cam0: &Se3,
    nearest_depth_m: f64,
) -> Plane<f32> {
    let (w, h) = (optical_flow.width, optical_flow.height);
    let mut out = Plane::filled(w, h, f32::NAN);
    let rotation = cam1_from_cam0.rotation;
    let t = cam1_from_cam0.translation.vector;
    let inverse_nearest = 1.0 / nearest_depth_m.max(1e-6);
    out.data
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let i = y * w + x;
                let f = optical_flow.data[i];
                let e = ego_motion_flow
                    .data
                    .get(i)
                    .copied()
                    .unwrap_or([f32::NAN; 2]);
                if e[0].is_finite() && e[1].is_finite() {
                    *o = residual(&f, &e);
                    continue;
                }
                if depth0_m
                    .data
                    .get(i)
                    .is_some_and(|&d| motion::valid_depth(d))
                {
                    // Depth, but no ego-motion flow (the point moves behind the camera).
                    continue;
                }
                // The ray's point at inverse depth ρ moves to R·ray + ρ·t.
                let ray = intrinsics.unproject(x as f64, y as f64, 1.0).coords;
                let far = rotation * ray;
                let near = far + t * inverse_nearest;
                let (Some(a), Some(b)) = (
                    intrinsics.project(&far.into()),
                    intrinsics.project(&near.into()),
                ) else {
                    continue;
                };
                let q = nalgebra::Vector2::new(x as f64 + f[0] as f64, y as f64 + f[1] as f64);
                let (a, b) = (a.coords, b.coords);
                let ab = b - a;
                let along = if ab.norm_squared() > 0.0 {
                    ((q - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                *o = (q - (a + ab * along)).norm() as f32;
            }
        });
    out
}

/// `|flow − ego|`, px (NaN when either is unknown).
#[inline]
pub(crate) fn residual(flow: &[f32; 2], ego: &[f32; 2]) -> f32 {
    let (ex, ey) = (flow[0] - ego[0], flow[1] - ego[1]);
    (ex * ex + ey * ey).sqrt()
}

/// The calibrated output decision on a binary rigidity mask. Its moving pixels are
/// grouped into regions on one surface of frame t's depth
/// ([`MovingRegions::on_surfaces`]), and each region is judged as a whole by the pixels
/// with a verdict: where enough of them are [`EXPLAINED`] ([`RegionThresholds`]: more
/// on a pair where the motion confirms much of the mask's moving claims), the camera
/// motion explains the region and all of it is rigid (its pixels without a verdict
/// too); otherwise it moves, all of it. A region is one rigid surface, so it is judged by
/// its majority, not pixel by pixel: a slow mover's flow comes within the flow's error of
/// the camera's at some of its pixels by chance, and a static surface's blurred flow
/// misses it at some of its pixels. Regions without a verdict keep the mask's call.
///
/// With the images' evidence ([`WarpEvidence`], for the mask's moving pixels at least) a
/// region is also static where the camera motion lines its pixels up: warping frame t+1
/// by the ego-motion flow instead of the optical flow adds at most
/// [`RegionThresholds::photometric_share`] of the error that the displacement between
/// the two would cause on the region's texture, and that error is well above the noise
/// (a flow that is wrong on a static surface cannot make the camera motion misalign it;
/// a flat region says nothing either way). Pixels without a usable flow are left out.
pub fn calibrated_rigidity(
    rigidity: &Mask,
    depth0_m: &DepthImage,
    verdicts: &[u8],
    images: Option<&WarpEvidence>,
    thresholds: &RegionThresholds,
) -> Mask {
    let regions = MovingRegions::on_surfaces(rigidity, depth0_m, SURFACE_DEPTH_RATIO);
    let mut explained = vec![0usize; regions.count()];
    let mut judged = vec![0usize; regions.count()];
    // Per region: summed warp errors under the flow and under the motion, the cost the
    // displacement between them would have, and the pixels summed (f64, in raster
    // order).
    let mut warp = vec![[0.0f64; 4]; regions.count()];
    for (i, (&l, &v)) in regions.label.iter().zip(verdicts).enumerate() {
        if l == NO_REGION {
            continue;
        }
        if v == UNKNOWN {
            // No usable flow (occluded, or leaving the image): no warp lines it up.
            continue;
        }
        judged[l as usize] += 1;
        explained[l as usize] += (v == EXPLAINED) as usize;
        if let Some(&[f, e, p]) = images.and_then(|w| w.errors.get(i)) {
            if f.is_finite() && e.is_finite() && p.is_finite() {
                let sums = &mut warp[l as usize];
                sums[0] += f as f64;
                sums[1] += e as f64;
                sums[2] += p as f64;
                sums[3] += 1.0;
            }
        }
    }
    // The mask's moving claims judged together first: the share the motion does not
    // explain says how far to trust the mask on this pair.
    let (all_explained, all_judged): (usize, usize) = (explained.iter().sum(), judged.iter().sum());
    let confirmed = 1.0 - all_explained as f64 / all_judged.max(1) as f64;
    let refuted_from = if confirmed >= thresholds.trusted_from_confirmed {
        thresholds.trusted_refuted_from
    } else {
        thresholds.refuted_from
    };
    let refuted: Vec<bool> = explained
        .iter()
        .zip(&judged)
        .zip(&warp)
        .map(|((&e, &j), &[flow, ego, cost, n])| {
            let by_flow = j > 0 && e as f64 >= refuted_from * j as f64;
            let by_images = images.is_some_and(|w| {
                cost >= thresholds.photometric_snr * n * w.noise_grey2 as f64
                    && ego - flow <= thresholds.photometric_share * cost
            });
            by_flow || by_images
        })
        .collect();
    let mut out = rigidity.clone();
    for (o, &l) in out.data.iter_mut().zip(&regions.label) {
        if l != NO_REGION && refuted[l as usize] {
            *o = 255;
        }
    }
    out
}

/// When [`calibrated_rigidity`] calls a moving region static.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegionThresholds {
    /// A region is static from this share of explained pixels...
    pub refuted_from: f64,
    /// ...unless the motion confirms at least this share of all the mask's judged moving
    /// pixels (the mask is right on this pair: a network on its own domain), when...
    pub trusted_from_confirmed: f64,
    /// ...a region is static only from this share: where the mask is trusted, a slow
    /// mover within the flow's error stays moving.
    pub trusted_refuted_from: f64,
    /// A region is static, whatever its flow, where warping frame t+1 by the camera
    /// motion instead of the optical flow adds at most this share of the error that
    /// the displacement between the two would cause on its texture (summed squared luma
    /// differences; see [`crate::refine::photometric`])...
    pub photometric_share: f64,
    /// ...and that error is at least this many times the noise of the region's pixels.
    pub photometric_snr: f64,
}

impl RegionThresholds {
    /// Whether a moving claim of which the motion explains `explained_share` is refuted
    /// by this rule, judged as one region (the claim's unexplained rest is what the
    /// motion confirms of it).
    pub fn refutes(&self, explained_share: f64) -> bool {
        explained_share >= self.trusted_refuted_from
            || (explained_share >= self.refuted_from
                && 1.0 - explained_share < self.trusted_from_confirmed)
    }
}

impl Default for RegionThresholds {
    fn default() -> Self {
        Self {
            refuted_from: 0.6,
            trusted_from_confirmed: 0.3,
            trusted_refuted_from: 0.8,
            photometric_share: 0.15,
            photometric_snr: 4.0,
        }
    }
}

/// Neighbouring depths within this ratio lie on one surface (a little looser than
/// [`motion::DEPTH_DISCONTINUITY_RATIO`]: Kinect-class depth steps by a few per cent
/// on a slanted floor at 3 m).
pub const SURFACE_DEPTH_RATIO: f32 = 1.05;

/// Median of finite values (sorted in place); `None` for none.
fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

impl FlowUncertainty {
    /// One flow component's σ at pixel index `i`, px: the floor and half the round
    /// trip's square; NaN where the flow is unusable.
    #[inline]
    pub fn sigma_px(&self, i: usize) -> f32 {
        let e = self.round_trip_px.data.get(i).copied().unwrap_or(f32::NAN);
        (self.floor_px * self.floor_px + 0.5 * e * e).sqrt()
    }

    /// Whether a residual `residual_px` at pixel index `i` is within the flow's error
    /// there; `None` where the pixel's flow is unusable or the residual is unknown.
    #[inline]
    pub fn explains(&self, i: usize, residual_px: f32) -> Option<bool> {
        let sigma = self.sigma_px(i);
        (sigma.is_finite() && residual_px.is_finite())
            .then_some(residual_px <= self.k_sigma * sigma)
    }

    /// The same uncertainty with a floor of at least `model_floor_px`: the camera
    /// motion's own fit (see [`FlowUncertainty::model_floor_px`]).
    pub fn with_floor_at_least(&self, model_floor_px: f32) -> Self {
        let mut out = self.clone();
        if model_floor_px.is_finite() {
            out.floor_px = out.floor_px.max(model_floor_px);
        }
        out
    }

    /// How well a rigid camera motion fits a real sensor's static scene, as one flow
    /// component's σ, px: the median residual `|flow − ego|` of the usable pixels that
    /// `support` calls rigid (every pixel without one), turned into a Rayleigh σ. A real camera is not the
    /// pinhole of the model (lens distortion, a rolling shutter, colour and depth taken
    /// at different instants), so its static pixels miss the best motion by more than
    /// their flow's round trip says; this measures by how much, on the pixels whose flow
    /// passes the consistency threshold (a textureless wall's poor flow would inflate
    /// it). `None` without such a pixel.
    pub fn model_floor_px(
        &self,
        optical_flow: &FlowField,
        ego_motion_flow: &FlowField,
        support: Option<&Mask>,
    ) -> Option<f32> {
        let mut residuals: Vec<f32> = (0..optical_flow.len())
            .filter(|&i| {
                support.is_none_or(|m| m.data.get(i).is_some_and(|&v| is_rigid(v)))
                    && self.round_trip_px.data[i] <= self.consistency_threshold_px
            })
            .map(|i| residual(&optical_flow.data[i], &ego_motion_flow.data[i]))
            .filter(|r| r.is_finite())
            .collect();
        median(&mut residuals).map(|m| m / RAYLEIGH_MEDIAN_PER_SIGMA)
    }

    /// Per pixel of frame t, from its residuals under a motion
    /// ([`motion_residuals_px`]): [`EXPLAINED`], [`UNEXPLAINED`] or [`UNKNOWN`] (no usable
    /// flow, or no residual).
    pub fn verdicts(&self, residuals_px: &Plane<f32>) -> Vec<u8> {
        residuals_px
            .data
            .iter()
            .enumerate()
            .map(|(i, &r)| match self.explains(i, r) {
                Some(true) => EXPLAINED,
                Some(false) => UNEXPLAINED,
                None => UNKNOWN,
            })
            .collect()
    }

    /// Frame t's residuals under a camera motion on a `stride` grid: `(pixel index,
    /// |flow − ego|)` for each pixel with a valid depth, a finite flow and a flow that
    /// passes the consistency threshold (a poor flow would favour whichever motion
    /// happens to match it). Cheap: eq. 4 on the grid only.
    fn grid_residuals(
        &self,
        intrinsics: &Intrinsics,
        depth0_m: &DepthImage,
        optical_flow: &FlowField,
        cam1_from_cam0: &Se3,
        stride: usize,
    ) -> Vec<(usize, f32)> {
        let stride = stride.max(1);
        let (w, h) = (optical_flow.width, optical_flow.height);
        let rows: Vec<Vec<(usize, f32)>> = (0..h)
            .into_par_iter()
            .step_by(stride)
            .map(|y| {
                let mut row = Vec::new();
                for x in (0..w).step_by(stride) {
                    let i = y * w + x;
                    let (Some(&d), Some(f)) = (depth0_m.data.get(i), optical_flow.data.get(i))
                    else {
                        continue;
                    };
                    if !(motion::valid_depth(d)
                        && self.round_trip_px.data[i] <= self.consistency_threshold_px)
                    {
                        continue;
                    }
                    let Some(ego) = motion::ego_motion_flow_at(
                        intrinsics,
                        cam1_from_cam0,
                        x as f64,
                        y as f64,
                        d as f64,
                    ) else {
                        continue;
                    };
                    let r = residual(f, &[ego[0] as f32, ego[1] as f32]);
                    if r.is_finite() {
                        row.push((i, r));
                    }
                }
                row
            })
            .collect();
        rows.concat()
    }

    /// Two camera motions of a pair compared by the pixels each explains, on a `stride`
    /// grid (see [`MotionComparison`]), at one noise floor for both: this uncertainty's,
    /// or the better of the two motions' fits on the pixels `support` calls rigid where
    /// that is larger.
    #[allow(clippy::too_many_arguments)]
    pub fn compare_motions(
        &self,
        intrinsics: &Intrinsics,
        depth0_m: &DepthImage,
        optical_flow: &FlowField,
        first: &Se3,
        second: &Se3,
        support: &Mask,
        stride: usize,
    ) -> MotionComparison {
        let on_support = |i: usize| support.data.get(i).is_some_and(|&v| is_rigid(v));
        let ra = self.grid_residuals(intrinsics, depth0_m, optical_flow, first, stride);
        let rb = self.grid_residuals(intrinsics, depth0_m, optical_flow, second, stride);
        let fit = |residuals: &[(usize, f32)]| {
            let mut r: Vec<f32> = residuals
                .iter()
                .filter(|(i, _)| on_support(*i))
                .map(|p| p.1)
                .collect();
            median(&mut r).map_or(f32::INFINITY, |m| m / RAYLEIGH_MEDIAN_PER_SIGMA)
        };
        // The better of the two fits on the support: a motion the network's mask dragged
        // off would otherwise widen the floor until it explains everything.
        let floor = fit(&ra).min(fit(&rb));
        let common = self.with_floor_at_least(floor);
        let count = |residuals: &[(usize, f32)]| {
            let mut c = [0usize; 4];
            for &(i, r) in residuals {
                let yes = common.explains(i, r) == Some(true);
                c[0] += yes as usize;
                c[1] += 1;
                if on_support(i) {
                    c[2] += yes as usize;
                    c[3] += 1;
                }
            }
            c
        };
        MotionComparison {
            first: count(&ra),
            second: count(&rb),
            floor_px: common.floor_px,
        }
    }
}

/// When the all-pixel motion refutes the network's mask ([`MotionComparison::refutes_mask`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefutationRule {
    /// It explains more of the usable pixels by at least this share...
    pub margin: f64,
    /// ...and at least this share of the pixels the network calls moving...
    pub explained_moving_from: f64,
    /// ...or more of the usable pixels by at least this share, whatever it does with
    /// the movers (the masked motion is lost).
    pub overwhelming_margin: f64,
    /// The all-pixel motion outweighs a mask it does not refute (see
    /// [`MotionComparison::outweighs_mask`]) where the mask's own motion explains at
    /// least this share of what the network calls moving.
    pub own_explained_moving_from: f64,
}

impl Default for RefutationRule {
    fn default() -> Self {
        Self {
            margin: 0.05,
            explained_moving_from: 0.85,
            overwhelming_margin: 0.3,
            own_explained_moving_from: 0.5,
        }
    }
}

/// What [`FlowUncertainty::compare_motions`] found: for each motion, `[explained, usable,
/// explained on the support, usable on the support]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionComparison {
    /// The first motion (the one from the network's mask, in [`Self::refutes_mask`]).
    pub first: [usize; 4],
    /// The second motion (the one from every pixel, in [`Self::refutes_mask`]).
    pub second: [usize; 4],
    /// The common noise floor, px.
    pub floor_px: f32,
}

impl MotionComparison {
    /// Whether the all-pixel motion (second) refutes the network's mask (whose motion is
    /// first): it explains the image clearly better and most of what the network calls
    /// moving, or the image overwhelmingly better, or both motions explain most of what
    /// the network calls moving and the all-pixel one the image at least as well. Where
    /// the network is right, a motion of every pixel may explain a little more of the
    /// image (it takes in a slow mover) but not the movers; where the network calls a
    /// static scene moving, the all-pixel motion explains what it calls moving too.
    pub fn refutes_mask(&self, rule: &RefutationRule) -> bool {
        let [a, usable, a_support, _] = self.first.map(|v| v as f64);
        let [b, _, b_support, usable_support] = self.second.map(|v| v as f64);
        let moving = usable - usable_support;
        let explains_the_movers = |e: f64, e_support: f64| {
            moving > 0.0 && (e - e_support) >= rule.explained_moving_from * moving
        };
        b > a + rule.overwhelming_margin * usable
            || (b > a + rule.margin * usable && explains_the_movers(b, b_support))
            // Both motions explain what the network calls moving: it moves with the
            // camera, and every pixel conditions the motion better than the mask's.
            || (b >= a && explains_the_movers(a, a_support) && explains_the_movers(b, b_support))
    }

    /// Whether the all-pixel motion (second) should carry the pose though it does not
    /// refute the network's mask: it explains more of the image, and what the network
    /// calls moving by the output's region rule, while the mask's own motion (first)
    /// already explains the majority of those claims. The network's claims then
    /// contradict its own motion, and the pixels the mask leaves out are support the
    /// pose loses (a handheld static office, TUM fr1/rpy: RPE(t) 3 % above refine-only
    /// without it). Where the mask's motion leaves most claims unexplained (movers the
    /// all-pixel motion is dragged towards), it does not. The mask itself is still
    /// checked for the output.
    pub fn outweighs_mask(&self, rule: &RefutationRule, regions: &RegionThresholds) -> bool {
        self.second[0] > self.first[0]
            && self
                .first_explained_moving_share()
                .is_some_and(|share| share >= rule.own_explained_moving_from)
            && self
                .second_explained_moving_share()
                .is_some_and(|share| regions.refutes(share))
    }

    /// The share of the usable pixels the network calls moving (off the support) that
    /// the first motion explains; `None` without such a pixel.
    pub fn first_explained_moving_share(&self) -> Option<f64> {
        explained_moving_share(self.first)
    }

    /// The share of the usable pixels the network calls moving (off the support) that
    /// the second motion explains; `None` without such a pixel.
    pub fn second_explained_moving_share(&self) -> Option<f64> {
        explained_moving_share(self.second)
    }

    /// Whether the second motion explains the image about as well as the first (fewer
    /// by at most `margin` of the usable pixels): a refinement on a small or degenerate
    /// set of points (a far plane) can fit them and miss the rest.
    pub fn second_holds(&self, margin: f64) -> bool {
        let [a, usable, _, _] = self.first.map(|v| v as f64);
        let b = self.second[0] as f64;
        b >= a - margin * usable
    }
}

/// Of a motion's `[explained, usable, explained on the support, usable on the
/// support]`, the share of the usable pixels off the support that it explains.
fn explained_moving_share(counts: [usize; 4]) -> Option<f64> {
    let [e, usable, e_support, usable_support] = counts.map(|v| v as f64);
    let moving = usable - usable_support;
    (moving > 0.0).then(|| (e - e_support) / moving)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mask_its_own_motion_contradicts_is_outweighed() {
        // Proves the three conditions of `outweighs_mask` on counts shaped like TUM
        // fr1/rpy pair 51 (the network calls 59 % of a static office moving): the
        // all-pixel motion explains more of the image and 82 % of the claims, the
        // mask's own motion 74 % of them → outweighed. The same with the mask's motion
        // explaining 28 % of the claims (true movers, as on synth `mid` seed 401) is
        // not; nor is one where the all-pixel motion explains less of the image.
        let (rule, regions) = (RefutationRule::default(), RegionThresholds::default());
        let cmp = |first, second| MotionComparison {
            first,
            second,
            floor_px: 0.5,
        };
        let rpy = cmp(
            [10_125, 12_248, 4_767, 4_968],
            [10_627, 12_248, 4_655, 4_968],
        );
        assert!(rpy.outweighs_mask(&rule, &regions));
        assert!(!rpy.refutes_mask(&rule));
        let movers = cmp([3_157, 4_508, 2_704, 2_886], [3_900, 4_508, 2_738, 2_886]);
        assert!((movers.first_explained_moving_share().unwrap() - 0.279).abs() < 1e-3);
        assert!(!movers.outweighs_mask(&rule, &regions));
        let worse = cmp(
            [12_851, 13_092, 12_811, 13_052],
            [12_764, 13_092, 12_724, 13_052],
        );
        assert!(!worse.outweighs_mask(&rule, &regions));
    }

    #[test]
    fn a_moving_claim_is_refuted_by_the_region_bar() {
        // Proves the two tiers of the region rule on one claim: refuted from 80 %
        // explained; from 60 % only while the motion confirms (leaves unexplained) less
        // than 30 % of it; not below.
        let rule = RegionThresholds::default();
        assert!(rule.refutes(0.85) && rule.refutes(0.8));
        assert!(rule.refutes(0.76));
        assert!(!rule.refutes(0.65) && !rule.refutes(0.5));
    }

    /// A translation and its exact inverse round-trip to zero; a backward flow off by
    /// (0.3, 0.4) misses by 0.5; a forward flow leaving the image has no round trip.
    #[test]
    fn round_trips_measure_the_disagreement() {
        let fwd = FlowField::filled(20, 10, [3.0, 1.0]);
        let exact = round_trip_error_px(&fwd, &FlowField::filled(20, 10, [-3.0, -1.0]));
        let off = round_trip_error_px(&fwd, &FlowField::filled(20, 10, [-2.7, -0.6]));
        assert!(exact.at(5, 5).abs() < 1e-6);
        assert!((off.at(5, 5) - 0.5).abs() < 1e-5);
        assert!(exact.at(18, 5).is_nan(), "x + 3 leaves the image");
    }

    /// The floor is the consistent round trips' median turned into one flow component's
    /// σ; a pixel's σ adds its own round trip; an inconsistent pixel has none, and
    /// nothing explains or refutes it.
    #[test]
    fn the_uncertainty_follows_the_round_trip() {
        let fwd = FlowField::filled(40, 10, [1.0, 0.0]);
        let mut bwd = FlowField::filled(40, 10, [-1.0, 0.0]);
        // Round trip 0.4 px on the left half, 5 px (unusable) on columns 30-35.
        for y in 0..10 {
            for x in 0..20 {
                *bwd.at_mut(x, y) = [-0.6, 0.0];
            }
            for x in 30..36 {
                *bwd.at_mut(x, y) = [4.0, 0.0];
            }
        }
        let cfg = ExplainConfig::default();
        let u = flow_uncertainty(&fwd, &bwd, &cfg);
        // Consistent round trips: ~0.4 px (left), 0 (middle and right): the median is
        // one of them; the columns sampled by x + 1 straddle the halves.
        assert!(u.floor_px >= cfg.min_floor_px);
        let left = u.sigma_px(5 * 40 + 5);
        let expected = (u.floor_px.powi(2) + 0.5 * 0.4f32.powi(2)).sqrt();
        assert!((left - expected).abs() < 1e-4, "{left} vs {expected}");
        assert!(u.sigma_px(5 * 40 + 31).is_nan());
        let i = 5 * 40 + 31;
        assert_eq!(u.explains(i, 0.0), None, "no usable flow: unknown");
        let j = 5 * 40 + 5;
        assert_eq!(u.explains(j, 0.9 * cfg.k_sigma * left), Some(true));
        assert_eq!(u.explains(j, 1.1 * cfg.k_sigma * left), Some(false));
    }

    /// A fronto-parallel plane 2 m away and its true motion: flows exact both ways.
    fn plane_scene() -> (Intrinsics, DepthImage, Se3, FlowField, FlowUncertainty) {
        let k = Intrinsics::new(100.0, 100.0, 31.5, 23.5);
        let depth = DepthImage::filled(64, 48, 2.0);
        let truth = Se3::translation(0.02, 0.0, 0.0);
        let flow = motion::ego_motion_flow(&k, &depth, &truth).unwrap();
        let back = motion::ego_motion_flow(&k, &depth, &truth.inverse()).unwrap();
        let u = flow_uncertainty(&flow, &back, &ExplainConfig::default());
        (k, depth, truth, flow, u)
    }

    /// The true motion of a static scene explains every usable pixel; a motion a pixel
    /// off explains none when the flow is exact; the all-pixel motion refutes a mask
    /// whose motion is off, and a second motion as good as the first holds.
    #[test]
    fn the_true_motion_explains_a_static_scene() {
        let (k, depth, truth, flow, u) = plane_scene();
        let off = Se3::translation(0.04, 0.0, 0.0);
        // The "network" calls the left half moving.
        let mut mask = Mask::filled(64, 48, 255);
        for y in 0..48 {
            for x in 0..32 {
                *mask.at_mut(x, y) = 0;
            }
        }
        let c = u.compare_motions(&k, &depth, &flow, &off, &truth, &mask, 2);
        let [explained_off, usable, _, _] = c.first;
        let [explained, _, on_support, usable_support] = c.second;
        assert!(usable > 500);
        assert_eq!(explained, usable);
        assert_eq!(on_support, usable_support);
        assert_eq!(explained_off, 0);
        assert!(c.refutes_mask(&RefutationRule::default()));
        assert!(c.second_holds(0.05));
        let back = u.compare_motions(&k, &depth, &flow, &truth, &off, &mask, 2);
        assert!(!back.refutes_mask(&RefutationRule::default()));
        assert!(!back.second_holds(0.05));
    }

    /// A pixel without depth is judged by its epipolar segment: the true motion's flow
    /// lands on it whatever the depth was; a flow off the segment by 2 px is 2 px off.
    #[test]
    fn a_pixel_without_depth_is_judged_by_its_epipolar_segment() {
        let (k, mut depth, truth, flow, _) = plane_scene();
        *depth.at_mut(10, 10) = 0.0;
        let ego = motion::ego_motion_flow(&k, &depth, &truth).unwrap();
        assert!(ego.at(10, 10)[0].is_nan());
        let r = motion_residuals_px(&k, &depth, &flow, &ego, &truth, 0.2);
        assert!(*r.at(10, 10) < 1e-6, "{}", r.at(10, 10));
        assert!(*r.at(20, 20) < 1e-6);
        let mut shifted = flow.clone();
        // The segment of a sideways translation is horizontal: move the target down.
        shifted.at_mut(10, 10)[1] += 2.0;
        let r = motion_residuals_px(&k, &depth, &shifted, &ego, &truth, 0.2);
        assert!((r.at(10, 10) - 2.0).abs() < 1e-4, "{}", r.at(10, 10));
    }

    /// A moving region mostly explained is static as a whole, its unknown pixels too; one
    /// mostly unexplained stays moving, all of it; a region split from it by a depth edge
    /// is judged on its own; where the mask's claims are mostly confirmed (trusted), a
    /// region needs a larger explained share; a region whose images the motion lines up
    /// nearly as well as its flow is static whatever its flow says.
    #[test]
    fn moving_regions_are_judged_as_a_whole() {
        let mut mask = Mask::filled(10, 1, 255);
        for v in &mut mask.data[0..8] {
            *v = 0;
        }
        // Pixels 0-3 at 1 m, 4-7 at 3 m: two surfaces.
        let mut depth = DepthImage::filled(10, 1, 1.0);
        for d in &mut depth.data[4..] {
            *d = 3.0;
        }
        let (e, u, n) = (EXPLAINED, UNEXPLAINED, UNKNOWN);
        let verdicts = vec![e, e, n, u, u, u, u, e, e, e];
        let thresholds = RegionThresholds::default();
        let out = calibrated_rigidity(&mask, &depth, &verdicts, None, &thresholds);
        // 1 m: 2 of 3 judged explained (≥ 0.6 when untrusted: 4 of 7 confirmed = 0.57
        // ≥ 0.3, so trusted: needs 0.8) → stays; the 3 m region: 1 of 4 → stays.
        assert_eq!(&out.data[..8], &[0; 8]);
        let lenient = RegionThresholds {
            trusted_from_confirmed: 0.9,
            ..thresholds
        };
        let out = calibrated_rigidity(&mask, &depth, &verdicts, None, &lenient);
        assert_eq!(
            &out.data[..4],
            &[255; 4],
            "refuted as a whole, unknown pixel too"
        );
        assert_eq!(
            &out.data[4..8],
            &[0; 4],
            "explained pixel 7 stays with its region"
        );
        // The images (noise 1 grey level²): on the 3 m region the motion's warp errs 2
        // a pixel more than the flow's, 1 % of the 200 its displacement would cost on
        // this texture (a flow wrong on a static surface), so it is static whatever its
        // flow says; on the 1 m region 20 of 40 (a mover), so it stays moving.
        let nan = [f32::NAN; 3];
        let mut errors = vec![[4.0f32, 24.0, 40.0]; 4];
        errors.extend([[10.0f32, 12.0, 200.0]; 4]);
        errors.extend([nan; 2]);
        let images = WarpEvidence {
            errors,
            noise_grey2: 1.0,
        };
        let out = calibrated_rigidity(&mask, &depth, &verdicts, Some(&images), &thresholds);
        assert_eq!(&out.data[..4], &[0; 4], "a mover misaligned by the motion");
        assert_eq!(&out.data[4..8], &[255; 4], "explained by the images");
    }

    /// The model floor is the median static residual as a Rayleigh σ, from consistent
    /// pixels on the support only.
    #[test]
    fn the_model_floor_is_the_static_fit() {
        let (_, _, _, flow, u) = plane_scene();
        let mut ego = flow.clone();
        for (i, e) in ego.data.iter_mut().enumerate() {
            e[0] += if i % 2 == 0 { 1.0 } else { 3.0 };
        }
        let support = Mask::filled(64, 48, 255);
        let floor = u.model_floor_px(&flow, &ego, Some(&support)).unwrap();
        assert!(
            (1.0..=3.0).contains(&(floor * RAYLEIGH_MEDIAN_PER_SIGMA)),
            "{floor}"
        );
        assert_eq!(
            u.model_floor_px(&flow, &ego, Some(&Mask::filled(64, 48, 0))),
            None
        );
        // No support: every pixel, as the all-rigid support above.
        assert_eq!(u.model_floor_px(&flow, &ego, None), Some(floor));
        assert!(u.with_floor_at_least(floor).floor_px >= floor);
    }
}
