//! The per-pair stages after flow and rigidity are known: pose refinement (paper section
//! 4.2, a baseline, or the RTN's own pose of section 4.1), the dense RGB-D alignment that
//! follows it (`refine::direct`, not in the paper) and composition (equations 3-5). Pure:
//! frames, flows and masks in, camera motion, motion fields and statistics out.
//!
//! With the RTN and its check, the geometry has the last word on real sensors
//! (`refine::explained`): a solve on every pixel that explains the image and the
//! network's moving pixels within the flow's own error refutes the network's mask for the
//! pose (or, where the mask's own motion contradicts its moving claims, outweighs it: the
//! pose from every pixel, the mask checked for the output only), and the output mask's
//! moving regions that the final motion explains are static.

use crate::camera::Se3;
use crate::flow::consistency::{occlusion_from_round_trip, occlusion_mask, round_trip_error_px};
use crate::frame::{FlowField, Mask, RgbdFrame};
use crate::motion::{self, MotionFields};
use crate::refine::depth_guide::{DepthGuide, DepthGuideConfig};
use crate::refine::direct::{DirectConfig, DirectInput};
use crate::refine::explained::{
    self, ExplainConfig, FlowUncertainty, RefutationRule, RegionThresholds,
};
use crate::refine::photometric;
use crate::refine::{self, RansacConfig, RefineConfig, RefineInput};

/// How the camera motion is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseMethod {
    /// Robust Gauss-Newton on the rigid, consistent correspondences (section 4.2).
    Refine,
    /// 3-point RANSAC on the 3D-3D correspondences, refined on its inliers (baseline).
    Ransac,
    /// The RTN's own camera motion (section 4.1), unrefined and unaligned: table 2's
    /// "Our RTN Pose" row. The output mask is the network's, thresholded and snapped to
    /// the depth edges; nothing checks it against a motion.
    Rtn,
}

impl PoseMethod {
    /// The name written to `PairStats.pose_source`.
    pub fn name(self) -> &'static str {
        match self {
            PoseMethod::Refine => "refine",
            PoseMethod::Ransac => "ransac",
            PoseMethod::Rtn => "rtn",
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
    /// Check a given rigidity against the geometry and refine once more (see
    /// [`verify_rigidity`]); `None` keeps the mask as given.
    pub verify: Option<VerifyConfig>,
    /// Dense RGB-D alignment of the rigid region after the flow-based estimate (see
    /// [`refine::direct`]); `None` ends with the flow-based pose, as the paper does.
    pub direct: Option<DirectConfig>,
    /// The output mask calls a pixel rigid from this graded rigidity (the RTN's rigid
    /// probability × 255; see [`crate::rtn::model::RtnOutput`]); the pose stage always takes
    /// the network's own decision ([`refine::is_rigid`], 128). A binary mask (ground
    /// truth, 0 / 255) comes out the same for any value in 1-255.
    pub output_rigid_from: u8,
    /// Snap a given rigidity to frame t's depth edges (see [`refine::depth_guide`]):
    /// the network's frame-t mask where the geometric check starts from it, and the
    /// output mask. `None` keeps the thresholded masks.
    pub depth_guide: Option<DepthGuideConfig>,
}

/// [`PoseConfig::output_rigid_from`] by default: a rigid probability of 0.35 (89.25,
/// rounded up). The RTN's class-balanced loss weights up the moving class (the rarer one
/// in its training batches), so the network calls a pixel moving before moving is the
/// likelier class. That caution suits the pose stage, which wants no mover among its
/// points; the output mask scores better a little lower (models/EXPERIMENTS.md,
/// "The output threshold": mean IoU 0.691 → 0.710 on `high` seeds 201-216, where 0.3
/// and 0.35 tied).
pub const DEFAULT_OUTPUT_RIGID_FROM: u8 = 90;

/// Thresholds of the geometric rigidity check that follows the first refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerifyConfig {
    /// For the second refinement, a pixel whose optical flow is within this of its
    /// ego-motion flow is rigid, px (generous: more static points, better conditioned).
    pub rigid_below_px: f32,
    /// For the output mask, the same test with a much stricter threshold, px: DIS flow on
    /// a slowly moving object is often within half a pixel of the ego-motion flow, so a
    /// loose threshold hands the network's moving pixels back to the static class
    /// (0.5 px turned 18-43 % of the movers rigid on held-out `high` logs; 0.1 px keeps
    /// the network's call there).
    pub output_rigid_below_px: f32,
    /// A pixel called rigid whose flow differs from its ego-motion flow by more than
    /// this is moving, px.
    pub moving_above_px: f32,
    /// The calibrated test: a pixel whose flow the camera motion explains within the
    /// flow's own error is rigid (see [`refine::explained`]).
    pub explain: ExplainConfig,
    /// When a moving region of the output mask is static as a whole (see
    /// [`explained::calibrated_rigidity`]).
    pub regions: RegionThresholds,
    /// When the camera motion of every pixel replaces the one from the network's mask.
    pub refutation: RefutationRule,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            rigid_below_px: 1.0,
            output_rigid_below_px: 0.1,
            moving_above_px: 3.0,
            explain: ExplainConfig::default(),
            regions: RegionThresholds::default(),
            refutation: RefutationRule::default(),
        }
    }
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            method: PoseMethod::Refine,
            refine: RefineConfig::default(),
            ransac: RansacConfig::default(),
            // Opt-in: for a learned mask (process turns it on with --rigidity rtn);
            // a ground-truth mask is kept as it is.
            verify: None,
            direct: Some(DirectConfig::default()),
            output_rigid_from: DEFAULT_OUTPUT_RIGID_FROM,
            // Opt-in, like the check: for a learned mask.
            depth_guide: None,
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
    /// Rigidity of frame t (≥ 128 rigid, graded by the RTN); `None` = every pixel rigid
    /// ("refine only").
    pub rigidity0: Option<&'a Mask>,
    /// Rigidity of frame t+1.
    pub rigidity1: Option<&'a Mask>,
    /// Frame t's rigidity for the output mask only (the RTN's larger-input pass), in
    /// place of `rigidity0` there; `None` uses `rigidity0`.
    pub output_rigidity0: Option<&'a Mask>,
    /// Initial camera motion (the RTN pose, or identity).
    pub init: Se3,
}

