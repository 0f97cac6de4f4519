//! Camera-motion refinement from rigidity and flow (paper section 4.2, eq. 7) and the
//! baselines the paper compares it with (section 6.1): "refine only" (no rigidity,
//! identity start) and three-point RANSAC on flow + depth.
//!
//! The pipeline follows the authors' released implementation (NVlabs/learningrigidity,
//! `pose_refine.py` and `flow2pose`): forward-backward flow consistency at 0.75 px gives
//! the occlusion map; the non-rigid mask is dilated (5×5) and the consistent region
//! eroded (10×10) so that boundaries are excluded; correspondences are sampled on a
//! stride-4 grid at least 8 px from the border, with valid depth in 0.01-500 m, at most
//! 12 000 of them (the closest to the camera, as the paper says); a Huber (k = 1)
//! Gauss-Newton on SE(3) from the initial pose, stopping on a relative decrease of 1e-8.
//!
//! Where this differs from the reference, on purpose:
//! - the residual is the reprojection error in pixels of the frame-t point moved by C1
//!   against the flow target (so Huber k and the gate are in pixels and only frame-t
//!   depth is needed), where the reference compares 3D points `C1 x₀ − x₁` (eq. 7 as
//!   written) with depth of both frames;
//! - the outlier gate is on the reprojection error after each solve (re-solving on the
//!   inliers), where the reference gates once on the raw 3D displacement `|x₀ − x₁|`;
//! - the occlusion map is the forward-backward check of frame t's pixels (the reference
//!   checks frame t+1's pixels and indexes the result with frame-t coordinates).
//!
//! The result is the camera motion C1: frame-t camera coordinates → frame-(t+1).
//!
//! [`pair`] is the whole pose of a frame pair as the pose stage runs it: this refinement
//! (or a baseline), the checks and the dense alignment around it, and the composition of
//! equations 3-5.

pub mod depth_guide;
pub mod direct;
pub mod explained;
pub mod gauss_newton;
mod masks;
pub mod pair;
mod ransac;
pub mod regions;
pub mod sampling;
#[cfg(test)]
pub(crate) mod test_scene;

pub use masks::{is_rigid, RIGID_FROM};
pub use ransac::{kabsch, RansacConfig};

use thiserror::Error;

use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, FlowField, Mask, Plane};
use gauss_newton::{residual_px, solve_gated, Observation, SolverSettings};
use sampling::Correspondence;

/// Settings of the refinement; [`Default`] gives the paper's / reference's values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineConfig {
    /// Forward-backward round-trip error above which a flow vector is inconsistent, px.
    pub consistency_threshold_px: f32,
    /// Side of the square the non-rigid mask is dilated with, px (reference: 5).
    pub rigidity_dilation_px: usize,
    /// Side of the square the consistent region is eroded with, px (reference: 10).
    pub consistency_erosion_px: usize,
    /// Sampling grid step, px.
    pub stride: usize,
    /// No sample closer than this to the image border, px.
    pub border_px: usize,
    /// Nearest usable depth, metres.
    pub min_depth_m: f64,
    /// Farthest usable depth, metres.
    pub max_depth_m: f64,
    /// Cap on the number of correspondences (the closest are kept).
    pub max_points: usize,
    /// Fewest correspondences (and final inliers) for a solve; fewer is an error.
    pub min_points: usize,
    /// Huber threshold on the reprojection error, px.
    pub huber_k_px: f64,
    /// Correspondences with a larger reprojection error after a solve are outliers, px.
    pub outlier_gate_px: f64,
    /// Iteration cap of one Gauss-Newton solve.
    pub max_iterations: usize,
    /// Stop when the robust cost decreases by less than this fraction.
    pub relative_decrease: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            consistency_threshold_px: crate::flow::consistency::DEFAULT_THRESHOLD_PX,
            rigidity_dilation_px: 5,
            consistency_erosion_px: 10,
            stride: 4,
            border_px: 8,
            min_depth_m: 0.01,
            max_depth_m: 500.0,
            max_points: 12_000,
            min_points: 10,
            huber_k_px: 1.0,
            outlier_gate_px: 3.0,
            max_iterations: 100,
            relative_decrease: 1e-8,
        }
    }
}

impl RefineConfig {
    fn validate(&self) -> Result<(), RefineError> {
        let bad = |why: &'static str| Err(RefineError::InvalidConfig(why));
        if self.stride == 0 {
            return bad("stride must be at least 1");
        }
        if !(self.min_depth_m > 0.0 && self.min_depth_m < self.max_depth_m) {
            return bad("need 0 < min_depth_m < max_depth_m");
        }
        if self.min_points < 3 || self.max_points < self.min_points {
            return bad("need 3 <= min_points <= max_points");
        }
        if !(self.huber_k_px > 0.0 && self.outlier_gate_px > 0.0) {
            return bad("huber_k_px and outlier_gate_px must be positive");
        }
        if !(self.consistency_threshold_px >= 0.0 && self.relative_decrease >= 0.0) {
            return bad("thresholds must not be negative");
        }
        Ok(())
    }

