//! Adaptation of the RTN to a user's own camera: fine-tuning on unlabelled real pairs
//! whose targets come from the geometry (the paper trains on synthetic data only,
//! section 5; its network meets real sensors untrained, section 6.2).
//!
//! - **Targets** ([`geometric_targets`]): a pixel whose optical flow the pair's robust
//!   camera motion explains within the flow's own error (its forward-backward round
//!   trip and the pair's noise floor, [`crate::refine::explained`]) and that the
//!   pipeline's output calls rigid is rigid (a slow mover's flow can be within its
//!   error too, and the output's calibrated decision is what keeps it moving); a pixel
//!   whose flow is consistent forward and backward and misses the motion's by far more
//!   ([`TargetConfig::moving_factor`] times the rigid bound, and at least
//!   [`TargetConfig::min_moving_px`]) is moving; every other pixel sets no target
//!   ([`IGNORE_LABEL`]). Frame t+1's targets use the backward flow and the inverse
//!   motion, so both directions of a pair train. The pose target is the motion itself.
//! - **Fine-tuning** ([`adapt_with`]): from the base model, Adam with a cosine decay,
//!   each batch part real pairs (drawn at random, either direction) and part synthetic
//!   pairs of the shipped recipe's generator with exact targets, so what the network
//!   knows of movers on its own domain stays while it learns the real camera's static
//!   scenes. Deterministic from the seed, resumable from its checkpoints.

use std::path::Path;

use candle_core::Device;
use rand::RngExt;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::augment;
use super::checkpoint::TrainState;
use super::config::{LrSchedule, TrainConfig};
use super::examples::{make_example, Example, IGNORE_LABEL};
use super::validate::{evaluate, validation_set, ValidationReport};
use super::{
    check_config, checkpoint_if_due, network_on, optimiser_for, optimiser_step, Slot, TrainEvent,
    TrainOptions,
};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{DepthImage, FlowField, Mask, RgbdFrame};
use crate::motion;
use crate::refine::explained::{flow_uncertainty, motion_residuals_px, ExplainConfig};
use crate::rtn::encode::encode_frame;
use crate::rtn::euler::vector_from_pose;
use crate::rtn::model::RtnModel;
use crate::rtn::{RtnConfig, RtnError};

/// How the geometry labels a real pair's pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetConfig {
    /// The calibrated test (k σ, noise floor, usable round trip).
    pub explain: ExplainConfig,
    /// A pixel is moving when its residual is beyond this many times the rigid bound
    /// (`k σ`); between the two it sets no target.
    pub moving_factor: f32,
    /// ... and beyond this many pixels.
    pub min_moving_px: f32,
    /// A network pixel takes a target only when at least this fraction of the image
    /// pixels it covers have one.
    pub min_labelled_fraction: f32,
}

impl Default for TargetConfig {
    fn default() -> Self {
        Self {
            explain: ExplainConfig::default(),
            moving_factor: 3.0,
            min_moving_px: 2.0,
            min_labelled_fraction: 0.25,
        }
    }
}

/// Rigid (1), moving (0) or no target ([`IGNORE_LABEL`]) for each pixel of the frame
/// whose depth is `depth_m`, from its flow to the other frame (`flow`, and `flow_back`
/// from there), the pair's camera motion `cam_other_from_cam` and the pixels the output
/// calls rigid (`output_rigid`, ≥ 128): only those can be rigid, and they measure the
/// motion's own fit, as the output's calibrated decision does.
pub fn geometric_targets(
    intrinsics: &Intrinsics,
    depth_m: &DepthImage,
    flow: &FlowField,
    flow_back: &FlowField,
    cam_other_from_cam: &Se3,
    output_rigid: &Mask,
    cfg: &TargetConfig,
) -> Result<Vec<u8>, RtnError> {
    let ego = motion::ego_motion_flow(intrinsics, depth_m, cam_other_from_cam)
        .map_err(|e| RtnError::InvalidInput(format!("geometric targets: {e}")))?;
    let base = flow_uncertainty(flow, flow_back, &cfg.explain);
    let uncertainty = match base.model_floor_px(flow, &ego, Some(output_rigid)) {
        Some(floor) => base.with_floor_at_least(floor),
        None => base,
    };
    let residuals = motion_residuals_px(
        intrinsics,
        depth_m,
        flow,
        &ego,
        cam_other_from_cam,
        cfg.explain.nearest_depth_m,
    );
    let k = uncertainty.k_sigma;
    let consistent = uncertainty.consistency_threshold_px;
    Ok(residuals
        .data
        .iter()
        .enumerate()
        .map(|(i, &r)| {
            let sigma = uncertainty.sigma_px(i);
            if !(sigma.is_finite() && r.is_finite()) {
                return IGNORE_LABEL;
            }
            let bound = k * sigma;
            if r <= bound {
                if output_rigid.data.get(i).is_some_and(|&v| v >= 128) {
                    1
                } else {
                    IGNORE_LABEL
                }
            } else if r >= cfg.moving_factor * bound
                && r >= cfg.min_moving_px
                && uncertainty.round_trip_px.data[i] <= consistent
            {
                0
            } else {
                IGNORE_LABEL
            }
        })
        .collect())
}