impl PairInputs<'_> {
    /// The network's frame-t mask for the output: the larger pass's where there is one.
    fn output_mask0(&self) -> Option<&Mask> {
        self.rigidity0
            .map(|mask0| self.output_rigidity0.unwrap_or(mask0))
    }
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
    /// False when the camera motion is `init`: the pose stage failed (`failure` says why)
    /// or the method is [`PoseMethod::Rtn`], whose estimate `init` is.
    pub refined: bool,
    /// True when the dense alignment ran and its pose was kept (see [`refine::direct`]).
    pub aligned: bool,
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
    // Frame t's depth as the guide of its masks, prepared once for both.
    let mut depth_guide = match (&cfg.depth_guide, inputs.rigidity0) {
        (Some(guide), Some(_)) => Some(DepthGuide::new(&f0.depth_m, guide)),
        _ => None,
    };
    if cfg.method == PoseMethod::Rtn {
        return network_pair(cfg, inputs, depth_guide.as_mut());
    }
    // The flows' round trip, measured once: the forward-backward occlusion of every
    // refinement, the alignment, the output check and the scene flow, and the flow's
    // own error for the checks.
    let round_trip = round_trip_error_px(inputs.forward_flow, inputs.backward_flow);
    let occlusion = occlusion_from_round_trip(&round_trip, cfg.refine.consistency_threshold_px);
    let mut refine_input = RefineInput::new(
        f0.intrinsics,
        &f0.depth_m,
        inputs.forward_flow,
        inputs.backward_flow,
    );
    refine_input.occlusion = Some(&occlusion);
    refine_input.depth1_m = Some(&inputs.frame1.depth_m);
    refine_input.rigidity0 = inputs.rigidity0;
    refine_input.rigidity1 = inputs.rigidity1;
    let run = |input: &RefineInput| match cfg.method {
        PoseMethod::Ransac => refine::ransac_camera_motion(&cfg.refine, &cfg.ransac, input),
        // `PoseMethod::Rtn` returned above.
        PoseMethod::Refine | PoseMethod::Rtn => {
            refine::refine_camera_motion(&cfg.refine, input, &inputs.init)
        }
    };
    // The refinement on every pixel, which the check below compares the masked one with
    // (same flows, same occlusion, same start), runs beside it: it does not depend on
    // it, and where the mask leaves too few static points it is that refinement's retry.
    let mut all_pixel_input = refine_input;
    all_pixel_input.rigidity0 = None;
    all_pixel_input.rigidity1 = None;
    let compares =
        cfg.method == PoseMethod::Refine && inputs.rigidity0.is_some() && cfg.verify.is_some();
    let (mut result, mut all_pixel) = if compares {
        let (masked, every_pixel) = rayon::join(|| run(&refine_input), || run(&all_pixel_input));
        (masked, Some(every_pixel))
    } else {
        (run(&refine_input), None)
    };
    let mut rigidity_dropped = None;
    if let (Err(refine::RefineError::TooFewPoints { found, .. }), Some(_)) =
        (&result, inputs.rigidity0)
    {
        // The rigidity left too few static points (a mask that calls nearly everything
        // moving): refine without it rather than keep the initial pose, and say so.
        rigidity_dropped = Some(*found);
        refine_input = all_pixel_input;
        result = match all_pixel.take() {
            Some(every_pixel) => every_pixel,
            None => run(&refine_input),
        };
    }
    // The flow's own error, for the calibrated tests (the RTN path with the check on).
    let uncertainty = match (inputs.rigidity0, cfg.verify, cfg.method) {
        (Some(_), Some(verify), PoseMethod::Refine) => Some(
            explained::uncertainty_from_round_trip(round_trip, &verify.explain),
        ),
        _ => None,
    };
    // The network's mask helps the pose only where its static pixels are the scene's:
    // a solve on every pixel that explains clearly more of the image within the flow's
    // error refutes it (a static room the network calls moving), and the pair goes on
    // from that motion as where the mask is dropped: no check, no second refinement,
    // the alignment on every pixel.
    let mut mask_refuted = false;
    // The all-pixel motion carries the pose, the network's mask only the output (see
    // `MotionComparison::outweighs_mask`): the check runs on that motion, with no second
    // refinement, and the alignment takes every pixel.
    let mut mask_outweighed = false;
    if let (Ok(first), Some(unc), Some(mask0), Some(verify), None) = (
        &result,
        &uncertainty,
        inputs.rigidity0,
        cfg.verify,
        rigidity_dropped,
    ) {
        if let Some(Ok(alt)) = all_pixel.take() {
            let comparison = unc.compare_motions(
                &f0.intrinsics,
                &f0.depth_m,
                inputs.forward_flow,
                &first.cam1_from_cam0,
                &alt.cam1_from_cam0,
                mask0,
                4,
            );
            if comparison.refutes_mask(&verify.refutation) {
                result = Ok(alt);
                mask_refuted = true;
            } else if comparison.outweighs_mask(&verify.refutation, &verify.regions) {
                result = Ok(alt);
                mask_outweighed = true;
            }
        }
    }
    // A mask dropped for too few static points that the motion of every pixel then
    // refutes, by the output's own region rule with the network's moving claims as one
    // region (a static room called moving), is the calibrated decision at work, not a
    // pose computed without help: no note. One it does not refute (a scene that does
    // move) keeps the note.
    let drop_refuted = match (
        rigidity_dropped,
        &result,
        &uncertainty,
        inputs.rigidity0,
        cfg.verify,
    ) {
        (Some(_), Ok(r), Some(unc), Some(mask0), Some(verify)) => unc
            .compare_motions(
                &f0.intrinsics,
                &f0.depth_m,
                inputs.forward_flow,
                &r.cam1_from_cam0,
                &r.cam1_from_cam0,
                mask0,
                4,
            )
            .second_explained_moving_share()
            .is_some_and(|share| verify.regions.refutes(share)),
        _ => false,
    };
    // The checked mask the second refinement used (the RTN path with the check on), or,
    // where the all-pixel motion outweighs the mask, the mask checked against it.
    let mut checked: Option<Mask> = None;
    if let (Ok(first), Some(mask0), Some(verify), PoseMethod::Refine, None, false) = (
        &result,
        inputs.rigidity0,
        cfg.verify,
        cfg.method,
        rigidity_dropped,
        mask_refuted,
    ) {
        let ego = motion::ego_motion_flow(&f0.intrinsics, &f0.depth_m, &first.cam1_from_cam0)
            .map_err(|e| PairError::Inputs(e.to_string()))?;
        // The check starts from the network's mask snapped to the depth edges, at block
        // precision (the check decides each pixel again): the first refinement kept the
        // network's cautious mask (no mover among its points), the check's geometry then
        // decides the pixels the two disagree on (models/EXPERIMENTS.md, "The depth
        // guide in the check").
        let guided0 = match depth_guide.as_mut() {
            Some(guide) => Some(snap_coarse(guide, mask0)?),
            None => None,
        };
        let start = guided0.as_ref().unwrap_or(mask0);
        let fitted = uncertainty
            .as_ref()
            .map(|u| with_model_floor(u, inputs.forward_flow, &ego, Some(start)));
        let mask = verify_rigidity(
            start,
            inputs.forward_flow,
            &ego,
            &CheckThresholds {
                rigid_below_px: verify.rigid_below_px,
                moving_above_px: verify.moving_above_px,
                uncertainty: fitted.as_ref(),
            },
            // Occluded pixels are outside the refinements and the alignment anyway.
            None,
        );
        if mask_outweighed {
            checked = Some(mask);
        } else {
            let mut second = refine_input;
            second.rigidity0 = Some(&mask);
            // The checked mask already says which flow targets move with the camera; frame
            // t+1's unchecked mask would veto the pixels the check gave back.
            second.rigidity1 = None;
            // A second solve that fails keeps the first (its error is not the pair's).
            // So does one that explains clearly less of the image than the first.
            if let Ok(r) = refine::refine_camera_motion(&cfg.refine, &second, &first.cam1_from_cam0)
            {
                let holds = uncertainty.as_ref().is_none_or(|u| {
                    u.compare_motions(
                        &f0.intrinsics,
                        &f0.depth_m,
                        inputs.forward_flow,
                        &first.cam1_from_cam0,
                        &r.cam1_from_cam0,
                        &mask,
                        4,
                    )
                    .second_holds(verify.refutation.margin)
                });
                if holds {
                    result = Ok(r);
                    checked = Some(mask);
                }
            }
        }
    }
    let (mut cam1_from_cam0, points_used, inliers, residual_px, iterations, refined, failure) =
        match &result {
            Ok(r) => (
                r.cam1_from_cam0,
                r.points_used,
                r.inliers,
                r.residual_px,
                r.iterations,
                true,
                rigidity_dropped
                    .filter(|_| !drop_refuted)
                    .map(|n| format!("the rigidity left {n} static points; refined without it")),
            ),
            Err(refine::RefineError::TooFewPoints { .. })
            | Err(refine::RefineError::MissingDepth1) => {
                let why = result.as_ref().err().map(|e| e.to_string());
                (inputs.init, 0, 0, f64::NAN, 0, false, why)
            }
            Err(e) => return Err(PairError::Inputs(e.to_string())),
        };
    // Dense alignment of the rigid region from the flow pose (refine::direct): on the
    // mask the last refinement used, without the pixels the flows call occluded.
    let mut aligned = false;
    if let (Some(direct), Ok(_)) = (&cfg.direct, &result) {
        let support = match (&checked, rigidity_dropped) {
            _ if mask_outweighed => None,
            (Some(mask), _) => Some(mask),
            (None, None) if !mask_refuted => inputs.rigidity0,
            (None, _) => None,
        };
        let input = DirectInput {
            intrinsics: f0.intrinsics,
            color0: &f0.color,
            color1: &inputs.frame1.color,
            depth0_m: &f0.depth_m,
            depth1_m: &inputs.frame1.depth_m,
            rigidity0: support,
            occlusion: Some(&occlusion),
        };
        let outcome = refine::direct::align(direct, &input, &cam1_from_cam0)
            .map_err(|e| PairError::Inputs(e.to_string()))?;
        aligned = outcome.accepted;
        cam1_from_cam0 = outcome.cam1_from_cam0;
    }
    let motion = compose(
        inputs,
        &cam1_from_cam0,
        Some(&occlusion),
        cfg.refine.consistency_threshold_px,
    )?;
    // The output mask: the check once more, stricter, against the final motion, from the
    // mask the checked refinement used; or, where the mask was dropped (it left too few
    // static points) and the pose came from every pixel, from all rigid, as that pose
    // assumed, instead of the mask the pose refuted. A mask refuted by the all-pixel
    // motion is still checked from (the calibrated decision below judges its regions).
    let output_mask0 = inputs.output_mask0();
    let check_from = match (output_mask0, &checked, rigidity_dropped, &result) {
        (Some(mask0), Some(_), _, _) => Some(std::borrow::Cow::Borrowed(mask0)),
        (Some(mask0), None, None, Ok(_)) if mask_refuted => Some(std::borrow::Cow::Borrowed(mask0)),
        (Some(_), None, Some(_), Ok(_)) => Some(std::borrow::Cow::Owned(all_rigid_like(f0))),
        _ => None,
    };
    // Two independent parts, side by side: the output mask (the check once more, then
    // the snap to the depth edges), and what the calibrated decision judges it by (the
    // final motion's fit and its verdict on every pixel).
    let (rigidity, judged) = rayon::join(
        || -> Result<Mask, PairError> {
            let mut rigidity = match (check_from, cfg.verify, output_mask0) {
                (Some(start), Some(verify), _) => verify_rigidity(
                    &start,
                    inputs.forward_flow,
                    &motion.ego_motion_flow,
                    &CheckThresholds {
                        rigid_below_px: verify.output_rigid_below_px,
                        moving_above_px: verify.moving_above_px,
                        // The calibrated decision follows the snap, region by region.
                        uncertainty: None,
                    },
                    result.is_ok().then_some(&occlusion),
                ),
                (_, _, Some(mask0)) => mask0.clone(),
                (_, _, None) => all_rigid_like(f0),
            };
            // The output is binary: the check set what the geometry decides, the rest is
            // the network's graded call, thresholded where it is calibrated.
            binarize(&mut rigidity, cfg.output_rigid_from);
            // Its boundaries, blurred at the network's resolution, moved to the depth
            // edges.
            if let (Some(guide), Some(_)) = (depth_guide.as_mut(), output_mask0) {
                rigidity = snap(guide, &rigidity)?;
            }
            Ok(rigidity)
        },
        || {
            let (u, verify) = (uncertainty.as_ref()?, cfg.verify?);
            // The final motion's own fit on the checked mask sets the floor of the
            // output's calibrated test (see `refine::explained`).
            let fitted = with_model_floor(
                u,
                inputs.forward_flow,
                &motion.ego_motion_flow,
                checked.as_ref(),
            );
            let residuals = explained::motion_residuals_px(
                &f0.intrinsics,
                &f0.depth_m,
                inputs.forward_flow,
                &motion.ego_motion_flow,
                &cam1_from_cam0,
                verify.explain.nearest_depth_m,
            );
            let verdicts = fitted.verdicts(&residuals);
            Some((fitted, verify, verdicts))
        },
    );
    let mut rigidity = rigidity?;
    // Last, the calibrated decision: what the final motion explains within the flow's
    // error, or lines up in the images where the flow is wrong, is not moving, whatever
    // the network and the snap said.
    if let Some((u, verify, verdicts)) = &judged {
        let moving = |i: usize| rigidity.data.get(i).is_some_and(|&v| !refine::is_rigid(v));
        let usable = |i: usize| u.round_trip_px.data.get(i).is_some_and(|e| e.is_finite());
        let images = photometric::warp_evidence(
            &f0.color,
            &inputs.frame1.color,
            inputs.forward_flow,
            &motion.ego_motion_flow,
            moving,
            usable,
        );
        rigidity = explained::calibrated_rigidity(
            &rigidity,
            &f0.depth_m,
            verdicts,
            Some(&images),
            &verify.regions,
        );
    }
    Ok(PairResult {
        cam1_from_cam0,
        motion,
        rigidity,
        points_used,
        inliers,
        residual_px,
        iterations,
        refined,
        aligned,
        failure,
    })
}

