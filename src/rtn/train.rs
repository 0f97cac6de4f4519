//! RTN training (paper sections 4.1 and 6) on synthetic pairs generated in memory:
//!
//! - data: [`crate::synth::training_pairs`]-style independent pairs of the given presets
//!   (cycled by index), rendered at the network size in parallel with rayon, with
//!   `static_camera_fraction` (paper: 20 % of pairs with an identical camera and a fully
//!   rigid background target); each example is used in both directions (t → t+1 with
//!   `gt.rigidity`, t+1 → t with the inverse pose and `gt.rigidity_backward`), as the
//!   inference runs both;
//! - loss: `L = w_p · L_p + L_r` with `L_p = ρ(t − t*) + w_Θ ρ(Θ − Θ*)` (eq. 6, Huber ρ
//!   with δ = 1, w_Θ = 100, summed over components, mean over the batch) and `L_r` the
//!   two-class cross-entropy summed over the five scales, each scale class-balanced
//!   (weights inversely proportional to the class frequency in the batch) with its
//!   target the majority label of the block it covers;
//! - Adam (β1 0.9, β2 0.999, no weight decay) with a cosine learning-rate decay to 5 %
//!   of `lr`; epochs are seeded permutations of the examples.
//!
//! Everything random comes from `seed` (initialisation, order, direction), so the same
//! configuration trains the same model bit for bit.

use candle_core::{Device, Tensor};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use rand::RngExt;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::encode::{encode_frame, stack_pairs, EncodedFrame};
use super::euler::vector_from_pose;
use super::model::RtnModel;
use super::network::Rtn;
use super::{RtnConfig, RtnError, RIGID_CLASS, SCALES};
use crate::frame::Mask;
use crate::synth::{training_pair, SynthConfig, SynthPreset};

/// Everything that determines a training run.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Network shape (width multiplier and input size; pairs are rendered at that size).
    pub rtn: RtnConfig,
    /// Optimiser steps.
    pub steps: usize,
    /// Pairs per step.
    pub batch: usize,
    /// Peak Adam learning rate (the paper: 2e-4 on 3 GPUs; see models/README.md).
    pub lr: f64,
    /// Seed of the data, the initialisation and the batch order.
    pub seed: u64,
    /// Number of distinct synthetic pairs held in memory.
    pub pairs: usize,
    /// Presets cycled over the examples.
    pub presets: Vec<SynthPreset>,
    /// Fraction of static-camera pairs (paper: 0.2).
    pub static_camera_fraction: f64,
    /// Every other example with the structured-light depth-noise model.
    pub mix_depth_noise: bool,
    /// Weight w_p of the pose loss against the rigidity loss.
    pub pose_weight: f64,
    /// Weight w_Θ of the rotation inside the pose loss (paper: 100).
    pub rotation_weight: f64,
    /// Probability of using an example backwards (t+1 → t).
    pub backward_probability: f64,
}

impl Default for TrainConfig {
    /// The settings of the shipped model (models/README.md).
    fn default() -> Self {
        Self {
            rtn: RtnConfig::default(),
            steps: 1200,
            batch: 8,
            lr: 1e-3,
            seed: 2018,
            pairs: 1800,
            presets: SynthPreset::ALL.to_vec(),
            static_camera_fraction: 0.2,
            mix_depth_noise: true,
            pose_weight: 100.0,
            rotation_weight: 100.0,
            backward_probability: 0.5,
        }
    }
}

/// One encoded training example (both frames, both directions' targets).
struct Example {
    frame0: EncodedFrame,
    frame1: EncodedFrame,
    /// `[t, Θ]` of cam1_from_cam0 and of its inverse.
    pose_forward: [f64; 6],
    pose_backward: [f64; 6],
    /// Rigid (1) / moving (0) labels at the network size for frame t and t+1.
    labels0: Vec<u8>,
    labels1: Vec<u8>,
}

/// Labels (1 rigid) of a 255-rigid mask at `w × h` by nearest sampling.
fn labels_at(mask: &Mask, w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let sy = ((y * mask.height) / h).min(mask.height - 1);
        for x in 0..w {
            let sx = ((x * mask.width) / w).min(mask.width - 1);
            out.push(u8::from(*mask.at(sx, sy) >= 128));
        }
    }
    out
}

fn make_example(cfg: &TrainConfig, index: usize) -> Result<Example, RtnError> {
    let (w, h) = (cfg.rtn.input_width, cfg.rtn.input_height);
    let presets = cfg.presets.len().max(1);
    let preset = cfg
        .presets
        .get(index % presets)
        .copied()
        .unwrap_or(SynthPreset::High);
    let mut base = SynthConfig::new(preset, cfg.seed, 2).with_size(w, h);
    base.static_camera_fraction = cfg.static_camera_fraction;
    base.depth_noise = cfg.mix_depth_noise && (index / presets) % 2 == 1;
    let pair = training_pair(&base, index)?;
    let k = pair.frame0.intrinsics;
    Ok(Example {
        frame0: encode_frame(&pair.frame0.color, &pair.frame0.depth_m, &k, w, h)?,
        frame1: encode_frame(&pair.frame1.color, &pair.frame1.depth_m, &k, w, h)?,
        pose_forward: vector_from_pose(&pair.gt.cam1_from_cam0),
        pose_backward: vector_from_pose(&pair.gt.cam1_from_cam0.inverse()),
        labels0: labels_at(&pair.gt.rigidity, w, h),
        labels1: labels_at(&pair.gt.rigidity_backward, w, h),
    })
}

