//! RTN training (paper sections 4.1 and 6) on synthetic pairs generated in memory:
//!
//! - data: [`crate::synth::training_pairs`]-style independent pairs of the given presets
//!   (cycled by index), rendered at the network size in parallel with rayon, with
//!   `static_camera_fraction` (camera pauses while the movers go on), the paper's frame
//!   intervals (keyframes 1, 2, 5: larger motions) and identical views (20 % of the
//!   examples: one frame twice, all-rigid target, identity pose; see [`augment`]);
//!   each example is used in both directions (t → t+1 with `gt.rigidity`, t+1 → t with
//!   the inverse pose and `gt.rigidity_backward`), as the inference runs both;
//! - loss: `L = w_p · L_p + L_r` with `L_p = ρ(t − t*) + w_Θ ρ(Θ − Θ*)` (eq. 6, Huber ρ
//!   with δ = 1, w_Θ = 100, summed over components, mean over the batch) and `L_r` the
//!   two-class cross-entropy summed over the five scales, each scale class-balanced
//!   (weights inversely proportional to the class frequency in the batch) with its
//!   target the majority label of the block it covers;
//! - Adam (β1 0.9, β2 0.999, no weight decay, [`adam`]) with a cosine
//!   learning-rate decay to 5 % of `lr` ([`LrSchedule`]); epochs are seeded
//!   permutations of the examples;
//! - every `checkpoint_every` steps a resumable checkpoint ([`checkpoint`]) and
//!   every `validate_every` steps the validation of [`validate`].
//!
//! Everything random comes from `seed` (initialisation, order, direction, identical
//! views), so the same configuration trains the same model bit for bit, also when the
//! run is split into a run and its resumption from a checkpoint.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rand::RngExt;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub mod adam;
pub mod adapt;
pub mod augment;
pub mod checkpoint;
pub mod config;
pub mod examples;
pub mod validate;

pub use checkpoint::{load_checkpoint, TrainState};
pub use config::{LrSchedule, TrainConfig};
pub use validate::ValidationReport;

use crate::rtn::encode::stack_pairs;
use crate::rtn::model::RtnModel;
use crate::rtn::network::Rtn;
use crate::rtn::{RtnConfig, RtnError, RIGID_CLASS, SCALES};
use crate::synth::SynthError;
use adam::Adam;
use checkpoint::{prune_checkpoints, save_checkpoint};
use examples::{make_example, Example, IGNORE_LABEL};
use validate::{evaluate, validation_set};

impl From<SynthError> for RtnError {
    fn from(e: SynthError) -> Self {
        RtnError::Synth(Box::new(e))
    }
}

/// How a run is carried out, without effect on the weights: device, checkpoints and
/// validation.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Where the network trains (the result comes back on the CPU).
    pub device: Device,
    /// Folder of checkpoints and the validation log; `None`: neither is written.
    pub checkpoint_dir: Option<PathBuf>,
    /// A checkpoint every this many steps and at the end (0: only at the end).
    pub checkpoint_every: usize,
    /// Checkpoints kept (older ones are deleted; 0 keeps all).
    pub keep_checkpoints: usize,
    /// Validation every this many steps and at the end (0: only at the end).
    pub validate_every: usize,
    /// Size of the validation set (0: no validation).
    pub validation_pairs: usize,
    /// On resuming with a larger `steps` than the checkpoint's run: the learning rate
    /// the re-planned cosine decay starts from (default: where the old one stood).
    pub restart_lr: Option<f64>,
}

impl Default for TrainOptions {
    /// CPU, no checkpoints, validation of 24 pairs every 100 steps.
    fn default() -> Self {
        Self {
            device: Device::Cpu,
            checkpoint_dir: None,
            checkpoint_every: 100,
            keep_checkpoints: 3,
            validate_every: 100,
            validation_pairs: 24,
            restart_lr: None,
        }
    }
}