/// `labels` of a `w0 × h0` image at the network's `w × h`: the majority of the
/// labelled pixels each network pixel covers, [`IGNORE_LABEL`] where fewer than
/// `min_labelled_fraction` of them are labelled or the classes tie.
pub fn labels_at_network_size(
    labels: &[u8],
    (w0, h0): (usize, usize),
    (w, h): (usize, usize),
    min_labelled_fraction: f32,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let (y0, y1) = (y * h0 / h, ((y + 1) * h0 / h).max(y * h0 / h + 1).min(h0));
        for x in 0..w {
            let (x0, x1) = (x * w0 / w, ((x + 1) * w0 / w).max(x * w0 / w + 1).min(w0));
            let (mut rigid, mut moving, mut n) = (0usize, 0usize, 0usize);
            for sy in y0..y1 {
                for sx in x0..x1 {
                    n += 1;
                    match labels.get(sy * w0 + sx) {
                        Some(1) => rigid += 1,
                        Some(0) => moving += 1,
                        _ => {}
                    }
                }
            }
            let labelled = rigid + moving;
            out.push(
                if n == 0 || (labelled as f32) < min_labelled_fraction * n as f32 || rigid == moving
                {
                    IGNORE_LABEL
                } else {
                    u8::from(rigid > moving)
                },
            );
        }
    }
    out
}

/// A real pair as the pipeline saw it: both frames, both flows, the final camera
/// motion and the output mask of frame t.
pub struct RealPair<'a> {
    /// Frame t.
    pub frame0: &'a RgbdFrame,
    /// Frame t+1.
    pub frame1: &'a RgbdFrame,
    /// Flow t → t+1.
    pub forward_flow: &'a FlowField,
    /// Flow t+1 → t.
    pub backward_flow: &'a FlowField,
    /// The pair's camera motion (the pose stage's result).
    pub cam1_from_cam0: Se3,
    /// The output's rigidity of frame t (255 rigid).
    pub rigidity0: &'a Mask,
}

/// Frame t's mask seen from frame t+1: each pixel of t+1 takes the value of the frame-t
/// pixel its backward flow lands on (nearest), 0 where the flow is unknown or leaves
/// the image.
fn carried_back(mask0: &Mask, backward_flow: &FlowField) -> Mask {
    let (w, h) = (backward_flow.width, backward_flow.height);
    let mut out = Mask::filled(w, h, 0);
    for y in 0..h {
        for x in 0..w {
            let [u, v] = backward_flow.data[y * w + x];
            let (tx, ty) = ((x as f32 + u).round(), (y as f32 + v).round());
            if tx.is_finite() && ty.is_finite() && tx >= 0.0 && ty >= 0.0 {
                let (tx, ty) = (tx as usize, ty as usize);
                if tx < mask0.width && ty < mask0.height {
                    out.data[y * w + x] = mask0.data[ty * mask0.width + tx];
                }
            }
        }
    }
    out
}

/// How many network pixels of an example are rigid, moving and without a target.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TargetCounts {
    /// Rigid targets.
    pub rigid: usize,
    /// Moving targets.
    pub moving: usize,
    /// Pixels without a target.
    pub ignored: usize,
}

impl TargetCounts {
    fn add(&mut self, labels: &[u8]) {
        for &v in labels {
            match v {
                1 => self.rigid += 1,
                0 => self.moving += 1,
                _ => self.ignored += 1,
            }
        }
    }

    /// Sum of two counts.
    pub fn plus(self, other: TargetCounts) -> TargetCounts {
        TargetCounts {
            rigid: self.rigid + other.rigid,
            moving: self.moving + other.moving,
            ignored: self.ignored + other.ignored,
        }
    }
}

