//! The paper's metrics (section 6.1, tables 1-3): end-point error of optical flow,
//! ego-motion flow (EF) and projected scene flow (PSF), the relative pose error of the
//! camera motion (RPE, translation and rotation, after Sturm et al.'s TUM benchmark),
//! and the IoU / accuracy of rigidity masks; plus the mean over a sequence.
//!
//! Pure functions over planes and poses. A pixel takes part in a flow metric when its
//! ground truth is finite (and the optional `valid` mask is non-zero there); an
//! estimate that is not finite there is counted as missing, not averaged.

use thiserror::Error;

use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, FlowField, Mask, Plane};
use crate::motion::{ego_motion_flow, projected_scene_flow, MotionError};
use crate::refine::is_rigid;

/// Why a metric could not be computed.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum EvalError {
    /// Two planes that should share a size do not.
    #[error("{what} is {found:?} pixels but the reference is {expected:?}")]
    SizeMismatch {
        /// Which input.
        what: &'static str,
        /// `(width, height)` of the reference plane.
        expected: (usize, usize),
        /// `(width, height)` of the offending input.
        found: (usize, usize),
    },
    /// Computing a motion field for the metric failed.
    #[error(transparent)]
    Motion(#[from] MotionError),
}

fn check_size<T>(
    what: &'static str,
    plane: &Plane<T>,
    expected: (usize, usize),
) -> Result<(), EvalError> {
    plane
        .check_size(expected)
        .map_err(|found| EvalError::SizeMismatch {
            what,
            expected,
            found,
        })
}

/// Average end-point error of a flow field against ground truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndPointError {
    /// Mean `|f_est − f_gt|` over the evaluated pixels, pixels; `None` without any.
    pub mean_px: Option<f64>,
    /// Pixels averaged.
    pub pixels: usize,
    /// Pixels with finite ground truth (and in `valid`) whose estimate is not finite.
    pub missing: usize,
}

/// End-point error of `estimate` against `ground_truth` (table 1's EPE) over the pixels
/// where the ground truth is finite and, when given, `valid` is non-zero. The sum runs
/// sequentially in f64, so the value is reproducible.
pub fn end_point_error(
    estimate: &FlowField,
    ground_truth: &FlowField,
    valid: Option<&Mask>,
) -> Result<EndPointError, EvalError> {
    let size = (ground_truth.width, ground_truth.height);
    check_size("ground-truth flow", ground_truth, size)?;
    check_size("estimated flow", estimate, size)?;
    if let Some(v) = valid {
        check_size("valid mask", v, size)?;
    }
    let (mut sum, mut pixels, mut missing) = (0.0f64, 0usize, 0usize);
    for (i, (e, g)) in estimate.data.iter().zip(&ground_truth.data).enumerate() {
        let in_mask = valid.is_none_or(|v| v.data[i] != 0);
        if !(in_mask && g[0].is_finite() && g[1].is_finite()) {
            continue;
        }
        if !(e[0].is_finite() && e[1].is_finite()) {
            missing += 1;
            continue;
        }
        let (dx, dy) = ((e[0] - g[0]) as f64, (e[1] - g[1]) as f64);
        sum += dx.hypot(dy);
        pixels += 1;
    }
    Ok(EndPointError {
        mean_px: (pixels > 0).then(|| sum / pixels as f64),
        pixels,
        missing,
    })
}

/// EF of table 1: end-point error of the ego-motion flow (eq. 4) of the estimated camera
/// motion against that of the true one, over the pixels with valid frame-t depth.
pub fn ego_motion_flow_epe(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    estimate: &Se3,
    ground_truth: &Se3,
    valid: Option<&Mask>,
) -> Result<EndPointError, EvalError> {
    let est = ego_motion_flow(intrinsics, depth0_m, estimate)?;
    let gt = ego_motion_flow(intrinsics, depth0_m, ground_truth)?;
    end_point_error(&est, &gt, valid)
}