/// The pair with the network's own camera motion ([`PoseMethod::Rtn`]): no refinement,
/// no alignment, no check; the output mask is the network's, thresholded where the full
/// path thresholds what its check leaves undecided, and snapped to the depth edges.
fn network_pair(
    cfg: &PoseConfig,
    inputs: &PairInputs,
    depth_guide: Option<&mut DepthGuide>,
) -> Result<PairResult, PairError> {
    let motion = compose(
        inputs,
        &inputs.init,
        None,
        cfg.refine.consistency_threshold_px,
    )?;
    let mut rigidity = match inputs.output_mask0() {
        Some(mask0) => mask0.clone(),
        None => all_rigid_like(inputs.frame0),
    };
    binarize(&mut rigidity, cfg.output_rigid_from);
    if let Some(guide) = depth_guide {
        rigidity = snap(guide, &rigidity)?;
    }
    Ok(PairResult {
        cam1_from_cam0: inputs.init,
        motion,
        rigidity,
        points_used: 0,
        inliers: 0,
        residual_px: f64::NAN,
        iterations: 0,
        // Not a failure: this method's estimate is the network's.
        refined: false,
        aligned: false,
        failure: None,
    })
}

/// `uncertainty` with its floor raised to the fit of the motion whose ego-motion flow
/// is `ego` on the pixels `support` calls rigid (on every pixel without one).
fn with_model_floor(
    uncertainty: &FlowUncertainty,
    optical_flow: &FlowField,
    ego: &FlowField,
    support: Option<&Mask>,
) -> FlowUncertainty {
    let floor = uncertainty.model_floor_px(optical_flow, ego, support);
    uncertainty.with_floor_at_least(floor.unwrap_or(0.0))
}