/// A training example of a real pair (targets from the geometry), at the network size
/// of `rtn`, and what its targets hold.
pub(crate) fn real_example(
    rtn: &RtnConfig,
    pair: &RealPair,
    cfg: &TargetConfig,
) -> Result<(Example, TargetCounts), RtnError> {
    let (f0, f1) = (pair.frame0, pair.frame1);
    let (w, h) = (rtn.input_width, rtn.input_height);
    let size0 = (f0.depth_m.width, f0.depth_m.height);
    let size1 = (f1.depth_m.width, f1.depth_m.height);
    let cam0_from_cam1 = pair.cam1_from_cam0.inverse();
    let t0 = geometric_targets(
        &f0.intrinsics,
        &f0.depth_m,
        pair.forward_flow,
        pair.backward_flow,
        &pair.cam1_from_cam0,
        pair.rigidity0,
        cfg,
    )?;
    let rigidity1 = carried_back(pair.rigidity0, pair.backward_flow);
    let t1 = geometric_targets(
        &f1.intrinsics,
        &f1.depth_m,
        pair.backward_flow,
        pair.forward_flow,
        &cam0_from_cam1,
        &rigidity1,
        cfg,
    )?;
    let labels0 = labels_at_network_size(&t0, size0, (w, h), cfg.min_labelled_fraction);
    let labels1 = labels_at_network_size(&t1, size1, (w, h), cfg.min_labelled_fraction);
    let mut counts = TargetCounts::default();
    counts.add(&labels0);
    counts.add(&labels1);
    let example = Example {
        frame0: encode_frame(&f0.color, &f0.depth_m, &f0.intrinsics, w, h)?,
        frame1: encode_frame(&f1.color, &f1.depth_m, &f1.intrinsics, w, h)?,
        cam1_from_cam0: pair.cam1_from_cam0,
        pose_forward: vector_from_pose(&pair.cam1_from_cam0),
        pose_backward: vector_from_pose(&cam0_from_cam1),
        labels0,
        labels1,
    };
    Ok((example, counts))
}

/// A fingerprint of real examples (their inputs and targets), so a resumed run can tell
/// that it adapts on the same data.
pub(crate) fn fingerprint(examples: &[Example]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for e in examples {
        for f in [&e.frame0, &e.frame1] {
            for v in &f.data {
                eat(&v.to_le_bytes());
            }
        }
        for v in e.pose_forward {
            eat(&v.to_le_bytes());
        }
        eat(&e.labels0);
        eat(&e.labels1);
    }
    h
}

/// Everything that determines an adaptation run besides the base model and the real
/// examples.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptConfig {
    /// The synthetic half: the recipe's generator, network shape, loss weights and
    /// identical views; its `steps`, `lr`, `batch`, `seed` and `pairs` are the run's.
    pub synth: TrainConfig,
    /// Real pairs per batch (the rest synthetic).
    pub real_per_batch: usize,
}

impl AdaptConfig {
    /// The default run for a network of shape `rtn`: 300 steps of 8 pairs (2 real),
    /// lr 2e-4 decaying to 5 %, 600 synthetic pairs of the shipped recipe.
    pub fn for_network(rtn: RtnConfig) -> Self {
        Self {
            synth: TrainConfig {
                rtn,
                steps: 300,
                batch: 8,
                lr: 2e-4,
                seed: 0,
                pairs: 600,
                ..TrainConfig::shipped()
            },
            real_per_batch: 2,
        }
    }
}