/// PSF of table 1: end-point error of the projected scene flow (eq. 5), estimated flow
/// minus the ego-motion flow of the estimated pose, against ground-truth flow minus the
/// ego-motion flow of the true pose. It depends on both flow and pose accuracy.
pub fn projected_scene_flow_epe(
    intrinsics: &Intrinsics,
    depth0_m: &DepthImage,
    estimated_flow: &FlowField,
    estimated_motion: &Se3,
    true_flow: &FlowField,
    true_motion: &Se3,
    valid: Option<&Mask>,
) -> Result<EndPointError, EvalError> {
    let est_ego = ego_motion_flow(intrinsics, depth0_m, estimated_motion)?;
    let gt_ego = ego_motion_flow(intrinsics, depth0_m, true_motion)?;
    let est = projected_scene_flow(estimated_flow, &est_ego)?;
    let gt = projected_scene_flow(true_flow, &gt_ego)?;
    end_point_error(&est, &gt, valid)
}

/// Relative pose error of one camera motion (table 2's RPE): the error transform
/// `E = C1_true⁻¹ · C1_est`, its translation length and rotation angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativePoseError {
    /// `|trans(E)|`, metres.
    pub translation_m: f64,
    /// `angle(E)`, degrees.
    pub rotation_deg: f64,
}

impl RelativePoseError {
    /// The translation error in centimetres.
    pub fn translation_cm(&self) -> f64 {
        self.translation_m * 100.0
    }
}

/// Relative pose error of `estimate` against `ground_truth` (both C1).
pub fn relative_pose_error(estimate: &Se3, ground_truth: &Se3) -> RelativePoseError {
    let e = ground_truth.inverse() * estimate;
    RelativePoseError {
        translation_m: e.translation.vector.norm(),
        rotation_deg: e.rotation.angle().to_degrees(),
    }
}

/// Agreement of a rigidity mask with ground truth (table 3), rigid meaning a value of
/// at least [`crate::refine::RIGID_FROM`] (255 = rigid, 0 = moving).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidityScore {
    /// IoU of the rigid class; `None` when neither mask has a rigid pixel.
    pub iou_rigid: Option<f64>,
    /// IoU of the moving class; `None` when neither mask has a moving pixel.
    pub iou_moving: Option<f64>,
    /// Mean of the defined class IoUs (table 3's "mean IOU of rigid and nonrigid").
    pub mean_iou: Option<f64>,
    /// Fraction of evaluated pixels labelled correctly; `None` without any.
    pub accuracy: Option<f64>,
    /// Pixels evaluated.
    pub pixels: usize,
}

/// Scores `estimate` against `ground_truth` over the pixels where `valid` (when given)
/// is non-zero.
pub fn rigidity_score(
    estimate: &Mask,
    ground_truth: &Mask,
    valid: Option<&Mask>,
) -> Result<RigidityScore, EvalError> {
    let size = (ground_truth.width, ground_truth.height);
    check_size("ground-truth rigidity", ground_truth, size)?;
    check_size("estimated rigidity", estimate, size)?;
    if let Some(v) = valid {
        check_size("valid mask", v, size)?;
    }
    // counts[truth][estimate], index 1 = rigid.
    let mut counts = [[0usize; 2]; 2];
    for (i, (&e, &g)) in estimate.data.iter().zip(&ground_truth.data).enumerate() {
        if valid.is_none_or(|v| v.data[i] != 0) {
            counts[usize::from(is_rigid(g))][usize::from(is_rigid(e))] += 1;
        }
    }
    let (iou_rigid, iou_moving) = class_ious(&counts);
    let defined: Vec<f64> = [iou_rigid, iou_moving].into_iter().flatten().collect();
    let pixels = counts.iter().flatten().sum::<usize>();
    Ok(RigidityScore {
        iou_rigid,
        iou_moving,
        mean_iou: (!defined.is_empty()).then(|| defined.iter().sum::<f64>() / defined.len() as f64),
        accuracy: (pixels > 0).then(|| (counts[0][0] + counts[1][1]) as f64 / pixels as f64),
        pixels,
    })
}

/// The rigid- and moving-class IoUs `(rigid, moving)` of a confusion matrix
/// `counts[truth][estimate]` (index 1 = rigid): intersection over union, `None` for a
/// class that neither the truth nor the estimate holds.
pub fn class_ious(counts: &[[usize; 2]; 2]) -> (Option<f64>, Option<f64>) {
    let iou = |c: usize| {
        let union = counts[c][0] + counts[c][1] + counts[1 - c][c];
        (union > 0).then(|| counts[c][c] as f64 / union as f64)
    };
    (iou(1), iou(0))
}