/// What a run reports while it goes.
#[derive(Debug)]
pub enum TrainEvent<'a> {
    /// Data and network are ready; steps `first_step..total_steps` follow.
    Started {
        /// Steps already done (a resumed run starts after its checkpoint).
        first_step: usize,
        /// The run's total steps.
        total_steps: usize,
        /// Pairs per step.
        batch: usize,
    },
    /// Step `step` (0-based) is done with this batch loss and learning rate.
    Step {
        /// Index of the step.
        step: usize,
        /// Total loss of the step's batch.
        loss: f32,
        /// Learning rate the step used.
        lr: f64,
    },
    /// The validation after a step.
    Validated(&'a ValidationReport),
    /// A checkpoint was written (the `.safetensors` file; `--resume` takes it).
    Checkpointed(&'a Path),
}

/// Majority labels of `labels` (`w × h`) over blocks of `f × f` (clipped at the border),
/// among the block's labelled pixels; a block without one is [`IGNORE_LABEL`].
fn downsample_labels(labels: &[u8], w: usize, h: usize, f: usize) -> Vec<u8> {
    let (sw, sh) = (w.div_ceil(f), h.div_ceil(f));
    let mut out = Vec::with_capacity(sw * sh);
    for by in 0..sh {
        for bx in 0..sw {
            let (mut rigid, mut n) = (0usize, 0usize);
            for y in by * f..((by + 1) * f).min(h) {
                for x in bx * f..((bx + 1) * f).min(w) {
                    let v = labels[y * w + x];
                    if v != IGNORE_LABEL {
                        rigid += v as usize;
                        n += 1;
                    }
                }
            }
            out.push(if n == 0 {
                IGNORE_LABEL
            } else {
                u8::from(2 * rigid >= n)
            });
        }
    }
    out
}

/// Huber loss (δ = 1) of every element, summed over dim 1 and averaged over dim 0.
fn huber(diff: &Tensor) -> candle_core::Result<Tensor> {
    let a = diff.abs()?;
    let q = a.minimum(1.0)?;
    let per = ((q.sqr()? * 0.5)? + (a - q)?)?;
    per.sum(1)?.mean(0)
}

/// The class-balanced two-class cross-entropy of `[B, 2, h, w]` logits against labels
/// (`B` planes of `h × w`, 1 rigid, [`IGNORE_LABEL`] left out).
fn balanced_cross_entropy(logits: &Tensor, labels: &[Vec<u8>]) -> Result<Tensor, RtnError> {
    let (b, _, h, w) = logits.dims4()?;
    let count = |class: u8| -> usize {
        labels
            .iter()
            .map(|l| l.iter().filter(|&&v| v == class).count())
            .sum()
    };
    let (rigid, moving) = (count(1), count(0));
    let n = (rigid + moving) as f32;
    let weight_of = |count: usize| {
        if count == 0 {
            0.0
        } else {
            n / (2.0 * count as f32)
        }
    };
    let (w_rigid, w_moving) = (weight_of(rigid), weight_of(moving));
    let mut onehot = vec![0f32; b * 2 * h * w];
    let mut weights = vec![0f32; b * h * w];
    for (bi, l) in labels.iter().enumerate() {
        for (i, &v) in l.iter().enumerate() {
            if v == IGNORE_LABEL {
                continue;
            }
            let class = if v == 1 { RIGID_CLASS } else { 1 - RIGID_CLASS };
            onehot[(bi * 2 + class) * h * w + i] = 1.0;
            weights[bi * h * w + i] = if v == 1 { w_rigid } else { w_moving };
        }
    }
    let onehot = Tensor::from_vec(onehot, (b, 2, h, w), logits.device())?;
    let weights = Tensor::from_vec(weights, (b, h, w), logits.device())?;
    let log_p = candle_nn::ops::log_softmax(logits, 1)?;
    let nll = (log_p * onehot)?.sum(1)?.neg()?;
    let total = weights.sum_all()?.to_scalar::<f32>()?.max(1e-6);
    Ok(((nll * weights)?.sum_all()? / total as f64)?)
}

/// One batch entry: example index, backwards (t+1 → t), identical views.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Slot {
    pub(crate) index: usize,
    pub(crate) backward: bool,
    pub(crate) identical: bool,
}