/// Fine-tunes `base` on `real` examples mixed with the synthetic pairs of `cfg` (see
/// the module comment); `resume` continues a run of the same configuration from its
/// checkpoint. Validation, when `opts` asks for it, runs on the shipped recipe's
/// synthetic validation set before the first step and after the last, to show what the
/// adaptation costs on the network's own domain. The result is on the CPU.
pub(crate) fn adapt_with(
    base: &RtnModel,
    real: &[Example],
    cfg: &AdaptConfig,
    opts: &TrainOptions,
    resume: Option<TrainState>,
    mut observe: impl FnMut(TrainEvent<'_>),
) -> Result<RtnModel, RtnError> {
    let synth = &cfg.synth;
    check_config(synth)?;
    if real.is_empty() {
        return Err(RtnError::InvalidConfig(
            "no real pair to adapt on".to_string(),
        ));
    }
    if cfg.real_per_batch == 0 || cfg.real_per_batch > synth.batch {
        return Err(RtnError::InvalidConfig(format!(
            "real pairs per batch {} must be within 1..={}",
            cfg.real_per_batch, synth.batch
        )));
    }
    if *base.config() != synth.rtn {
        return Err(RtnError::InvalidConfig(
            "the base model's shape differs from the run's".to_string(),
        ));
    }
    if let Some(state) = &resume {
        if state.config.with_steps(0) != synth.with_steps(0) || synth.steps < state.step {
            return Err(RtnError::InvalidConfig(
                "the checkpoint is of another adaptation run (only --steps may grow on --resume)"
                    .into(),
            ));
        }
    }
    // Synthetic examples first, real ones after: one index space for the batch loss.
    let mut examples: Vec<Example> = (0..synth.pairs)
        .into_par_iter()
        .map(|i| make_example(synth, i))
        .collect::<Result<_, _>>()?;
    let first_real = examples.len();
    examples.extend(real.iter().cloned());
    // The shipped recipe's validation set, whatever this run's seed: figures comparable
    // with the model card's.
    let recipe = TrainConfig {
        rtn: synth.rtn,
        ..TrainConfig::shipped()
    };
    let validation = validation_set(&recipe, opts.validation_pairs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(synth.seed ^ 0xada9_7000_0000);
    let (net, mut schedule, first_step, mut ema_loss) = match &resume {
        None => (
            network_on(synth.rtn, &base.network().tensors()?, &opts.device)?,
            LrSchedule::fresh(synth),
            0,
            None,
        ),
        Some(state) => {
            rng.set_word_pos(state.order_rng_word_pos);
            (
                network_on(synth.rtn, &state.network, &opts.device)?,
                state.schedule,
                state.step,
                state.ema_loss,
            )
        }
    };
    let mut opt = optimiser_for(&net, synth, opts, resume.as_ref(), &mut schedule)?;
    drop(resume);
    if !validation.is_empty() && first_step == 0 {
        let report: ValidationReport = evaluate(&net, &validation, 0)?;
        observe(TrainEvent::Validated(&report));
    }
    observe(TrainEvent::Started {
        first_step,
        total_steps: synth.steps,
        batch: synth.batch,
    });
    let real_count = examples.len() - first_real;
    for step in first_step..synth.steps {
        let batch: Vec<Slot> = (0..synth.batch)
            .map(|slot| {
                let is_real = slot < cfg.real_per_batch;
                let index = if is_real {
                    first_real + rng.random_range(0..real_count)
                } else {
                    rng.random_range(0..first_real.max(1))
                        .min(examples.len() - 1)
                };
                Slot {
                    index,
                    backward: rng.random_bool(synth.backward_probability),
                    identical: !is_real
                        && augment::is_identical_view(
                            synth.seed,
                            step,
                            slot,
                            synth.identical_view_fraction,
                        ),
                }
            })
            .collect();
        let at = (step, schedule.lr_at(step));
        optimiser_step(
            &net,
            synth,
            &examples,
            &batch,
            &mut opt,
            at,
            &mut ema_loss,
            &mut observe,
        )?;
        let done = step + 1;
        let last = done == synth.steps;
        if last && !validation.is_empty() {
            let report = evaluate(&net, &validation, done)?;
            observe(TrainEvent::Validated(&report));
        }
        checkpoint_if_due(opts, done, last, &mut observe, || {
            Ok(TrainState {
                config: synth.clone(),
                step: done,
                network: net.tensors()?,
                adam: opt.state()?,
                schedule,
                order_rng_word_pos: rng.get_word_pos(),
                order_remaining: Vec::new(),
                ema_loss,
            })
        })?;
    }
    RtnModel::new(net.to_device(&Device::Cpu)?)
}

/// The sidecar of an adaptation's checkpoint folder: what a resumed run must match
/// (the real data and every setting but the total steps, which may grow).
pub fn sidecar_text(cfg: &AdaptConfig, real_fingerprint: u64, real_pairs: usize) -> String {
    let s = &cfg.synth;
    format!(
        "{{\"real_pairs\": {real_pairs}, \"real_fingerprint\": \"{real_fingerprint:016x}\", \"real_per_batch\": {}, \"batch\": {}, \"lr\": {:e}, \"seed\": {}, \"synth_pairs\": {}}}\n",
        cfg.real_per_batch, s.batch, s.lr, s.seed, s.pairs
    )
}

/// Path of the sidecar in a checkpoint folder.
pub fn sidecar_path(dir: &Path) -> std::path::PathBuf {
    dir.join("adapt.json")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    fn k() -> Intrinsics {
        Intrinsics::new(100.0, 100.0, 31.5, 23.5)
    }

    #[test]
    fn explained_pixels_are_rigid_far_consistent_ones_moving_the_rest_unlabelled() {
        // Proves the three classes: a static plane's flow under the true motion (plus
        // 0.05 px of noise) is rigid; a consistent block moving 6 px on its own is
        // moving; a block whose backward flow disagrees (an occlusion), a pixel with an
        // unknown flow and an explained pixel the output calls moving set no target.
        let (w, h) = (64, 48);
        let depth = Plane::filled(w, h, 2.0f32);
        let motion = Se3::from_parts(
            nalgebra::Translation3::new(0.02, 0.0, 0.0),
            nalgebra::UnitQuaternion::identity(),
        );
        let ego = motion::ego_motion_flow(&k(), &depth, &motion).unwrap();
        let mut fwd = ego.clone();
        for (i, f) in fwd.data.iter_mut().enumerate() {
            f[0] += if i % 2 == 0 { 0.05 } else { -0.05 };
        }
        // Moving block: rows 5-14, columns 5-14, +6 px in x; consistent backward.
        for y in 5..15 {
            for x in 5..15 {
                fwd.data[y * w + x][0] += 6.0;
            }
        }
        // An inconsistent block: rows 30-39, columns 40-49, +6 px forward only.
        for y in 30..40 {
            for x in 40..50 {
                fwd.data[y * w + x][0] += 6.0;
            }
        }
        fwd.data[20 * w + 20] = [f32::NAN, f32::NAN];
        // The backward flow: the negation of the forward one, sampled where it lands
        // (a constant shift here, so the target pixel's flow is the same).
        // The mover is in front: its backward flow is written last.
        let mut bwd = Plane::filled(w, h, [0.0f32, 0.0]);
        let in_mover = |x: usize, y: usize| (5..15).contains(&x) && (5..15).contains(&y);
        for mover_pass in [false, true] {
            for y in 0..h {
                for x in 0..w {
                    let s = fwd.data[y * w + x];
                    let tx = (x as f32 + s[0]).round() as isize;
                    if in_mover(x, y) == mover_pass
                        && s[0].is_finite()
                        && (0..w as isize).contains(&tx)
                    {
                        bwd.data[y * w + tx as usize] = [-s[0], -s[1]];
                    }
                }
            }
        }
        for y in 30..40 {
            for x in 40..56 {
                bwd.data[y * w + x] = [-ego.data[y * w + x][0], 0.0];
            }
        }
        let mut output = Mask::filled(w, h, 255);
        // The output calls a static corner moving: no target there.
        for y in 40..48 {
            for x in 0..8 {
                output.data[y * w + x] = 0;
            }
        }
        let labels = geometric_targets(
            &k(),
            &depth,
            &fwd,
            &bwd,
            &motion,
            &output,
            &TargetConfig::default(),
        )
        .unwrap();
        let at = |x: usize, y: usize| labels[y * w + x];
        assert_eq!(at(40, 10), 1, "static pixel");
        assert_eq!(at(9, 9), 0, "consistent mover");
        assert_eq!(at(44, 34), IGNORE_LABEL, "inconsistent flow");
        assert_eq!(at(20, 20), IGNORE_LABEL, "no flow");
        assert_eq!(
            at(3, 44),
            IGNORE_LABEL,
            "explained but called moving by the output"
        );
        let rigid = labels.iter().filter(|&&v| v == 1).count();
        assert!(rigid as f64 > 0.7 * (w * h) as f64, "{rigid} rigid");
    }

    #[test]
    fn network_size_labels_take_the_labelled_majority() {
        // Proves the downsampling: a 4×4 image to 2×2 takes each block's majority of
        // labelled pixels, and a block mostly without targets (or tied) sets none.
        let i = IGNORE_LABEL;
        #[rustfmt::skip]
        let labels = vec![
            1, 1, 0, 0,
            1, 0, 0, 0,
            i, i, 1, 0,
            i, 1, 0, 1,
        ];
        let out = labels_at_network_size(&labels, (4, 4), (2, 2), 0.5);
        assert_eq!(out, vec![1, 0, i, i]);
        let lenient = labels_at_network_size(&labels, (4, 4), (2, 2), 0.25);
        assert_eq!(lenient[2], 1);
    }
}