/// The metrics of one frame pair; `None` where that metric was not evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairMetrics {
    /// Optical-flow EPE, pixels.
    pub flow_epe_px: Option<f64>,
    /// Ego-motion flow EPE (EF), pixels.
    pub ego_motion_flow_epe_px: Option<f64>,
    /// Projected scene flow EPE (PSF), pixels.
    pub projected_scene_flow_epe_px: Option<f64>,
    /// Relative pose error of the camera motion.
    pub pose_error: Option<RelativePoseError>,
    /// Rigidity against ground truth.
    pub rigidity: Option<RigidityScore>,
}

/// Per-metric means over a sequence's pairs (each over the pairs that have it, as the
/// paper averages per-frame values over a sequence).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SequenceSummary {
    /// Pairs summarised.
    pub pairs: usize,
    /// Mean optical-flow EPE, pixels.
    pub flow_epe_px: Option<f64>,
    /// Mean EF, pixels.
    pub ego_motion_flow_epe_px: Option<f64>,
    /// Mean PSF, pixels.
    pub projected_scene_flow_epe_px: Option<f64>,
    /// Mean RPE translation, metres.
    pub translation_error_m: Option<f64>,
    /// Mean RPE rotation, degrees.
    pub rotation_error_deg: Option<f64>,
    /// Mean of the per-pair mean IoU.
    pub rigidity_mean_iou: Option<f64>,
    /// Mean of the per-pair accuracy.
    pub rigidity_accuracy: Option<f64>,
}

/// Mean of the values that are present; `None` when there are none.
pub fn mean_of(values: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for v in values.into_iter().flatten() {
        sum += v;
        n += 1;
    }
    (n > 0).then(|| sum / n as f64)
}

/// Means of every metric over `pairs`, in order.
pub fn summarize(pairs: &[PairMetrics]) -> SequenceSummary {
    SequenceSummary {
        pairs: pairs.len(),
        flow_epe_px: mean_of(pairs.iter().map(|p| p.flow_epe_px)),
        ego_motion_flow_epe_px: mean_of(pairs.iter().map(|p| p.ego_motion_flow_epe_px)),
        projected_scene_flow_epe_px: mean_of(pairs.iter().map(|p| p.projected_scene_flow_epe_px)),
        translation_error_m: mean_of(pairs.iter().map(|p| p.pose_error.map(|e| e.translation_m))),
        rotation_error_deg: mean_of(pairs.iter().map(|p| p.pose_error.map(|e| e.rotation_deg))),
        rigidity_mean_iou: mean_of(pairs.iter().map(|p| p.rigidity.and_then(|r| r.mean_iou))),
        rigidity_accuracy: mean_of(pairs.iter().map(|p| p.rigidity.and_then(|r| r.accuracy))),
    }
}

/// Largest distance of a stamp outside a [`PoseTrack`]'s span that still reads the
/// nearest end pose (20 ms, as TUM's `associate.py` pairs stamps), nanoseconds.
pub const DEFAULT_MAX_OUTSIDE_NS: u64 = 20_000_000;

/// Largest gap between the two poses bracketing a stamp that is still interpolated
/// (50 ms: five missed samples of a 100 Hz motion-capture system), nanoseconds.
pub const DEFAULT_MAX_GAP_NS: u64 = 50_000_000;

