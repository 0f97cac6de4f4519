//! What the refinement takes and gives (paper section 4.2): its settings
//! ([`RefineConfig`]), a frame pair's inputs ([`RefineInput`]), the result
//! ([`RefineResult`]) and what can go wrong ([`RefineError`]).

use thiserror::Error;

use super::gauss_newton::SolverSettings;
use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, FlowField, Mask, Plane};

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
    pub(super) fn validate(&self) -> Result<(), RefineError> {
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

    pub(super) fn solver(&self) -> SolverSettings {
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

    pub(super) fn validate(&self) -> Result<(), RefineError> {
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

pub(super) fn check_size<T>(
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