/// The paper's loss of a batch: `(total, pose part, rigidity part)`.
pub(crate) fn batch_loss(
    net: &Rtn,
    cfg: &TrainConfig,
    examples: &[Example],
    batch: &[Slot],
) -> Result<(Tensor, f32, f32), RtnError> {
    let (w, h) = (cfg.rtn.input_width, cfg.rtn.input_height);
    let all_rigid = vec![1u8; w * h];
    let mut frames = Vec::with_capacity(batch.len());
    let mut poses = Vec::with_capacity(batch.len() * 6);
    let mut labels = Vec::with_capacity(batch.len());
    for slot in batch {
        let e = examples
            .get(slot.index)
            .ok_or_else(|| RtnError::InvalidConfig("batch index out of range".into()))?;
        let (first, second, pose, label) = if slot.backward {
            (&e.frame1, &e.frame0, &e.pose_backward, &e.labels1)
        } else {
            (&e.frame0, &e.frame1, &e.pose_forward, &e.labels0)
        };
        if slot.identical {
            // The paper's identical views: the first frame twice, no motion, all rigid.
            frames.push((first, first));
            poses.extend([0f32; 6]);
            labels.push(&all_rigid);
        } else {
            frames.push((first, second));
            poses.extend(pose.iter().map(|&v| v as f32));
            labels.push(label);
        }
    }
    let device = net.device();
    let input = stack_pairs(&frames)?.to_device(&device)?;
    let target = Tensor::from_vec(poses, (batch.len(), 6), &device)?;
    let (pose, logits) = net.forward(&input, true)?;
    let diff = (pose - target)?;
    let pose_loss =
        (huber(&diff.narrow(1, 0, 3)?)? + (huber(&diff.narrow(1, 3, 3)?)? * cfg.rotation_weight)?)?;
    let mut rigidity_loss: Option<Tensor> = None;
    for (s, l) in logits.iter().enumerate().take(SCALES) {
        let f = 1usize << s;
        let scaled: Vec<Vec<u8>> = labels
            .iter()
            .map(|l| {
                if f == 1 {
                    l.to_vec()
                } else {
                    downsample_labels(l, w, h, f)
                }
            })
            .collect();
        let ce = balanced_cross_entropy(l, &scaled)?;
        rigidity_loss = Some(match rigidity_loss {
            None => ce,
            Some(acc) => (acc + ce)?,
        });
    }
    let rigidity_loss =
        rigidity_loss.ok_or_else(|| RtnError::InvalidModel("no rigidity output".into()))?;
    let total = ((&pose_loss * cfg.pose_weight)? + &rigidity_loss)?;
    Ok((
        total,
        pose_loss.to_scalar::<f32>()?,
        rigidity_loss.to_scalar::<f32>()?,
    ))
}

pub(crate) fn check_config(cfg: &TrainConfig) -> Result<(), RtnError> {
    cfg.rtn.validate()?;
    if cfg.batch == 0 || cfg.pairs == 0 || cfg.presets.is_empty() {
        return Err(RtnError::InvalidConfig(
            "batch, pairs and presets must be non-empty".into(),
        ));
    }
    if !(cfg.lr > 0.0 && cfg.lr.is_finite() && (0.0..=1.0).contains(&cfg.backward_probability)) {
        return Err(RtnError::InvalidConfig(
            "lr must be > 0, backward probability in [0, 1]".into(),
        ));
    }
    if !(0.0..=1.0).contains(&cfg.realism_probability) {
        return Err(RtnError::InvalidConfig(format!(
            "realism probability {} outside [0, 1]",
            cfg.realism_probability
        )));
    }
    augment::check(&cfg.frame_intervals, cfg.identical_view_fraction)
}

/// Seed of the batch-order stream (epoch permutations and directions).
pub(crate) fn order_rng(cfg: &TrainConfig) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x05ee_d0fb_a7c4)
}