/// Why a [`PoseTrack`] has no pose at a stamp.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum PoseLookupError {
    /// The track holds no pose.
    #[error("there are no poses")]
    Empty,
    /// The stamp lies too far before the first or after the last pose.
    #[error(
        "stamp {stamp_ns} ns lies {:.1} ms outside the poses' span {first_ns}..{last_ns} ns \
         (at most {:.1} ms)",
        ms(&outside_ns(*.stamp_ns, *.first_ns, *.last_ns)),
        ms(.max_outside_ns)
    )]
    OutsideSpan {
        /// The stamp asked for.
        stamp_ns: u64,
        /// Stamp of the first pose.
        first_ns: u64,
        /// Stamp of the last pose.
        last_ns: u64,
        /// The tolerance it exceeds.
        max_outside_ns: u64,
    },
    /// The poses before and after the stamp are too far apart to interpolate.
    #[error(
        "stamp {stamp_ns} ns falls in a {:.1} ms gap between poses ({before_ns}..{after_ns} ns; \
         at most {:.1} ms)",
        ms(&(*.after_ns - *.before_ns)),
        ms(.max_gap_ns)
    )]
    Gap {
        /// The stamp asked for.
        stamp_ns: u64,
        /// Stamp of the pose before it.
        before_ns: u64,
        /// Stamp of the pose after it.
        after_ns: u64,
        /// The largest gap interpolated.
        max_gap_ns: u64,
    },
}

/// Nanoseconds as milliseconds, for messages.
fn ms(ns: &u64) -> f64 {
    *ns as f64 * 1e-6
}

fn outside_ns(stamp_ns: u64, first_ns: u64, last_ns: u64) -> u64 {
    first_ns
        .saturating_sub(stamp_ns)
        .max(stamp_ns.saturating_sub(last_ns))
}

/// A camera's true trajectory: `world_from_camera` poses at their stamps (e.g. a
/// motion-capture system's, at its own rate), read at any stamp by interpolation.
#[derive(Clone, Debug, Default)]
pub struct PoseTrack {
    /// `(stamp_ns, world_from_camera)`, sorted by stamp, one per stamp.
    samples: Vec<(u64, Se3)>,
}

impl PoseTrack {
    /// A track of `(stamp_ns, world_from_camera)` samples in any order; of several with
    /// the same stamp the first is kept.
    pub fn new(samples: impl IntoIterator<Item = (u64, Se3)>) -> Self {
        let mut samples: Vec<(u64, Se3)> = samples.into_iter().collect();
        samples.sort_by_key(|(stamp_ns, _)| *stamp_ns);
        samples.dedup_by_key(|(stamp_ns, _)| *stamp_ns);
        Self { samples }
    }

    /// Poses held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True without any pose.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Stamps of the first and last pose; `None` when empty.
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        Some((self.samples.first()?.0, self.samples.last()?.0))
    }

    /// `world_from_camera` at `stamp_ns`: interpolated between the two poses around it
    /// (translation linearly, rotation by slerp) when they are at most `max_gap_ns`
    /// apart; the end pose for a stamp at most `max_outside_ns` outside the span.
    pub fn world_from_camera_at(
        &self,
        stamp_ns: u64,
        max_outside_ns: u64,
        max_gap_ns: u64,
    ) -> Result<Se3, PoseLookupError> {
        let (first_ns, last_ns) = self.span_ns().ok_or(PoseLookupError::Empty)?;
        let after = self.samples.partition_point(|(s, _)| *s < stamp_ns);
        let outside = || PoseLookupError::OutsideSpan {
            stamp_ns,
            first_ns,
            last_ns,
            max_outside_ns,
        };
        let Some(&(after_ns, world_from_after)) = self.samples.get(after) else {
            // Past the last pose.
            return match self.samples.last() {
                Some((_, pose)) if stamp_ns - last_ns <= max_outside_ns => Ok(*pose),
                _ => Err(outside()),
            };
        };
        if after_ns == stamp_ns {
            return Ok(world_from_after);
        }
        let Some(&(before_ns, world_from_before)) =
            after.checked_sub(1).and_then(|i| self.samples.get(i))
        else {
            // Before the first pose.
            return if first_ns - stamp_ns <= max_outside_ns {
                Ok(world_from_after)
            } else {
                Err(outside())
            };
        };
        if after_ns - before_ns > max_gap_ns {
            return Err(PoseLookupError::Gap {
                stamp_ns,
                before_ns,
                after_ns,
                max_gap_ns,
            });
        }
        let fraction = (stamp_ns - before_ns) as f64 / (after_ns - before_ns) as f64;
        Ok(interpolate_pose(
            &world_from_before,
            &world_from_after,
            fraction,
        ))
    }
}

