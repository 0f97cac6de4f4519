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
}
