//! Periodic validation of a training run on a fixed validation set: synthetic pairs from
//! the training generator (presets, depth noise and frame intervals cycled as in
//! training; no identical views), seeded apart from the training pairs and checked to
//! share none of their scene seeds.
//!
//! Metrics, with the definitions of [`crate::eval`] (the paper's table 3 and table 2):
//! - rigidity IoU per pair: frame t's mask (forward pass) and frame t+1's (backward
//!   pass) against ground truth, both frames' pixels in one confusion matrix, at the
//!   network size (the pairs are rendered there); IoU of class c = |est c ∧ gt c| /
//!   |est c ∨ gt c| ([`crate::eval::rigidity_score`]); "mean IoU" = the mean of the two
//!   classes' IoUs (of those defined). Reported: the mean over pairs of the moving-class
//!   IoU (pairs with moving pixels in the estimate or the truth), of the rigid-class
//!   IoU and of the mean IoU; and the same three from one confusion matrix of every
//!   pixel of the set ("pooled", the usual segmentation mean IoU, in which a pair's weight
//!   is its pixels, so a small far mover of a `low` pair counts as little as it covers);
//! - pose error of the RTN alone: [`crate::eval::relative_pose_error`] of the forward
//!   pass's `cam1_from_cam0` against the truth, translation in cm and rotation in
//!   degrees, mean and median over pairs.

use std::collections::HashSet;

use super::config::TrainConfig;
use super::examples::{example_base, make_example, Example};
use crate::eval::{class_ious, relative_pose_error, rigidity_score};
use crate::frame::{Mask, Plane};
use crate::rtn::encode::stack_pairs;
use crate::rtn::euler::pose_from_vector;
use crate::rtn::network::Rtn;
use crate::rtn::{RtnError, RIGID_CLASS};
use crate::synth::training_pair_config;

/// Pairs per forward pass of the validation (each twice: both directions).
const CHUNK: usize = 8;

/// The fixed validation set of a run.
pub struct ValidationSet {
    examples: Vec<Example>,
}

impl ValidationSet {
    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.examples.len()
    }

    /// True without pairs (validation off).
    pub fn is_empty(&self) -> bool {
        self.examples.is_empty()
    }
}

/// What one validation measured.
#[derive(Clone, Debug, PartialEq)]
pub struct ValidationReport {
    /// Steps done when it ran.
    pub step: usize,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Mean over pairs of the moving-class IoU.
    pub iou_moving: Option<f64>,
    /// Mean over pairs of the rigid-class IoU.
    pub iou_rigid: Option<f64>,
    /// Mean over pairs of the mean of both classes' IoUs.
    pub mean_iou: Option<f64>,
    /// Moving-class IoU of all the set's pixels in one confusion matrix.
    pub pooled_iou_moving: Option<f64>,
    /// Rigid-class IoU of all the set's pixels in one confusion matrix.
    pub pooled_iou_rigid: Option<f64>,
    /// The mean of the two pooled IoUs.
    pub pooled_mean_iou: Option<f64>,
    /// RTN translation error, cm: mean and median.
    pub translation_cm: (f64, f64),
    /// RTN rotation error, degrees: mean and median.
    pub rotation_deg: (f64, f64),
}

/// Base seed of the validation pairs of a training seed.
fn validation_seed(seed: u64) -> u64 {
    seed.rotate_left(17) ^ 0x7a1d_a7e5_0f5e_7000
}

/// The validation set of `cfg`: `count` pairs rendered at the network size, whose scene
/// seeds differ from every training pair's.
pub fn validation_set(cfg: &TrainConfig, count: usize) -> Result<ValidationSet, RtnError> {
    if count == 0 {
        return Ok(ValidationSet {
            examples: Vec::new(),
        });
    }
    let training: HashSet<u64> = (0..cfg.pairs)
        .map(|i| training_pair_config(&example_base(cfg, i), i).seed)
        .collect();
    let vcfg = TrainConfig {
        seed: validation_seed(cfg.seed),
        identical_view_fraction: 0.0,
        ..cfg.clone()
    };
    let mut indices = Vec::with_capacity(count);
    let mut j = 0usize;
    while indices.len() < count {
        if !training.contains(&training_pair_config(&example_base(&vcfg, j), j).seed) {
            indices.push(j);
        }
        j += 1;
    }
    use rayon::prelude::*;
    let examples = indices
        .into_par_iter()
        .map(|j| make_example(&vcfg, j))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ValidationSet { examples })
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// A 255-rigid mask of `w × 2h`: frame t's labels over frame t+1's.
fn stacked_mask(top: &[u8], bottom: &[u8], w: usize, h: usize) -> Result<Mask, RtnError> {
    let data: Vec<u8> = top.iter().chain(bottom).map(|&l| l * 255).collect();
    Plane::from_vec(w, 2 * h, data)
        .ok_or_else(|| RtnError::InvalidInput("validation labels of the wrong size".into()))
}