/// Majority labels of `labels` (`w × h`) over blocks of `f × f` (clipped at the border).
fn downsample_labels(labels: &[u8], w: usize, h: usize, f: usize) -> Vec<u8> {
    let (sw, sh) = (w.div_ceil(f), h.div_ceil(f));
    let mut out = Vec::with_capacity(sw * sh);
    for by in 0..sh {
        for bx in 0..sw {
            let (mut rigid, mut n) = (0usize, 0usize);
            for y in by * f..((by + 1) * f).min(h) {
                for x in bx * f..((bx + 1) * f).min(w) {
                    rigid += labels[y * w + x] as usize;
                    n += 1;
                }
            }
            out.push(u8::from(2 * rigid >= n));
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
/// (`B` planes of `h × w`, 1 rigid).
fn balanced_cross_entropy(logits: &Tensor, labels: &[Vec<u8>]) -> Result<Tensor, RtnError> {
    let (b, _, h, w) = logits.dims4()?;
    let n = (b * h * w) as f32;
    let rigid: usize = labels
        .iter()
        .map(|l| l.iter().map(|&v| v as usize).sum::<usize>())
        .sum();
    let moving = b * h * w - rigid;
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
            let class = if v == 1 { RIGID_CLASS } else { 1 - RIGID_CLASS };
            onehot[(bi * 2 + class) * h * w + i] = 1.0;
            weights[bi * h * w + i] = if v == 1 { w_rigid } else { w_moving };
        }
    }
    let onehot = Tensor::from_vec(onehot, (b, 2, h, w), &Device::Cpu)?;
    let weights = Tensor::from_vec(weights, (b, h, w), &Device::Cpu)?;
    let log_p = candle_nn::ops::log_softmax(logits, 1)?;
    let nll = (log_p * onehot)?.sum(1)?.neg()?;
    let total = weights.sum_all()?.to_scalar::<f32>()?.max(1e-6);
    Ok(((nll * weights)?.sum_all()? / total as f64)?)
}

/// The paper's loss of a batch: `(total, pose part, rigidity part)`.
fn batch_loss(
    net: &Rtn,
    cfg: &TrainConfig,
    examples: &[Example],
    batch: &[(usize, bool)],
) -> Result<(Tensor, f32, f32), RtnError> {
    let (w, h) = (cfg.rtn.input_width, cfg.rtn.input_height);
    let mut frames = Vec::with_capacity(batch.len());
    let mut poses = Vec::with_capacity(batch.len() * 6);
    let mut labels = Vec::with_capacity(batch.len());
    for &(i, backward) in batch {
        let e = examples
            .get(i)
            .ok_or_else(|| RtnError::InvalidConfig("batch index out of range".into()))?;
        if backward {
            frames.push((&e.frame1, &e.frame0));
            poses.extend(e.pose_backward.iter().map(|&v| v as f32));
            labels.push(&e.labels1);
        } else {
            frames.push((&e.frame0, &e.frame1));
            poses.extend(e.pose_forward.iter().map(|&v| v as f32));
            labels.push(&e.labels0);
        }
    }
    let input = stack_pairs(&frames)?;
    let target = Tensor::from_vec(poses, (batch.len(), 6), &Device::Cpu)?;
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

fn validate(cfg: &TrainConfig) -> Result<(), RtnError> {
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
    Ok(())
}

/// Trains an RTN from scratch on in-memory synthetic pairs; `progress(step, loss)` is
/// called after every step with the total loss of that step's batch.
pub fn train(
    cfg: &TrainConfig,
    mut progress: impl FnMut(usize, f32),
) -> Result<RtnModel, RtnError> {
    validate(cfg)?;
    let examples: Vec<Example> = (0..cfg.pairs)
        .into_par_iter()
        .map(|i| make_example(cfg, i))
        .collect::<Result<_, _>>()?;
    let net = Rtn::new(cfg.rtn, cfg.seed)?;
    let mut opt = AdamW::new(
        net.trainable_vars(),
        ParamsAdamW {
            lr: cfg.lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x05ee_d0fb_a7c4);
    let mut order: Vec<usize> = Vec::new();
    for step in 0..cfg.steps {
        let mut batch = Vec::with_capacity(cfg.batch);
        while batch.len() < cfg.batch {
            if order.is_empty() {
                // A new epoch: a seeded Fisher-Yates permutation (popped from the back).
                order = (0..cfg.pairs).collect();
                for i in (1..order.len()).rev() {
                    let j = rng.random_range(0..=i);
                    order.swap(i, j);
                }
            }
            if let Some(i) = order.pop() {
                let backward = rng.random_bool(cfg.backward_probability);
                batch.push((i, backward));
            }
        }
        let progress_frac = step as f64 / cfg.steps.max(1) as f64;
        let lr =
            cfg.lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * progress_frac).cos()));
        opt.set_learning_rate(lr);
        let (loss, _, _) = batch_loss(&net, cfg, &examples, &batch)?;
        let value = loss.to_scalar::<f32>()?;
        if !value.is_finite() {
            return Err(RtnError::Diverged(step));
        }
        opt.backward_step(&loss)?;
        progress(step, value);
    }
    Ok(RtnModel::new(net))
}

#[cfg(test)]
mod tests {
    use super::*;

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
            ..TrainConfig::default()
        }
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