/// The batch of `step`: the next examples of the seeded epoch permutation (a new one
/// when it runs out), each with a drawn direction and the identical-view draw.
fn next_batch(
    cfg: &TrainConfig,
    step: usize,
    rng: &mut ChaCha8Rng,
    order: &mut Vec<usize>,
) -> Vec<Slot> {
    let mut batch = Vec::with_capacity(cfg.batch);
    while batch.len() < cfg.batch {
        if order.is_empty() {
            // A new epoch: a seeded Fisher-Yates permutation (popped from the back).
            *order = (0..cfg.pairs).collect();
            for i in (1..order.len()).rev() {
                let j = rng.random_range(0..=i);
                order.swap(i, j);
            }
        }
        if let Some(index) = order.pop() {
            let backward = rng.random_bool(cfg.backward_probability);
            let identical = augment::is_identical_view(
                cfg.seed,
                step,
                batch.len(),
                cfg.identical_view_fraction,
            );
            batch.push(Slot {
                index,
                backward,
                identical,
            });
        }
    }
    batch
}

/// A trainable network of shape `rtn` with (copies of) `tensors`, on `device`.
pub(crate) fn network_on(
    rtn: RtnConfig,
    tensors: &std::collections::BTreeMap<String, Tensor>,
    device: &Device,
) -> Result<Rtn, RtnError> {
    let mut on_device = std::collections::BTreeMap::new();
    for (name, t) in tensors {
        on_device.insert(name.clone(), t.to_device(device)?);
    }
    Rtn::from_tensors(rtn, on_device)
}

/// Adam over `net` at `cfg.lr`; continuing `resume`, with its moments restored and
/// `schedule` re-planned to `cfg.steps` (see [`LrSchedule::continued`]).
pub(crate) fn optimiser_for(
    net: &Rtn,
    cfg: &TrainConfig,
    opts: &TrainOptions,
    resume: Option<&TrainState>,
    schedule: &mut LrSchedule,
) -> Result<Adam, RtnError> {
    let mut opt = Adam::new(net.named_trainable_vars(), cfg.lr)?;
    if let Some(state) = resume {
        *schedule = schedule.continued(state.step, cfg.steps, opts.restart_lr);
        opt.restore(&state.adam)?;
    }
    Ok(opt)
}