/// An all-rigid mask of `frame`'s size (what "no rigidity" means).
fn all_rigid_like(frame: &RgbdFrame) -> Mask {
    Mask::filled(frame.color.width, frame.color.height, 255)
}

/// `mask` made binary: 255 from `rigid_from` up, else 0.
fn binarize(mask: &mut Mask, rigid_from: u8) {
    for v in &mut mask.data {
        *v = if *v >= rigid_from { 255 } else { 0 };
    }
}

/// `mask` snapped to the depth edges of its frame; a mask of another size than the
/// frame's depth is an input error.
fn snap(guide: &mut DepthGuide, mask: &Mask) -> Result<Mask, PairError> {
    guide
        .rigidity(mask)
        .map_err(|(w, h)| size_error((w, h), mask))
}

/// A mask that is not of its frame's depth size `(w, h)`.
fn size_error((w, h): (usize, usize), mask: &Mask) -> PairError {
    PairError::Inputs(format!(
        "frame t's depth is {w}×{h}, its rigidity {}×{}",
        mask.width, mask.height
    ))
}

/// [`snap`] at the filter's working resolution ([`DepthGuide::coarse_rigidity`]).
fn snap_coarse(guide: &mut DepthGuide, mask: &Mask) -> Result<Mask, PairError> {
    guide
        .coarse_rigidity(mask)
        .map_err(|(w, h)| size_error((w, h), mask))
}