/// The pose `fraction` of the way from `a` (0) to `b` (1): translation interpolated
/// linearly, rotation by slerp along the shorter arc (a quaternion and its negation are
/// the same rotation).
pub fn interpolate_pose(a: &Se3, b: &Se3, fraction: f64) -> Se3 {
    // Slerp is undefined only for opposite quaternions, which the shorter arc rules out;
    // the nearer pose stands in should rounding ever produce one.
    a.try_lerp_slerp(b, fraction, f64::EPSILON)
        .unwrap_or(if fraction < 0.5 { *a } else { *b })
}

/// One frame of an estimated trajectory beside the truth, for [`window_errors`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryFrame {
    /// The frame's stamp.
    pub stamp_ns: u64,
    /// Estimated motion from the trajectory's first frame to this one (`cam_k_from_cam_0`),
    /// the composition of the pair motions before it.
    pub cam_from_cam0_est: Se3,
    /// True pose of the camera at the frame.
    pub world_from_cam_true: Se3,
}

/// Composes consecutive pair motions `cam_{k+1}_from_cam_k` into `cam_k_from_cam_0`,
/// k = 0..=n (the first is the identity).
pub fn compose_motions(cam1_from_cam0: &[Se3]) -> Vec<Se3> {
    let mut out = Vec::with_capacity(cam1_from_cam0.len() + 1);
    let mut cam_from_cam0 = Se3::identity();
    out.push(cam_from_cam0);
    for motion in cam1_from_cam0 {
        cam_from_cam0 = motion * cam_from_cam0;
        out.push(cam_from_cam0);
    }
    out
}

/// The relative pose errors over fixed time windows, as TUM's `evaluate_rpe.py
/// --fixed_delta --delta W --delta_unit s`: for each frame i of a contiguous trajectory
/// (stamps increasing) that has a frame at least `window_ns` later, the first such frame
/// j; the estimated motion i → j against the true one. (TUM takes the frame nearest
/// `stamp_i + W` and drops the windows that end on the last frame; with frames at a
/// steady rate the two choose the same windows but at the end.)
pub fn window_errors(frames: &[TrajectoryFrame], window_ns: u64) -> Vec<RelativePoseError> {
    let mut errors = Vec::new();
    for (i, fi) in frames.iter().enumerate() {
        let end_ns = fi.stamp_ns.saturating_add(window_ns.max(1));
        let j = i + frames[i..].partition_point(|f| f.stamp_ns < end_ns);
        let Some(fj) = frames.get(j) else {
            break;
        };
        let est = fj.cam_from_cam0_est * fi.cam_from_cam0_est.inverse();
        let truth = fj.world_from_cam_true.inverse() * fi.world_from_cam_true;
        errors.push(relative_pose_error(&est, &truth));
    }
    errors
}

/// Summary of [`window_errors`] (the figures `evaluate_rpe.py` prints).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WindowedRpe {
    /// Windows scored.
    pub windows: usize,
    /// Mean translation error, metres; `None` without windows.
    pub translation_mean_m: Option<f64>,
    /// Root mean square translation error, metres.
    pub translation_rmse_m: Option<f64>,
    /// Mean rotation error, degrees.
    pub rotation_mean_deg: Option<f64>,
}

