//! What determines a training run (and so the trained weights): [`TrainConfig`], and the
//! cosine learning-rate decay it implies ([`LrSchedule`]). Read by the run, its
//! checkpoints and its validation.

use super::augment::{PAPER_FRAME_INTERVALS, PAPER_IDENTICAL_VIEW_FRACTION};
use crate::rtn::RtnConfig;
use crate::synth::SynthPreset;

/// Everything that determines a training run (and so the trained weights).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Network shape (width multiplier and input size; pairs are rendered at that size).
    pub rtn: RtnConfig,
    /// Optimiser steps in total (a resumed run continues up to this count).
    pub steps: usize,
    /// Pairs per step.
    pub batch: usize,
    /// Peak Adam learning rate (the paper: 2e-4 on 3 GPUs; see models/EXPERIMENTS.md).
    pub lr: f64,
    /// Seed of the data, the initialisation and the batch order.
    pub seed: u64,
    /// Number of distinct synthetic pairs held in memory.
    pub pairs: usize,
    /// Presets cycled over the examples.
    pub presets: Vec<SynthPreset>,
    /// Fraction of pairs where the camera pauses while the movers go on.
    pub static_camera_fraction: f64,
    /// Every other example with the structured-light depth-noise model.
    pub mix_depth_noise: bool,
    /// Weight w_p of the pose loss against the rigidity loss.
    pub pose_weight: f64,
    /// Weight w_Θ of the rotation inside the pose loss (paper: 100).
    pub rotation_weight: f64,
    /// Probability of using an example backwards (t+1 → t).
    pub backward_probability: f64,
    /// Frame intervals cycled over the examples (paper: keyframes 1, 2, 5).
    pub frame_intervals: Vec<usize>,
    /// Probability of an identical-view example (paper: 0.2).
    pub identical_view_fraction: f64,
    /// Probability of each real-recording trait of an example (near static furniture,
    /// hand-held turns, sensor colour; [`crate::synth::Realism`]), drawn independently.
    pub realism_probability: f64,
    /// Which traits `realism_probability` draws.
    pub realism_traits: crate::synth::Realism,
}

impl Default for TrainConfig {
    /// The default recipe of `rigidflow train`: the shipped model's
    /// ([`TrainConfig::shipped`]).
    fn default() -> Self {
        Self::shipped()
    }
}

impl TrainConfig {
    /// Exactly the settings that trained `models/rtn.safetensors` (models/README.md):
    /// 2 400 steps over 3 600 pairs with the paper's frame intervals and identical views.
    pub fn shipped() -> Self {
        Self {
            rtn: RtnConfig::default(),
            steps: 2400,
            batch: 8,
            lr: 1e-3,
            seed: 2019,
            pairs: 3600,
            presets: SynthPreset::ALL.to_vec(),
            static_camera_fraction: 0.2,
            mix_depth_noise: true,
            pose_weight: 100.0,
            rotation_weight: 100.0,
            backward_probability: 0.5,
            frame_intervals: PAPER_FRAME_INTERVALS.to_vec(),
            identical_view_fraction: PAPER_IDENTICAL_VIEW_FRACTION,
            realism_probability: 0.0,
            realism_traits: crate::synth::Realism::ALL,
        }
    }

    /// The configuration with `steps` replaced (what a resumed run may change).
    pub fn with_steps(&self, steps: usize) -> Self {
        Self {
            steps,
            ..self.clone()
        }
    }
}

/// The cosine learning-rate decay: from `start_fraction · peak_lr` at `start_step` to
/// 5 % of `peak_lr` at `total_steps`. A fresh run has one segment from step 0 at the
/// peak; a run resumed with more steps re-plans it from the resume step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LrSchedule {
    /// The configuration's `lr`.
    pub peak_lr: f64,
    /// Step where this segment starts.
    pub start_step: usize,
    /// Learning rate at `start_step` as a fraction of `peak_lr`.
    pub start_fraction: f64,
    /// Step where the decay reaches the floor (the run's total).
    pub total_steps: usize,
}

/// Floor of the decay as a fraction of the peak.
const LR_FLOOR_FRACTION: f64 = 0.05;

impl LrSchedule {
    /// The schedule of a fresh run.
    pub fn fresh(cfg: &TrainConfig) -> Self {
        Self {
            peak_lr: cfg.lr,
            start_step: 0,
            start_fraction: 1.0,
            total_steps: cfg.steps,
        }
    }

    /// The learning rate of step `step`.
    pub fn lr_at(&self, step: usize) -> f64 {
        let span = self.total_steps.saturating_sub(self.start_step).max(1);
        let p = (step.saturating_sub(self.start_step) as f64 / span as f64).min(1.0);
        // For a fresh run this is the original lr · (0.05 + 0.95 · ½(1 + cos πp)),
        // rounding included (1 − 0.05 is 0.95 in f64).
        self.peak_lr
            * (LR_FLOOR_FRACTION
                + (self.start_fraction - LR_FLOOR_FRACTION)
                    * 0.5
                    * (1.0 + (std::f64::consts::PI * p).cos()))
    }

    /// The schedule for continuing at `step` up to `total_steps`: unchanged when the
    /// total is, otherwise a new cosine segment from `restart_lr` (or the current rate).
    pub fn continued(&self, step: usize, total_steps: usize, restart_lr: Option<f64>) -> Self {
        if total_steps == self.total_steps {
            return *self;
        }
        let current = self.lr_at(step);
        Self {
            peak_lr: self.peak_lr,
            start_step: step,
            start_fraction: restart_lr.unwrap_or(current) / self.peak_lr,
            total_steps,
        }
    }
}