    fn solver(&self) -> SolverSettings {
        SolverSettings {
            huber_k_px: self.huber_k_px,
            max_iterations: self.max_iterations,
            relative_decrease: self.relative_decrease,
        }
    }
}

/// The inputs of a pair: everything on the pixel grid of frame t except the frame-(t+1)
/// depth and rigidity, which share its size.
#[derive(Clone, Copy, Debug)]
pub struct RefineInput<'a> {
    /// Pinhole intrinsics (the same camera in both frames).
    pub intrinsics: Intrinsics,
    /// Frame-t depth, metres, 0 = invalid.
    pub depth0_m: &'a DepthImage,
    /// Frame-(t+1) depth, metres, 0 = invalid; needed by RANSAC only.
    pub depth1_m: Option<&'a DepthImage>,
    /// Optical flow t → t+1, pixels.
    pub forward_flow: &'a FlowField,
    /// Optical flow t+1 → t, pixels.
    pub backward_flow: &'a FlowField,
    /// Rigidity of frame t (255 = rigid, 0 = moving); `None` treats every pixel as
    /// rigid ("refine only").
    pub rigidity0: Option<&'a Mask>,
    /// Rigidity of frame t+1, checked at the flow target when given.
    pub rigidity1: Option<&'a Mask>,
    /// The forward-backward occlusion of frame t (255 = inconsistent) when already
    /// known, e.g. [`RefineResult::occlusion`] of an earlier refinement of the same flows;
    /// `None` computes it from the flows.
    pub occlusion: Option<&'a Mask>,
}

impl<'a> RefineInput<'a> {
    /// Inputs without frame-(t+1) depth and without rigidity (set the fields to add them).
    pub fn new(
        intrinsics: Intrinsics,
        depth0_m: &'a DepthImage,
        forward_flow: &'a FlowField,
        backward_flow: &'a FlowField,
    ) -> Self {
        Self {
            intrinsics,
            depth0_m,
            depth1_m: None,
            forward_flow,
            backward_flow,
            rigidity0: None,
            rigidity1: None,
            occlusion: None,
        }
    }

    fn validate(&self) -> Result<(), RefineError> {
        if !self.intrinsics.is_valid() {
            return Err(RefineError::InvalidIntrinsics(self.intrinsics));
        }
        let expected = (self.depth0_m.width, self.depth0_m.height);
        check_size("frame-t depth", self.depth0_m, expected)?;
        check_size("forward flow", self.forward_flow, expected)?;
        check_size("backward flow", self.backward_flow, expected)?;
        if let Some(d) = self.depth1_m {
            check_size("frame-(t+1) depth", d, expected)?;
        }
        if let Some(m) = self.rigidity0 {
            check_size("frame-t rigidity", m, expected)?;
        }
        if let Some(m) = self.rigidity1 {
            check_size("frame-(t+1) rigidity", m, expected)?;
        }
        if let Some(m) = self.occlusion {
            check_size("occlusion", m, expected)?;
        }
        Ok(())
    }
}

fn check_size<T>(
    what: &'static str,
    plane: &Plane<T>,
    expected: (usize, usize),
) -> Result<(), RefineError> {
    plane
        .check_size(expected)
        .map_err(|found| RefineError::SizeMismatch {
            what,
            expected,
            found,
        })
}

/// The refined camera motion and what it was computed from.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineResult {
    /// The camera motion C1: frame-t camera coordinates → frame-(t+1).
    pub cam1_from_cam0: Se3,
    /// Correspondences within the outlier gate at the solution.
    pub inliers: usize,
    /// Correspondences the solver was given (after the cap).
    pub points_used: usize,
    /// Correspondences that passed the masks and depth tests (before the cap).
    pub candidates: usize,
    /// RMS reprojection error of the inliers at the solution, pixels.
    pub residual_px: f64,
    /// Gauss-Newton steps taken, all gate rounds together.
    pub iterations: usize,
    /// Forward-backward consistency of frame t (255 = occluded / inconsistent).
    pub occlusion: Mask,
}

/// Why a camera motion could not be refined.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum RefineError {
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
    /// A setting out of range.
    #[error("invalid refinement setting: {0}")]
    InvalidConfig(&'static str),
    /// RANSAC needs the frame-(t+1) depth.
    #[error("RANSAC needs the frame-(t+1) depth")]
    MissingDepth1,
    /// Not enough usable correspondences (or inliers) for a reliable solve.
    #[error("too few {stage}: {found} (at least {required} needed)")]
    TooFewPoints {
        /// Which count fell short ("correspondences", "inliers").
        stage: &'static str,
        /// How many there were.
        found: usize,
        /// How many are needed.
        required: usize,
    },
}