/// Means and RMSE of window errors (pooled over any number of trajectories).
pub fn summarize_windows(errors: &[RelativePoseError]) -> WindowedRpe {
    let n = errors.len();
    let mean = |f: &dyn Fn(&RelativePoseError) -> f64| {
        (n > 0).then(|| errors.iter().map(f).sum::<f64>() / n as f64)
    };
    WindowedRpe {
        windows: n,
        translation_mean_m: mean(&|e| e.translation_m),
        translation_rmse_m: mean(&|e| e.translation_m * e.translation_m).map(f64::sqrt),
        rotation_mean_deg: mean(&|e| e.rotation_deg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn flow(w: usize, h: usize, data: &[[f32; 2]]) -> FlowField {
        FlowField::from_vec(w, h, data.to_vec()).unwrap()
    }

    #[test]
    fn epe_averages_vector_lengths_and_counts_missing_estimates() {
        // Proves EPE on a hand case: errors of length 5 and 0 average to 2.5; a NaN
        // ground truth is skipped; a NaN estimate is counted missing; the mask restricts.
        let gt = flow(2, 2, &[[0.0, 0.0], [1.0, 1.0], [f32::NAN, 0.0], [2.0, 0.0]]);
        let est = flow(2, 2, &[[3.0, 4.0], [1.0, 1.0], [9.0, 9.0], [f32::NAN, 0.0]]);
        let e = end_point_error(&est, &gt, None).unwrap();
        assert_eq!(
            e,
            EndPointError {
                mean_px: Some(2.5),
                pixels: 2,
                missing: 1
            }
        );
        let valid = Mask::from_vec(2, 2, vec![0, 255, 255, 255]).unwrap();
        let e = end_point_error(&est, &gt, Some(&valid)).unwrap();
        assert_eq!(
            e,
            EndPointError {
                mean_px: Some(0.0),
                pixels: 1,
                missing: 1
            }
        );
        let none = Mask::filled(2, 2, 0);
        assert_eq!(
            end_point_error(&est, &gt, Some(&none)).unwrap().mean_px,
            None
        );
        assert!(matches!(
            end_point_error(&flow(1, 1, &[[0.0, 0.0]]), &gt, None),
            Err(EvalError::SizeMismatch { .. })
        ));
    }

    #[test]
    fn rpe_of_a_known_error_transform() {
        // Proves RPE: an estimate off by 3 cm along x and 2° about y after the truth
        // reads back as 0.03 m and 2°, whatever the true motion is.
        let truth = Se3::new(Vector3::new(0.1, 0.2, -0.1), Vector3::new(0.1, 0.0, 0.05));
        let error = Se3::new(
            Vector3::new(0.03, 0.0, 0.0),
            Vector3::new(0.0, 2f64.to_radians(), 0.0),
        );
        let e = relative_pose_error(&(truth * error), &truth);
        assert!((e.translation_m - 0.03).abs() < 1e-12);
        assert!((e.translation_cm() - 3.0).abs() < 1e-10);
        assert!((e.rotation_deg - 2.0).abs() < 1e-10);
        assert_eq!(relative_pose_error(&truth, &truth).translation_m, 0.0);
    }

    #[test]
    fn rigidity_iou_and_accuracy_on_a_hand_case() {
        // Proves IoU per class, their mean and accuracy on 4 pixels:
        // truth R R M M, estimate R M M M → rigid IoU 1/2, moving IoU 2/3, accuracy 3/4.
        let gt = Mask::from_vec(4, 1, vec![255, 255, 0, 0]).unwrap();
        let est = Mask::from_vec(4, 1, vec![255, 0, 0, 0]).unwrap();
        let s = rigidity_score(&est, &gt, None).unwrap();
        assert_eq!(s.iou_rigid, Some(0.5));
        assert!((s.iou_moving.unwrap() - 2.0 / 3.0).abs() < 1e-15);
        assert!((s.mean_iou.unwrap() - 7.0 / 12.0).abs() < 1e-15);
        assert_eq!(s.accuracy, Some(0.75));
        // A static scene predicted static: the moving class is undefined, mean = rigid.
        let all = Mask::filled(4, 1, 255);
        let s = rigidity_score(&all, &all, None).unwrap();
        assert_eq!(
            (s.iou_moving, s.mean_iou, s.accuracy),
            (None, Some(1.0), Some(1.0))
        );
    }

    #[test]
    fn ego_and_projected_scene_flow_epe_vanish_for_the_true_pose() {
        // Proves EF/PSF wiring: zero for the true pose and true flow; with the pose off,
        // EF equals the hand-computable ego flow difference (a pure 10 cm x translation
        // at 2 m depth and f = 100 moves every pixel by 5 px).
        let k = Intrinsics::new(100.0, 100.0, 1.5, 1.5);
        let depth = DepthImage::filled(4, 4, 2.0);
        let truth = Se3::identity();
        let off = Se3::new(Vector3::new(0.1, 0.0, 0.0), Vector3::zeros());
        let zero_flow = FlowField::filled(4, 4, [0.0, 0.0]);
        let ef = ego_motion_flow_epe(&k, &depth, &truth, &truth, None).unwrap();
        assert_eq!((ef.mean_px, ef.pixels), (Some(0.0), 16));
        let ef = ego_motion_flow_epe(&k, &depth, &off, &truth, None).unwrap();
        assert!((ef.mean_px.unwrap() - 5.0).abs() < 1e-5);
        let psf = projected_scene_flow_epe(&k, &depth, &zero_flow, &off, &zero_flow, &truth, None)
            .unwrap();
        assert!((psf.mean_px.unwrap() - 5.0).abs() < 1e-5);
    }

    #[test]
    fn sequence_means_skip_missing_metrics() {
        // Proves aggregation: each mean is over the pairs that have that metric.
        let a = PairMetrics {
            flow_epe_px: Some(1.0),
            pose_error: Some(RelativePoseError {
                translation_m: 0.02,
                rotation_deg: 1.0,
            }),
            ..PairMetrics::default()
        };
        let b = PairMetrics {
            flow_epe_px: Some(3.0),
            ego_motion_flow_epe_px: Some(0.5),
            ..PairMetrics::default()
        };
        let s = summarize(&[a, b]);
        assert_eq!(s.pairs, 2);
        assert_eq!(s.flow_epe_px, Some(2.0));
        assert_eq!(s.ego_motion_flow_epe_px, Some(0.5));
        assert_eq!(s.translation_error_m, Some(0.02));
        assert_eq!(s.rigidity_mean_iou, None);
        assert_eq!(summarize(&[]).flow_epe_px, None);
    }

    /// A motion `cam1_from_cam0` of `t_mm` millimetres along x and `r_deg` about z.
    fn motion(t_mm: [f64; 3], r_deg: f64) -> Se3 {
        Se3::new(
            Vector3::new(t_mm[0], t_mm[1], t_mm[2]) * 1e-3,
            Vector3::new(0.0, 0.0, r_deg.to_radians()),
        )
    }

    #[test]
    fn pose_track_interpolates_and_refuses_far_stamps() {
        // Proves the lookup: halfway (and a quarter of the way) between two samples the
        // translation is interpolated linearly and the rotation by slerp; a sample's own
        // stamp reads it back; a stamp 15 ms past an end holds the end pose, 25 ms is
        // refused; a stamp inside a 100 ms gap is refused; the quaternion's sign does
        // not matter (slerp takes the shorter arc).
        let a = Se3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::zeros());
        let b = Se3::new(
            Vector3::new(1.1, 2.0, 2.9),
            Vector3::new(0.0, 0.0, 20f64.to_radians()),
        );
        let ms = 1_000_000u64;
        let base = 1_305_031_229_000_000_000u64;
        let track = PoseTrack::new([(base + 10 * ms, b), (base, a), (base + 110 * ms, b)]);
        assert_eq!(track.len(), 3);
        assert_eq!(track.span_ns(), Some((base, base + 110 * ms)));
        let at = |t: u64| track.world_from_camera_at(t, DEFAULT_MAX_OUTSIDE_NS, DEFAULT_MAX_GAP_NS);
        let half = at(base + 5 * ms).unwrap();
        assert!((half.translation.vector - Vector3::new(1.05, 2.0, 2.95)).norm() < 1e-12);
        assert!((half.rotation.angle().to_degrees() - 10.0).abs() < 1e-9);
        let quarter = at(base + 2_500_000).unwrap();
        assert!((quarter.rotation.angle().to_degrees() - 5.0).abs() < 1e-9);
        assert!((quarter.translation.vector.x - 1.025).abs() < 1e-12);
        assert_eq!(at(base + 10 * ms).unwrap(), b);
        assert_eq!(at(base - 15 * ms).unwrap(), a);
        assert_eq!(at(base + 125 * ms).unwrap(), b);
        assert!(matches!(
            at(base - 25 * ms),
            Err(PoseLookupError::OutsideSpan { .. })
        ));
        let past = at(base + 135 * ms).unwrap_err();
        assert!(past.to_string().contains("25.0 ms outside"), "{past}");
        assert!(matches!(
            at(base + 60 * ms),
            Err(PoseLookupError::Gap { before_ns, after_ns, .. })
                if (before_ns, after_ns) == (base + 10 * ms, base + 110 * ms)
        ));
        assert_eq!(
            PoseTrack::default().world_from_camera_at(base, 1, 1),
            Err(PoseLookupError::Empty)
        );
        // The same rotation written with the negated quaternion (TUM's files flip signs).
        let negated = Se3::from_parts(
            b.translation,
            nalgebra::UnitQuaternion::new_unchecked(-b.rotation.into_inner()),
        );
        let half_negated = interpolate_pose(&a, &negated, 0.5);
        assert!(half_negated.rotation.angle_to(&half.rotation) < 1e-12);
    }

    /// A 10 Hz trajectory of 21 frames (2 s) moving by `truth` every pair, estimated as
    /// `estimate(k)` for pair k.
    fn trajectory(truth: Se3, estimate: impl Fn(usize) -> Se3) -> Vec<TrajectoryFrame> {
        let pairs: Vec<Se3> = (0..20).map(estimate).collect();
        let mut world_from_cam = Se3::new(Vector3::new(1.0, 0.5, 1.5), Vector3::new(0.3, 0.2, 0.1));
        let mut frames = Vec::new();
        for (k, cam_from_cam0_est) in compose_motions(&pairs).into_iter().enumerate() {
            frames.push(TrajectoryFrame {
                stamp_ns: 1_000_000_000 + k as u64 * 100_000_000,
                cam_from_cam0_est,
                world_from_cam_true: world_from_cam,
            });
            world_from_cam *= truth.inverse();
        }
        frames
    }

    #[test]
    fn window_rpe_of_constructed_trajectories() {
        // Proves the 1 s windows: 21 frames at 10 Hz give 11 windows of 10 pairs (frame i
        // to i + 10); an exact estimate scores 0; a bias of 1 mm per pair on a pure
        // translation adds up to 10 mm per window; 0.1° per pair on a still camera to 1°;
        // a bias on pair 0 alone reaches only window 0 (mean 1/11 mm, RMSE sqrt(1/11) mm).
        let second = 1_000_000_000;
        let truth = motion([3.0, -1.0, 2.0], 2.0);
        let exact = window_errors(&trajectory(truth, |_| truth), second);
        assert_eq!(exact.len(), 11);
        let s = summarize_windows(&exact);
        assert_eq!(s.windows, 11);
        assert!(s.translation_rmse_m.unwrap() < 1e-12 && s.rotation_mean_deg.unwrap() < 1e-9);

        let step = motion([3.0, 0.0, 0.0], 0.0);
        let biased = motion([4.0, 0.0, 0.0], 0.0);
        let s = summarize_windows(&window_errors(&trajectory(step, |_| biased), second));
        assert!(
            (s.translation_mean_m.unwrap() - 0.010).abs() < 1e-12,
            "{s:?}"
        );
        assert!((s.translation_rmse_m.unwrap() - 0.010).abs() < 1e-12);
        assert!(s.rotation_mean_deg.unwrap() < 1e-9);

        let still = Se3::identity();
        let turning = motion([0.0; 3], 0.1);
        let s = summarize_windows(&window_errors(&trajectory(still, |_| turning), second));
        assert!((s.rotation_mean_deg.unwrap() - 1.0).abs() < 1e-9, "{s:?}");
        assert!(s.translation_mean_m.unwrap() < 1e-12);

        let first_off = |k: usize| if k == 0 { biased } else { step };
        let s = summarize_windows(&window_errors(&trajectory(step, first_off), second));
        assert_eq!(s.windows, 11);
        assert!(
            (s.translation_mean_m.unwrap() - 0.001 / 11.0).abs() < 1e-12,
            "{s:?}"
        );
        assert!((s.translation_rmse_m.unwrap() - 0.001 / 11f64.sqrt()).abs() < 1e-12);

        // A window longer than the trajectory has none; half a second has 16.
        assert_eq!(
            window_errors(&trajectory(truth, |_| truth), 3 * second).len(),
            0
        );
        assert_eq!(
            window_errors(&trajectory(truth, |_| truth), second / 2).len(),
            16
        );
        assert_eq!(summarize_windows(&[]), WindowedRpe::default());
    }
}