/// The motion fields (eqs. 3-5) of a pair under a camera motion. The 3D scene flow is
/// NaN where the 3D motion of the pixel is not known: besides what eq. 3 itself cannot
/// answer (`motion::compose`: no depth, a flow target outside the image or on a depth
/// edge), the pixels whose flow fails the forward-backward check of section 4.2
/// (occluded in frame t+1, or the flow is wrong there): their flow target is another
/// surface, and eq. 3 would report the distance to it as motion. `occlusion` is that
/// check when the refinement already made it (same flows, same threshold), else it is
/// made here with `consistency_threshold_px`.
fn compose(
    inputs: &PairInputs,
    cam1_from_cam0: &Se3,
    occlusion: Option<&Mask>,
    consistency_threshold_px: f32,
) -> Result<MotionFields, PairError> {
    let mut motion = motion::compose(
        &inputs.frame0.intrinsics,
        &inputs.frame0.depth_m,
        &inputs.frame1.depth_m,
        inputs.forward_flow,
        cam1_from_cam0,
    )
    .map_err(|e| PairError::Inputs(e.to_string()))?;
    let computed;
    let occlusion = match occlusion {
        Some(m) => m,
        None => {
            computed = occlusion_mask(
                inputs.forward_flow,
                inputs.backward_flow,
                consistency_threshold_px,
            );
            &computed
        }
    };
    unknown_where_occluded(&mut motion.scene_flow_m, occlusion)?;
    Ok(motion)
}