fn observations(correspondences: &[Correspondence]) -> Vec<Observation> {
    correspondences
        .iter()
        .map(|c| Observation {
            p0: c.p0,
            u1: [c.u1.x, c.u1.y],
        })
        .collect()
}

/// Gated Gauss-Newton on `obs` from `init`, packed into a [`RefineResult`].
fn finish(
    cfg: &RefineConfig,
    intrinsics: &Intrinsics,
    obs: &[Observation],
    init: &Se3,
    candidates: usize,
    occlusion: Mask,
) -> Result<RefineResult, RefineError> {
    let solution = solve_gated(
        intrinsics,
        obs,
        init,
        &cfg.solver(),
        cfg.outlier_gate_px,
        cfg.min_points,
    )
    .map_err(|found| RefineError::TooFewPoints {
        stage: "inliers within the outlier gate",
        found,
        required: cfg.min_points,
    })?;
    let pose = solution.cam1_from_cam0;
    let (mut sum_sq, mut inliers) = (0.0f64, 0usize);
    for (o, &inlier) in obs.iter().zip(&solution.inliers) {
        if inlier {
            let e = residual_px(intrinsics, &pose, o);
            sum_sq += e * e;
            inliers += 1;
        }
    }
    Ok(RefineResult {
        cam1_from_cam0: pose,
        inliers,
        points_used: obs.len(),
        candidates,
        residual_px: (sum_sq / inliers.max(1) as f64).sqrt(),
        iterations: solution.iterations,
        occlusion,
    })
}

/// Refines the camera motion of a pair (section 4.2) from `init` (the RTN pose when there
/// is one, else `Se3::identity()`). Without rigidity this is the "refine only" baseline.
pub fn refine_camera_motion(
    cfg: &RefineConfig,
    input: &RefineInput<'_>,
    init: &Se3,
) -> Result<RefineResult, RefineError> {
    cfg.validate()?;
    input.validate()?;
    let samples = sampling::sample_correspondences(cfg, input, false);
    let n = samples.correspondences.len();
    if n < cfg.min_points {
        return Err(RefineError::TooFewPoints {
            stage: "correspondences",
            found: n,
            required: cfg.min_points,
        });
    }
    let obs = observations(&samples.correspondences);
    finish(
        cfg,
        &input.intrinsics,
        &obs,
        init,
        samples.candidates,
        samples.occlusion,
    )
}

/// The "RANSAC + Flow" baseline: three-point RANSAC on the 3D-3D correspondences of flow
/// and both depths (sampled like the refinement, with the rigidity masks when given),
/// then the same gated Gauss-Newton on the RANSAC inliers from the RANSAC pose.
pub fn ransac_camera_motion(
    cfg: &RefineConfig,
    ransac_cfg: &RansacConfig,
    input: &RefineInput<'_>,
) -> Result<RefineResult, RefineError> {
    cfg.validate()?;
    input.validate()?;
    if input.depth1_m.is_none() {
        return Err(RefineError::MissingDepth1);
    }
    if !(ransac_cfg.inlier_threshold_m > 0.0
        && ransac_cfg.confidence > 0.0
        && ransac_cfg.confidence < 1.0)
    {
        return Err(RefineError::InvalidConfig(
            "RANSAC needs inlier_threshold_m > 0 and 0 < confidence < 1",
        ));
    }
    let samples = sampling::sample_correspondences(cfg, input, true);
    let c = &samples.correspondences;
    let too_few = |stage, found| RefineError::TooFewPoints {
        stage,
        found,
        required: cfg.min_points,
    };
    if c.len() < cfg.min_points {
        return Err(too_few("3D-3D correspondences", c.len()));
    }
    let p0: Vec<_> = c.iter().map(|c| c.p0).collect();
    // `need_depth1` sampling sets p1 on every kept correspondence.
    let p1: Vec<_> = c.iter().filter_map(|c| c.p1).collect();
    let consensus = ransac::ransac(ransac_cfg, &p0, &p1).ok_or(too_few("RANSAC inliers", 0))?;
    let kept: Vec<Correspondence> = c
        .iter()
        .zip(&consensus.inliers)
        .filter_map(|(c, &i)| i.then_some(*c))
        .collect();
    if kept.len() < cfg.min_points {
        return Err(too_few("RANSAC inliers", kept.len()));
    }
    finish(
        cfg,
        &input.intrinsics,
        &observations(&kept),
        &consensus.cam1_from_cam0,
        samples.candidates,
        samples.occlusion,
    )
}

#[cfg(test)]
mod tests;