/// One optimiser step on `batch` at `(step, lr)`: the loss, Adam's update and the
/// running mean of the loss, reported to `observe`; a loss that is not finite ends the
/// run.
#[allow(clippy::too_many_arguments)]
pub(crate) fn optimiser_step(
    net: &Rtn,
    cfg: &TrainConfig,
    examples: &[Example],
    batch: &[Slot],
    opt: &mut Adam,
    (step, lr): (usize, f64),
    ema_loss: &mut Option<f32>,
    observe: &mut impl FnMut(TrainEvent<'_>),
) -> Result<(), RtnError> {
    opt.set_learning_rate(lr);
    let (loss, _, _) = batch_loss(net, cfg, examples, batch)?;
    let value = loss.to_scalar::<f32>()?;
    if !value.is_finite() {
        return Err(RtnError::Diverged(step));
    }
    opt.backward_step(&loss)?;
    *ema_loss = Some(ema_loss.map_or(value, |e: f32| 0.98 * e + 0.02 * value));
    observe(TrainEvent::Step {
        step,
        loss: value,
        lr,
    });
    Ok(())
}

/// After `done` steps (`last`: the run's end): when `opts` asks for a checkpoint now,
/// writes the state `state` makes, prunes the old ones and reports it.
pub(crate) fn checkpoint_if_due(
    opts: &TrainOptions,
    done: usize,
    last: bool,
    observe: &mut impl FnMut(TrainEvent<'_>),
    state: impl FnOnce() -> Result<TrainState, RtnError>,
) -> Result<(), RtnError> {
    let Some(dir) = &opts.checkpoint_dir else {
        return Ok(());
    };
    if last || (opts.checkpoint_every > 0 && done.is_multiple_of(opts.checkpoint_every)) {
        let path = save_checkpoint(dir, &state()?)?;
        prune_checkpoints(dir, opts.keep_checkpoints)?;
        observe(TrainEvent::Checkpointed(&path));
    }
    Ok(())
}

/// Trains an RTN from scratch on in-memory synthetic pairs on the CPU, without
/// checkpoints or validation; `progress(step, loss)` is called after every step with
/// the total loss of that step's batch.
pub fn train(
    cfg: &TrainConfig,
    mut progress: impl FnMut(usize, f32),
) -> Result<RtnModel, RtnError> {
    let opts = TrainOptions {
        validation_pairs: 0,
        ..TrainOptions::default()
    };
    train_with(cfg, &opts, None, |e| {
        if let TrainEvent::Step { step, loss, .. } = e {
            progress(step, loss);
        }
    })
}

/// Trains an RTN (from scratch, or continuing `resume`, whose configuration must equal
/// `cfg` but for `steps`, the new total) with checkpoints and validation as `opts` asks;
/// `observe` sees every [`TrainEvent`]. The result is on the CPU.
pub fn train_with(
    cfg: &TrainConfig,
    opts: &TrainOptions,
    resume: Option<TrainState>,
    mut observe: impl FnMut(TrainEvent<'_>),
) -> Result<RtnModel, RtnError> {
    check_config(cfg)?;
    if let Some(state) = &resume {
        if state.config.with_steps(0) != cfg.with_steps(0) {
            return Err(RtnError::InvalidConfig(
                "the checkpoint was trained with another configuration than this run's \
                 (only --steps may change on --resume)"
                    .into(),
            ));
        }
        if cfg.steps < state.step {
            return Err(RtnError::InvalidConfig(format!(
                "--steps {} is fewer than the checkpoint's {} steps done (--steps is the total)",
                cfg.steps, state.step
            )));
        }
    }
    if let Some(lr) = opts.restart_lr {
        if !(lr > 0.0 && lr.is_finite()) {
            return Err(RtnError::InvalidConfig(format!(
                "restart lr {lr} must be > 0"
            )));
        }
    }
    let examples: Vec<Example> = (0..cfg.pairs)
        .into_par_iter()
        .map(|i| make_example(cfg, i))
        .collect::<Result<_, _>>()?;
    let validation = validation_set(cfg, opts.validation_pairs)?;
    let mut rng = order_rng(cfg);
    let mut order: Vec<usize> = Vec::new();
    let (net, mut schedule, first_step, mut ema_loss) = match &resume {
        None => (
            Rtn::new(cfg.rtn, cfg.seed)?.to_device(&opts.device)?,
            LrSchedule::fresh(cfg),
            0,
            None,
        ),
        Some(state) => {
            rng.set_word_pos(state.order_rng_word_pos);
            order.clone_from(&state.order_remaining);
            (
                network_on(cfg.rtn, &state.network, &opts.device)?,
                state.schedule,
                state.step,
                state.ema_loss,
            )
        }
    };
    let mut opt = optimiser_for(&net, cfg, opts, resume.as_ref(), &mut schedule)?;
    drop(resume);
    observe(TrainEvent::Started {
        first_step,
        total_steps: cfg.steps,
        batch: cfg.batch,
    });
    let mut last_validated = None;
    for step in first_step..cfg.steps {
        let batch = next_batch(cfg, step, &mut rng, &mut order);
        let lr = schedule.lr_at(step);
        let at = (step, lr);
        optimiser_step(
            &net,
            cfg,
            &examples,
            &batch,
            &mut opt,
            at,
            &mut ema_loss,
            &mut observe,
        )?;
        let done = step + 1;
        let last = done == cfg.steps;
        if !validation.is_empty()
            && (last || (opts.validate_every > 0 && done % opts.validate_every == 0))
        {
            let report = evaluate(&net, &validation, done)?;
            last_validated = Some(done);
            observe(TrainEvent::Validated(&report));
        }
        checkpoint_if_due(opts, done, last, &mut observe, || {
            Ok(TrainState {
                config: cfg.clone(),
                step: done,
                network: net.tensors()?,
                adam: opt.state()?,
                schedule,
                order_rng_word_pos: rng.get_word_pos(),
                order_remaining: order.clone(),
                ema_loss,
            })
        })?;
    }
    // A resumed run with nothing left to do still reports where it stands.
    if !validation.is_empty() && last_validated.is_none() && first_step == cfg.steps {
        let report = evaluate(&net, &validation, cfg.steps)?;
        observe(TrainEvent::Validated(&report));
    }
    RtnModel::new(net.to_device(&Device::Cpu)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::SynthPreset;

    fn tiny(steps: usize) -> TrainConfig {
        TrainConfig {
            rtn: RtnConfig {
                width_multiplier: 0.125,
                input_width: 64,
                input_height: 64,
            },
            steps,
            batch: 2,
            lr: 2e-3,
            seed: 5,
            pairs: 2,
            presets: vec![SynthPreset::High],
            backward_probability: 0.0,
            frame_intervals: vec![1],
            identical_view_fraction: 0.0,
            ..TrainConfig::shipped()
        }
    }

    /// Final weights of a model, by name.
    fn weights(model: &RtnModel) -> Vec<(String, Vec<f32>)> {
        model
            .network()
            .tensors()
            .unwrap()
            .into_iter()
            .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1().unwrap()))
            .collect()
    }

    /// A config with all augmentation on, both directions and more pairs than a batch,
    /// so that a resume crosses an epoch boundary mid-way.
    fn augmented(steps: usize) -> TrainConfig {
        TrainConfig {
            pairs: 5,
            presets: SynthPreset::ALL.to_vec(),
            backward_probability: 0.5,
            frame_intervals: vec![1, 2, 5],
            identical_view_fraction: 0.3,
            rtn: RtnConfig {
                width_multiplier: 0.125,
                input_width: 32,
                input_height: 32,
            },
            ..tiny(steps)
        }
    }

    #[test]
    fn resumed_training_is_bit_identical_to_a_straight_run() {
        // Proves checkpoints hold the whole state (weights, running statistics, Adam
        // moments and count, schedule, order stream and epoch remainder): 6 straight
        // steps equal 4 steps + checkpoint + resume for 2, bit for bit, losses included.
        let dir = tempfile_dir("resume");
        let cfg = augmented(6);
        let opts = TrainOptions {
            checkpoint_dir: Some(dir.clone()),
            checkpoint_every: 4,
            keep_checkpoints: 0,
            validation_pairs: 0,
            ..TrainOptions::default()
        };
        let mut straight_losses = Vec::new();
        let straight = train_with(&cfg, &opts, None, |e| {
            if let TrainEvent::Step { loss, .. } = e {
                straight_losses.push(loss);
            }
        })
        .unwrap();
        let state =
            crate::rtn::train::load_checkpoint(&dir.join("step-000004.safetensors")).unwrap();
        assert_eq!(state.step, 4);
        let mut resumed_losses = Vec::new();
        let resumed = train_with(&cfg, &opts, Some(state), |e| {
            if let TrainEvent::Step { loss, .. } = e {
                resumed_losses.push(loss);
            }
        })
        .unwrap();
        assert_eq!(resumed_losses, straight_losses[4..]);
        assert_eq!(weights(&resumed), weights(&straight));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_longer_total_continues_a_finished_run() {
        // Proves `--steps` on resume is the total: a 3-step run resumed to 5 steps does
        // 2 more (steps 3 and 4), ends with a checkpoint at 5, and a shorter total or a
        // changed configuration is refused.
        let dir = tempfile_dir("longer");
        let cfg = augmented(3);
        let opts = TrainOptions {
            checkpoint_dir: Some(dir.clone()),
            checkpoint_every: 0,
            validation_pairs: 0,
            ..TrainOptions::default()
        };
        train_with(&cfg, &opts, None, |_| {}).unwrap();
        let state = crate::rtn::train::load_checkpoint(&dir).unwrap();
        assert_eq!(state.step, 3);
        let mut steps = Vec::new();
        let mut lrs = Vec::new();
        train_with(&cfg.with_steps(5), &opts, Some(state.clone()), |e| {
            if let TrainEvent::Step { step, lr, .. } = e {
                steps.push(step);
                lrs.push(lr);
            }
        })
        .unwrap();
        assert_eq!(steps, vec![3, 4]);
        // Without a restart rate the continuation stays where the finished decay
        // stood (its 5 % floor).
        assert!(
            lrs.iter().all(|l| (l - 0.05 * cfg.lr).abs() < 1e-15),
            "{lrs:?}"
        );
        assert_eq!(crate::rtn::train::load_checkpoint(&dir).unwrap().step, 5);
        // With one, a new cosine segment starts there and decays.
        let restart = TrainOptions {
            restart_lr: Some(1e-3),
            ..opts.clone()
        };
        lrs.clear();
        train_with(&cfg.with_steps(5), &restart, Some(state.clone()), |e| {
            if let TrainEvent::Step { lr, .. } = e {
                lrs.push(lr);
            }
        })
        .unwrap();
        assert!((lrs[0] - 1e-3).abs() < 1e-15 && lrs[1] < lrs[0], "{lrs:?}");
        assert!(train_with(&cfg.with_steps(2), &opts, Some(state.clone()), |_| {}).is_err());
        let other = TrainConfig {
            lr: 1e-4,
            ..cfg.clone()
        };
        assert!(train_with(&other, &opts, Some(state), |_| {}).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn validation_runs_periodically_and_at_the_end() {
        // Proves the validation schedule (after steps 2 and 3 of 3 with every 2) and
        // sane figures: IoUs in [0, 1] and finite pose errors on 3 pairs.
        let cfg = augmented(3);
        let opts = TrainOptions {
            validate_every: 2,
            validation_pairs: 3,
            ..TrainOptions::default()
        };
        let mut reports = Vec::new();
        train_with(&cfg, &opts, None, |e| {
            if let TrainEvent::Validated(r) = e {
                reports.push(r.clone());
            }
        })
        .unwrap();
        assert_eq!(reports.iter().map(|r| r.step).collect::<Vec<_>>(), [2, 3]);
        for r in &reports {
            assert_eq!(r.pairs, 3);
            let iou = r.mean_iou.unwrap();
            assert!((0.0..=1.0).contains(&iou), "{iou}");
            assert!(r.translation_cm.0.is_finite() && r.rotation_deg.0.is_finite());
            assert_eq!(r.csv_row().split(',').count(), 12);
            let pooled = r.pooled_mean_iou.unwrap();
            assert!((0.0..=1.0).contains(&pooled), "{pooled}");
        }
    }

    #[test]
    fn identical_views_are_one_frame_twice_with_an_all_rigid_target() {
        // Proves the identical-view example: the batch input repeats frame t in both
        // halves, and its loss is that of an all-rigid, zero-motion target, which for
        // the same network and a real pair's frame differs from the real pair's loss.
        let cfg = augmented(1);
        let examples: Vec<Example> = (0..2)
            .map(|i| make_example(&cfg, i))
            .collect::<Result<_, _>>()
            .unwrap();
        let net = Rtn::new(cfg.rtn, 3).unwrap();
        let slot = |identical| Slot {
            index: 0,
            backward: false,
            identical,
        };
        let (same, _, _) = batch_loss(&net, &cfg, &examples, &[slot(true)]).unwrap();
        let (real, _, _) = batch_loss(&net, &cfg, &examples, &[slot(false)]).unwrap();
        assert_ne!(
            same.to_scalar::<f32>().unwrap(),
            real.to_scalar::<f32>().unwrap()
        );
        // The all-rigid target at every scale with zero pose: a hand-built check of the
        // pieces on the same input.
        let e = &examples[0];
        let input = stack_pairs(&[(&e.frame0, &e.frame0)]).unwrap();
        let (pose, logits) = net.forward(&input, true).unwrap();
        let pose_part = (huber(&pose.narrow(1, 0, 3).unwrap()).unwrap()
            + (huber(&pose.narrow(1, 3, 3).unwrap()).unwrap() * cfg.rotation_weight).unwrap())
        .unwrap();
        let mut expected = (pose_part * cfg.pose_weight).unwrap();
        for l in &logits {
            let (_, _, h, w) = l.dims4().unwrap();
            let ce = balanced_cross_entropy(l, &[vec![1u8; w * h]]).unwrap();
            expected = (expected + ce).unwrap();
        }
        let (a, b) = (
            same.to_scalar::<f32>().unwrap(),
            expected.to_scalar::<f32>().unwrap(),
        );
        assert!((a - b).abs() <= 1e-5 * b.abs(), "{a} vs {b}");
    }

    #[test]
    fn the_fresh_schedule_is_the_original_cosine() {
        // Proves the schedule of a fresh run is lr·(0.05 + 0.95·½(1 + cos πp)) exactly
        // (so the shipped recipe is unchanged) and ends at the 5 % floor.
        let cfg = tiny(10);
        let s = LrSchedule::fresh(&cfg);
        for step in 0..=10 {
            let p = step as f64 / 10.0;
            let old = cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()));
            assert_eq!(s.lr_at(step).to_bits(), old.to_bits(), "{step}");
        }
        assert!((s.lr_at(10) - 0.05 * cfg.lr).abs() < 1e-18);
    }

    fn tempfile_dir(what: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("rtn-train-{what}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    #[test]
    fn training_overfits_a_fixed_batch() {
        // Proves the losses and gradients are wired: on one fixed two-pair batch (every
        // step sees the same data, forward direction only) the loss falls clearly.
        let mut losses = Vec::new();
        train(&tiny(25), |_, l| losses.push(l)).unwrap();
        let first = losses[..3].iter().sum::<f32>() / 3.0;
        let last = losses[losses.len() - 3..].iter().sum::<f32>() / 3.0;
        assert!(last < 0.7 * first, "loss {first} -> {last}");
    }

    #[test]
    fn training_is_deterministic_for_a_seed() {
        // Proves seeded training: two runs give bit-identical weights and losses.
        let cfg = TrainConfig {
            backward_probability: 0.5,
            ..tiny(3)
        };
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        let a = train(&cfg, |_, l| la.push(l))
            .unwrap()
            .network()
            .tensors()
            .unwrap();
        let b = train(&cfg, |_, l| lb.push(l))
            .unwrap()
            .network()
            .tensors()
            .unwrap();
        assert_eq!(la, lb);
        for (name, t) in &a {
            let va: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            let vb: Vec<f32> = b[name].flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(va, vb, "{name}");
        }
    }

    #[test]
    fn block_labels_take_the_majority() {
        // Proves the coarse-scale targets: a 4×2 plane with rigid left half gives
        // [1, 0] at factor 2 and a single rigid (tie → rigid) label at factor 4.
        let labels = [1, 1, 0, 0, 1, 1, 0, 0];
        assert_eq!(downsample_labels(&labels, 4, 2, 2), vec![1, 0]);
        assert_eq!(downsample_labels(&labels, 4, 2, 4), vec![1]);
    }

    #[test]
    fn bad_training_configs_are_errors() {
        // Proves invalid settings are reported instead of panicking.
        assert!(train(
            &TrainConfig {
                batch: 0,
                ..tiny(1)
            },
            |_, _| {}
        )
        .is_err());
        let bad_size = TrainConfig {
            rtn: RtnConfig {
                input_width: 50,
                ..tiny(1).rtn
            },
            ..tiny(1)
        };
        assert!(train(&bad_size, |_, _| {}).is_err());
    }
}