/// Sets the scene flow to NaN at every pixel `occlusion` marks (non-zero).
fn unknown_where_occluded(
    scene_flow_m: &mut motion::SceneFlowField,
    occlusion: &Mask,
) -> Result<(), PairError> {
    if (occlusion.width, occlusion.height) != (scene_flow_m.width, scene_flow_m.height) {
        return Err(PairError::Inputs(format!(
            "the occlusion map is {}×{}, the scene flow {}×{}",
            occlusion.width, occlusion.height, scene_flow_m.width, scene_flow_m.height
        )));
    }
    for (sf, &o) in scene_flow_m.data.iter_mut().zip(&occlusion.data) {
        if o != 0 {
            *sf = [f32::NAN; 3];
        }
    }
    Ok(())
}

/// How [`verify_rigidity`] decides a pixel.
#[derive(Clone, Copy, Debug)]
pub struct CheckThresholds<'a> {
    /// A residual below this is rigid, px.
    pub rigid_below_px: f32,
    /// A residual above this is moving (unless occluded), px.
    pub moving_above_px: f32,
    /// A residual within the flow's own error there is rigid too.
    pub uncertainty: Option<&'a FlowUncertainty>,
}

/// The rigidity of frame t checked against a camera motion: where the optical flow
/// agrees with the ego-motion flow (eq. 4) within `rigid_below_px` the pixel is rigid,
/// where a pixel called rigid disagrees by more than `moving_above_px` it is moving, and
/// elsewhere (or where either flow is unknown) the mask stands. A learned mask errs on
/// unseen objects and scenes; the flow residual is evidence the network did not see.
/// A pixel marked in `occlusion` (255: the flow fails the forward-backward check) is not
/// made moving: its residual says more about the flow than about the pixel (DIS drags a
/// mover's flow into the static pixels it uncovers and covers).
pub fn verify_rigidity(
    rigidity: &Mask,
    optical_flow: &FlowField,
    ego_motion_flow: &FlowField,
    thresholds: &CheckThresholds,
    occlusion: Option<&Mask>,
) -> Mask {
    let CheckThresholds {
        rigid_below_px,
        moving_above_px,
        uncertainty,
    } = *thresholds;
    let mut out = rigidity.clone();
    let occluded = |i: usize| occlusion.is_some_and(|m| m.data.get(i).is_some_and(|&o| o != 0));
    let pixels = out
        .data
        .iter_mut()
        .zip(&optical_flow.data)
        .zip(&ego_motion_flow.data)
        .enumerate();
    for (i, ((rigid, flow), ego)) in pixels {
        let residual_px = explained::residual(flow, ego);
        if !residual_px.is_finite() {
            continue;
        }
        let explained = uncertainty.is_some_and(|u| u.explains(i, residual_px) == Some(true));
        if residual_px < rigid_below_px || explained {
            *rigid = 255;
        } else if residual_px > moving_above_px && !occluded(i) {
            *rigid = 0;
        }
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    #[test]
    fn occluded_pixels_have_no_scene_flow() {
        // Section 4.2's forward-backward check says where the flow target is another
        // surface: the scene flow there is unknown (NaN), elsewhere it is kept; a map of
        // another size is an input error.
        let mut sf = Plane::filled(3, 1, [0.1f32, 0.0, 0.0]);
        let occ = Mask::from_vec(3, 1, vec![0, 255, 0]).unwrap();
        unknown_where_occluded(&mut sf, &occ).unwrap();
        assert!(sf.data[1].iter().all(|c| c.is_nan()));
        assert_eq!(sf.data[0], [0.1, 0.0, 0.0]);
        assert_eq!(sf.data[2], [0.1, 0.0, 0.0]);
        assert!(unknown_where_occluded(&mut sf, &Mask::filled(2, 1, 0)).is_err());
    }

    /// The first pair of a small synthetic `mid` sequence (96 × 72, seed 3): its steps
    /// (ground truth) and its two frames.
    fn mid_synth_pair() -> (Vec<crate::synth::SynthStep>, RgbdFrame, RgbdFrame) {
        use crate::synth::{SynthConfig, SynthPreset, SynthSequence};
        let cfg = SynthConfig::new(SynthPreset::Mid, 3, 2).with_size(96, 72);
        let steps: Vec<_> = SynthSequence::new(&cfg).unwrap().iter().collect();
        let (f0, f1) = (steps[0].frame.to_rgbd(), steps[1].frame.to_rgbd());
        (steps, f0, f1)
    }

    /// The inputs of a synth pair with its exact flows, frame t's rigidity `mask0`, frame
    /// t+1's `mask1` and the start `init`.
    fn exact_flow_inputs<'a>(
        (f0, f1): (&'a RgbdFrame, &'a RgbdFrame),
        gt: &'a crate::synth::SynthPairGt,
        (mask0, mask1): (&'a Mask, Option<&'a Mask>),
        init: Se3,
    ) -> PairInputs<'a> {
        PairInputs {
            frame0: f0,
            frame1: f1,
            forward_flow: &gt.optical_flow,
            backward_flow: &gt.optical_flow_backward,
            rigidity0: Some(mask0),
            rigidity1: mask1,
            output_rigidity0: None,
            init,
        }
    }

    /// A mask that calls every pixel moving is dropped (too few static points) and the
    /// pose comes from all pixels; the output rigidity is then the check of an all-rigid
    /// start against that pose, not the refuted mask, and the drop, refuted by the geometry,
    /// leaves no note: on a synth pair with exact flow it
    /// matches the ground truth on most pixels (the dropped mask would score 0 on the
    /// static ones).
    #[test]
    fn a_dropped_mask_gives_way_to_the_check_against_the_final_motion() {
        let (steps, f0, f1) = mid_synth_pair();
        let gt = steps[0].pair.as_ref().unwrap();
        let all_moving = Mask::filled(96, 72, 0);
        let inputs = exact_flow_inputs(
            (&f0, &f1),
            gt,
            (&all_moving, Some(&all_moving)),
            Se3::identity(),
        );
        let pose = PoseConfig {
            verify: Some(VerifyConfig::default()),
            direct: None,
            ..PoseConfig::default()
        };
        let result = estimate_pair(&pose, &inputs).unwrap();
        // The motion of every pixel explains most of what the mask called moving (the
        // scene is mostly static): the drop is a refutation, with no note of it.
        assert_eq!(result.failure, None);
        assert!(result.refined);
        let truth = &steps[0].frame.rigidity;
        let (mut static_px, mut static_kept, mut agree) = (0usize, 0usize, 0usize);
        for (&out, &want) in result.rigidity.data.iter().zip(&truth.data) {
            let (out, want) = (refine::is_rigid(out), refine::is_rigid(want));
            static_px += want as usize;
            static_kept += (want && out) as usize;
            agree += (out == want) as usize;
        }
        let n = truth.data.len() as f64;
        assert!(static_px as f64 > 0.5 * n, "a mostly static scene");
        assert!(
            static_kept as f64 > 0.95 * static_px as f64,
            "{static_kept} of {static_px} static pixels rigid"
        );
        assert!(agree as f64 > 0.85 * n, "agreement {}", agree as f64 / n);
    }

    /// A static room the network calls 70 % moving (a real sensor's failure: the network
    /// trained on synthetic scenes) comes out rigid: the final motion explains the moving
    /// region within the flow's error, so the region is static as a whole, and the pose is
    /// the true one. With the calibrated decision off (no check) the network's call stands.
    #[test]
    fn a_static_room_the_network_calls_moving_comes_out_static() {
        use crate::refine::test_scene::{pose_error, Scene};
        let scene = Scene::room(160, 120, (0.75, 0.65), Se3::identity());
        let (r0, r1) = (scene.render(0), scene.render(1));
        let frame = |r: &crate::refine::test_scene::Frame, seq| RgbdFrame {
            stamp_ns: seq,
            seq,
            color: r.color.clone(),
            depth_m: r.depth.clone(),
            intrinsics: scene.intrinsics,
        };
        let (f0, f1) = (frame(&r0, 0), frame(&r1, 1));
        let mut wrong = Mask::filled(160, 120, 255);
        for y in 0..120 {
            for x in 0..112 {
                *wrong.at_mut(x, y) = 0;
            }
        }
        let inputs = PairInputs {
            frame0: &f0,
            frame1: &f1,
            forward_flow: &r0.flow,
            backward_flow: &r1.flow,
            rigidity0: Some(&wrong),
            rigidity1: Some(&wrong),
            output_rigidity0: None,
            init: Se3::identity(),
        };
        let pose = PoseConfig {
            verify: Some(VerifyConfig::default()),
            direct: None,
            ..PoseConfig::default()
        };
        let result = estimate_pair(&pose, &inputs).unwrap();
        let seen = r0.depth.data.iter().filter(|&&d| d > 0.0).count();
        let rigid_seen = result
            .rigidity
            .data
            .iter()
            .zip(&r0.depth.data)
            .filter(|(&m, &d)| d > 0.0 && refine::is_rigid(m))
            .count();
        assert!(
            rigid_seen as f64 >= 0.99 * seen as f64,
            "{rigid_seen} of {seen} seen pixels rigid"
        );
        let (t_err, r_err) = pose_error(&result.cam1_from_cam0, &scene.cam1_from_cam0);
        assert!(
            t_err < 1e-3 && r_err.to_degrees() < 0.05,
            "{t_err} m, {} deg",
            r_err.to_degrees()
        );
        let unchecked = PoseConfig {
            verify: None,
            ..pose
        };
        let kept = estimate_pair(&unchecked, &inputs).unwrap();
        assert!(rigid_ratio(&kept.rigidity) < 0.4);
    }

    /// `PoseMethod::Rtn` keeps the network's pose exactly (an off-by-a-centimetre `init`
    /// stays off: nothing refines it), composes the motion fields from it, and outputs the
    /// network's mask thresholded at `output_rigid_from`, unchecked; it is not a failure.
    #[test]
    fn the_network_pose_is_kept_unrefined() {
        let (steps, f0, f1) = mid_synth_pair();
        let gt = steps[0].pair.as_ref().unwrap();
        let mut graded = steps[0].frame.rigidity.clone();
        for (i, v) in graded.data.iter_mut().enumerate() {
            *v = [0, 80, 100, 255][i % 4];
        }
        let off = Se3::translation(0.01, 0.0, 0.0) * gt.cam1_from_cam0;
        let inputs = exact_flow_inputs((&f0, &f1), gt, (&graded, Some(&graded)), off);
        let pose = PoseConfig {
            method: PoseMethod::Rtn,
            verify: Some(VerifyConfig::default()),
            ..PoseConfig::default()
        };
        let result = estimate_pair(&pose, &inputs).unwrap();
        assert_eq!(result.cam1_from_cam0, off);
        assert!(!result.refined && !result.aligned && result.failure.is_none());
        let ego = motion::ego_motion_flow(&f0.intrinsics, &f0.depth_m, &off).unwrap();
        assert_eq!(result.motion.ego_motion_flow.data, ego.data);
        let want: Vec<u8> = (0..graded.data.len())
            .map(|i| [0, 0, 255, 255][i % 4])
            .collect();
        assert_eq!(
            result.rigidity.data, want,
            "the network's mask at 90, unchecked"
        );
    }

    /// The output mask thresholds a graded rigidity at `output_rigid_from`, the pose at
    /// the network's own 0.5 (128): a block of static pixels graded 100 (a rigid
    /// probability of 0.39) comes out rigid at the default (90) and moving at 128, the
    /// camera motion is the same either way, and the output holds only 0 and 255.
    #[test]
    fn the_output_threshold_moves_the_mask_and_not_the_pose() {
        let (steps, f0, f1) = mid_synth_pair();
        let gt = steps[0].pair.as_ref().unwrap();
        let truth = &steps[0].frame.rigidity;
        let mut graded = truth.clone();
        for v in &mut graded.data {
            *v = if refine::is_rigid(*v) { 200 } else { 0 };
        }
        let mut unsure = 0usize;
        for y in 4..20 {
            for x in 4..20 {
                if refine::is_rigid(*truth.at(x, y)) {
                    *graded.at_mut(x, y) = 100;
                    unsure += 1;
                }
            }
        }
        assert!(unsure > 100, "the block must hold static pixels");
        let inputs = exact_flow_inputs((&f0, &f1), gt, (&graded, None), Se3::identity());
        let run = |output_rigid_from| {
            let pose = PoseConfig {
                direct: None,
                output_rigid_from,
                ..PoseConfig::default()
            };
            estimate_pair(&pose, &inputs).unwrap()
        };
        let (calibrated, strict) = (run(DEFAULT_OUTPUT_RIGID_FROM), run(128));
        assert_eq!(calibrated.cam1_from_cam0, strict.cam1_from_cam0);
        assert!(calibrated.rigidity.data.iter().all(|&v| v == 0 || v == 255));
        for y in 4..20 {
            for x in 4..20 {
                if refine::is_rigid(*truth.at(x, y)) {
                    assert_eq!(*calibrated.rigidity.at(x, y), 255, "({x}, {y})");
                    assert_eq!(*strict.rigidity.at(x, y), 0, "({x}, {y})");
                }
            }
        }
    }

    /// The check marks agreeing pixels rigid, strongly disagreeing ones moving, leaves the
    /// band between (and unknown flow) as the network said.
    #[test]
    fn verify_rigidity_follows_the_flow_residual() {
        let mask = Plane::from_vec(5, 1, vec![0, 255, 0, 255, 0]).unwrap();
        let ego = Plane::filled(5, 1, [1.0f32, 0.0]);
        let flow = Plane::from_vec(
            5,
            1,
            vec![
                [1.2, 0.0],      // residual 0.2: rigid whatever the mask said
                [6.0, 0.0],      // residual 5: moving
                [3.0, 0.0],      // residual 2: the mask stands (moving)
                [3.0, 0.0],      // residual 2: the mask stands (rigid)
                [f32::NAN, 0.0], // unknown: the mask stands
            ],
        )
        .unwrap();
        let fixed = CheckThresholds {
            rigid_below_px: 0.5,
            moving_above_px: 3.0,
            uncertainty: None,
        };
        let out = verify_rigidity(&mask, &flow, &ego, &fixed, None);
        assert_eq!(out.data, vec![255, 0, 0, 255, 0]);
        // With pixel 1's flow inconsistent (occluded) its residual of 5 px is no evidence:
        // it stays rigid; an occluded pixel that agrees is still made rigid (pixel 0).
        let occlusion = Plane::from_vec(5, 1, vec![255, 255, 0, 0, 0]).unwrap();
        let out = verify_rigidity(&mask, &flow, &ego, &fixed, Some(&occlusion));
        assert_eq!(out.data, vec![255, 255, 0, 255, 0]);
    }
}
