//! The per-pair stages after flow and rigidity are known: pose refinement (paper section
//! 4.2, or a baseline) and composition (equations 3-5). Pure: frames, flows and masks in,
//! camera motion, motion fields and statistics out.

use crate::camera::Se3;
use crate::frame::{FlowField, Mask, RgbdFrame};
use crate::motion::{self, MotionFields};
use crate::refine::{self, RansacConfig, RefineConfig, RefineInput};

/// How the camera motion is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseMethod {
    /// Robust Gauss-Newton on the rigid, consistent correspondences (section 4.2).
    Refine,
    /// 3-point RANSAC on the 3D-3D correspondences, refined on its inliers (baseline).
    Ransac,
}

impl PoseMethod {
    /// The name written to `PairStats.pose_source`.
    pub fn name(self) -> &'static str {
        match self {
            PoseMethod::Refine => "refine",
            PoseMethod::Ransac => "ransac",
        }
    }
}

/// Settings of the pose stage.
#[derive(Clone, Debug)]
pub struct PoseConfig {
    /// Method.
    pub method: PoseMethod,
    /// Refinement settings (also used after RANSAC).
    pub refine: RefineConfig,
    /// RANSAC settings.
    pub ransac: RansacConfig,
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            method: PoseMethod::Refine,
            refine: RefineConfig::default(),
            ransac: RansacConfig::default(),
        }
    }
}

/// What the flow and rigidity stages delivered for a pair.
pub struct PairInputs<'a> {
    /// Frame t.
    pub frame0: &'a RgbdFrame,
    /// Frame t+1.
    pub frame1: &'a RgbdFrame,
    /// Flow t → t+1.
    pub forward_flow: &'a FlowField,
    /// Flow t+1 → t.
    pub backward_flow: &'a FlowField,
    /// Rigidity of frame t (255 rigid); `None` = every pixel rigid ("refine only").
    pub rigidity0: Option<&'a Mask>,
    /// Rigidity of frame t+1.
    pub rigidity1: Option<&'a Mask>,
    /// Initial camera motion (the RTN pose, or identity).
    pub init: Se3,
}

/// The result of a pair.
#[derive(Clone, Debug)]
pub struct PairResult {
    /// C1: frame-t camera coordinates → frame-(t+1) camera coordinates.
    pub cam1_from_cam0: Se3,
    /// Ego-motion flow, projected scene flow and 3D scene flow.
    pub motion: MotionFields,
    /// Rigidity of frame t as output (255 rigid, 0 moving).
    pub rigidity: Mask,
    /// Points that entered the refinement.
    pub points_used: usize,
    /// Inliers at convergence.
    pub inliers: usize,
    /// Final residual, pixels (RMS over inliers).
    pub residual_px: f64,
    /// Iterations run.
    pub iterations: usize,
    /// False when the pose stage failed and `init` was kept; `failure` says why.
    pub refined: bool,
    /// Why the pose stage failed, or why it ran without the rigidity.
    pub failure: Option<String>,
}

/// Why a pair cannot be processed at all.
#[derive(Debug, thiserror::Error)]
pub enum PairError {
    /// Inputs of different sizes or invalid intrinsics.
    #[error("{0}")]
    Inputs(String),
}

/// Estimates the camera motion of a pair and composes the motion fields. A pose stage
/// that finds too few correspondences keeps `init` (as the reference does) and says so.
pub fn estimate_pair(cfg: &PoseConfig, inputs: &PairInputs) -> Result<PairResult, PairError> {
    let f0 = inputs.frame0;
    let mut refine_input = RefineInput::new(
        f0.intrinsics,
        &f0.depth_m,
        inputs.forward_flow,
        inputs.backward_flow,
    );
    refine_input.depth1_m = Some(&inputs.frame1.depth_m);
    refine_input.rigidity0 = inputs.rigidity0;
    refine_input.rigidity1 = inputs.rigidity1;
    let run = |input: &RefineInput| match cfg.method {
        PoseMethod::Refine => refine::refine_camera_motion(&cfg.refine, input, &inputs.init),
        PoseMethod::Ransac => refine::ransac_camera_motion(&cfg.refine, &cfg.ransac, input),
    };
    let mut result = run(&refine_input);
    let mut rigidity_dropped = None;
    if let (Err(refine::RefineError::TooFewPoints { found, .. }), Some(_)) =
        (&result, inputs.rigidity0)
    {
        // The rigidity left too few static points (a mask that calls nearly everything
        // moving): refine without it rather than keep the initial pose, and say so.
        rigidity_dropped = Some(*found);
        refine_input.rigidity0 = None;
        refine_input.rigidity1 = None;
        result = run(&refine_input);
    }
    let (cam1_from_cam0, points_used, inliers, residual_px, iterations, refined, failure) =
        match result {
            Ok(r) => (
                r.cam1_from_cam0,
                r.points_used,
                r.inliers,
                r.residual_px,
                r.iterations,
                true,
                rigidity_dropped
                    .map(|n| format!("the rigidity left {n} static points; refined without it")),
            ),
            Err(refine::RefineError::TooFewPoints { .. })
            | Err(refine::RefineError::MissingDepth1) => {
                let why = result.err().map(|e| e.to_string());
                (inputs.init, 0, 0, f64::NAN, 0, false, why)
            }
            Err(e) => return Err(PairError::Inputs(e.to_string())),
        };
    let motion = motion::compose(
        &f0.intrinsics,
        &f0.depth_m,
        &inputs.frame1.depth_m,
        inputs.forward_flow,
        &cam1_from_cam0,
    )
    .map_err(|e| PairError::Inputs(e.to_string()))?;
    let rigidity = match inputs.rigidity0 {
        Some(m) => m.clone(),
        None => Mask::filled(f0.color.width, f0.color.height, 255),
    };
    Ok(PairResult {
        cam1_from_cam0,
        motion,
        rigidity,
        points_used,
        inliers,
        residual_px,
        iterations,
        refined,
        failure,
    })
}

/// Fraction of a rigidity mask's pixels that are rigid (≥ 128).
pub fn rigid_ratio(rigidity: &Mask) -> f64 {
    if rigidity.is_empty() {
        return 0.0;
    }
    rigidity
        .data
        .iter()
        .filter(|&&v| refine::is_rigid(v))
        .count() as f64
        / rigidity.len() as f64
}