/// Evaluates `net` (inference mode: running batch-norm statistics, nothing updated) on
/// `set`, reporting as of `step` steps.
pub fn evaluate(net: &Rtn, set: &ValidationSet, step: usize) -> Result<ValidationReport, RtnError> {
    let c = net.config();
    let (w, h) = (c.input_width, c.input_height);
    let plane = w * h;
    let device = net.device();
    let (mut moving, mut rigid, mut both) = (Vec::new(), Vec::new(), Vec::new());
    // counts[truth][estimate] over the whole set, index 1 = rigid.
    let mut counts = [[0usize; 2]; 2];
    let (mut trans_cm, mut rot_deg) = (Vec::new(), Vec::new());
    for chunk in set.examples.chunks(CHUNK) {
        let mut frames = Vec::with_capacity(2 * chunk.len());
        for e in chunk {
            frames.push((&e.frame0, &e.frame1));
            frames.push((&e.frame1, &e.frame0));
        }
        let input = stack_pairs(&frames)?.to_device(&device)?;
        let (pose, logits) = net.forward(&input, false)?;
        let pose: Vec<Vec<f32>> = pose.to_vec2()?;
        let full = logits
            .first()
            .ok_or_else(|| RtnError::InvalidModel("no rigidity output".into()))?;
        let margin = (full.narrow(1, RIGID_CLASS, 1)? - full.narrow(1, 1 - RIGID_CLASS, 1)?)?;
        let margin: Vec<f32> = margin.flatten_all()?.to_vec1()?;
        for (k, e) in chunk.iter().enumerate() {
            let label = |row: usize| -> Vec<u8> {
                margin[row * plane..(row + 1) * plane]
                    .iter()
                    .map(|&m| u8::from(m > 0.0))
                    .collect()
            };
            let (label0, label1) = (label(2 * k), label(2 * k + 1));
            let truths = e.labels0.iter().chain(&e.labels1);
            for (&est, &truth) in label0.iter().chain(&label1).zip(truths) {
                counts[usize::from(truth == 1)][usize::from(est == 1)] += 1;
            }
            let estimate = stacked_mask(&label0, &label1, w, h)?;
            let truth = stacked_mask(&e.labels0, &e.labels1, w, h)?;
            let score = rigidity_score(&estimate, &truth, None)
                .map_err(|e| RtnError::InvalidInput(format!("validation score: {e}")))?;
            moving.extend(score.iou_moving);
            rigid.extend(score.iou_rigid);
            both.extend(score.mean_iou);
            let v = pose
                .get(2 * k)
                .and_then(|r| r.get(..6))
                .ok_or_else(|| RtnError::InvalidModel("pose output is not 6 values".into()))?;
            let est = pose_from_vector(&[v[0], v[1], v[2], v[3], v[4], v[5]].map(f64::from));
            let err = relative_pose_error(&est, &e.cam1_from_cam0);
            trans_cm.push(err.translation_cm());
            rot_deg.push(err.rotation_deg);
        }
    }
    let (pooled_rigid, pooled_moving) = class_ious(&counts);
    let pooled: Vec<f64> = [pooled_rigid, pooled_moving]
        .into_iter()
        .flatten()
        .collect();
    Ok(ValidationReport {
        step,
        pairs: set.len(),
        iou_moving: mean(&moving),
        iou_rigid: mean(&rigid),
        mean_iou: mean(&both),
        pooled_iou_moving: pooled_moving,
        pooled_iou_rigid: pooled_rigid,
        pooled_mean_iou: mean(&pooled),
        translation_cm: (mean(&trans_cm).unwrap_or(f64::NAN), median(&trans_cm)),
        rotation_deg: (mean(&rot_deg).unwrap_or(f64::NAN), median(&rot_deg)),
    })
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.3}"))
}

impl ValidationReport {
    /// Header of the CSV log.
    pub const CSV_HEADER: &'static str = "step,pairs,iou_moving,iou_rigid,mean_iou,\
        translation_cm_mean,translation_cm_median,rotation_deg_mean,rotation_deg_median,\
        pooled_iou_moving,pooled_iou_rigid,pooled_mean_iou";

    /// The report as one CSV row (empty fields for undefined IoUs).
    pub fn csv_row(&self) -> String {
        let f = |v: Option<f64>| v.map_or_else(String::new, |x| format!("{x:.6}"));
        format!(
            "{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{},{},{}",
            self.step,
            self.pairs,
            f(self.iou_moving),
            f(self.iou_rigid),
            f(self.mean_iou),
            self.translation_cm.0,
            self.translation_cm.1,
            self.rotation_deg.0,
            self.rotation_deg.1,
            f(self.pooled_iou_moving),
            f(self.pooled_iou_rigid),
            f(self.pooled_mean_iou)
        )
    }

    /// One human-readable line.
    pub fn summary(&self) -> String {
        format!("step {}: {}", self.step, self.figures())
    }

    /// The figures of [`Self::summary`] without the step (a model scored on its own).
    pub fn figures(&self) -> String {
        format!(
            "validation of {} pairs: IoU moving {}, rigid {}, mean {} (pooled over pixels: \
             moving {}, rigid {}, mean {}); RTN pose {:.3} cm / {:.3}° (median {:.3} cm / \
             {:.3}°)",
            self.pairs,
            opt(self.iou_moving),
            opt(self.iou_rigid),
            opt(self.mean_iou),
            opt(self.pooled_iou_moving),
            opt(self.pooled_iou_rigid),
            opt(self.pooled_mean_iou),
            self.translation_cm.0,
            self.rotation_deg.0,
            self.translation_cm.1,
            self.rotation_deg.1
        )
    }
}
