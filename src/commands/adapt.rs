//! `rigidflow adapt LOG... -o MODEL.safetensors`: fine-tunes the RTN on a user's own
//! unlabelled real logs (see `rtn::train::adapt`): each pair goes through the default
//! `process` stages once (flow, the base model, the pose stage), the geometry labels
//! its pixels, and the network is fine-tuned on those pairs mixed with the shipped
//! recipe's synthetic ones, with checkpoints and a progress bar.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::app::model::load_model;
use crate::app::set_threads;
use crate::app::stages::{flow_stage, pose_stage, rigidity_stage};
use crate::cli::{default_pipeline_args, AdaptArgs};
use crate::frame::RgbdFrame;
use crate::log::discovery::scan_input;
use crate::log::rgbd::RgbdReader;
use crate::log::{LogError, LogReader};
use crate::rtn::train::adapt::{
    adapt_with, fingerprint, real_example, sidecar_path, sidecar_text, AdaptConfig, RealPair,
    TargetConfig, TargetCounts,
};
use crate::rtn::train::checkpoint::checkpoints_in;
use crate::rtn::train::examples::Example;
use crate::rtn::train::{load_checkpoint, TrainEvent, TrainOptions};

/// The checkpoint folder: `--checkpoint-dir`, else the output with extension `.ckpt`.
fn checkpoint_dir(args: &AdaptArgs) -> PathBuf {
    args.checkpoint_dir
        .clone()
        .unwrap_or_else(|| args.output.with_extension("ckpt"))
}

/// The real examples of every log, at most `args.max_pairs` spread evenly, what their
/// targets hold, and whether every log was read whole (false: data loss).
fn real_examples(
    args: &AdaptArgs,
    rtn: &crate::rtn::RtnConfig,
) -> anyhow::Result<(Vec<Example>, TargetCounts, bool)> {
    let options = args.stream.options(args.intrinsics.get());
    // Count first, so the pairs taken spread over every log.
    let mut opened = Vec::new();
    let mut total_pairs = 0usize;
    for path in &args.logs {
        let reader = LogReader::open(path)?;
        let scan = scan_input(&reader, &options, |_| {})
            .with_context(|| format!("scanning {}", path.display()))?;
        let streams = scan
            .rgbd_streams(path, &options)
            .with_context(|| format!("{}: no RGB-D stream to adapt on", path.display()))?;
        let pairs = streams.pairs.len().saturating_sub(1);
        total_pairs += pairs;
        opened.push((path.clone(), reader, scan.damage.is_some(), streams));
    }
    anyhow::ensure!(
        total_pairs > 0,
        "the logs hold no pair of consecutive RGB-D frames"
    );
    let stride = total_pairs.div_ceil(args.max_pairs.max(1)).max(1);
    let taken = total_pairs.div_ceil(stride);
    let pipeline = default_pipeline_args(args.model.clone());
    let bar = super::progress_bar(taken as u64, "labelling pairs");
    let cfg = TargetConfig::default();
    let (mut examples, mut counts, mut complete) = (Vec::new(), TargetCounts::default(), true);
    let mut global = 0usize;
    for (path, reader, damaged, streams) in &opened {
        complete &= !damaged;
        let mut flow = flow_stage(&pipeline, None)?;
        let mut rigidity = rigidity_stage(&pipeline, None)?;
        let mut pose = pose_stage(&pipeline);
        let mut previous: Option<RgbdFrame> = None;
        for item in RgbdReader::new(reader, streams)? {
            let frame = match item {
                Ok(f) => f,
                Err(e @ LogError::Damaged { .. }) => {
                    bar.suspend(|| eprintln!("rigidflow: data loss in {}: {e}", path.display()));
                    complete = false;
                    previous = None;
                    continue;
                }
                Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
            };
            let Some(f0) = previous.replace(frame.clone()) else {
                continue;
            };
            if f0.stamp_ns == frame.stamp_ns {
                continue;
            }
            let index = global;
            global += 1;
            if !index.is_multiple_of(stride) {
                continue;
            }
            let context = || format!("{}: pair at stamp {}", path.display(), f0.stamp_ns);
            let flows = flow.process(&f0, &frame).with_context(context)?;
            let masks = rigidity.process(&f0, &frame).with_context(context)?;
            let forward = flows.forward.clone();
            let backward = flows.backward.clone();
            let result = pose
                .process(&f0, &frame, flows, &masks)
                .with_context(context)?
                .result;
            let pair = RealPair {
                frame0: &f0,
                frame1: &frame,
                forward_flow: &forward,
                backward_flow: &backward,
                cam1_from_cam0: result.cam1_from_cam0,
                rigidity0: &result.rigidity,
            };
            let (example, c) = real_example(rtn, &pair, &cfg).with_context(context)?;
            if let Some(dir) = &args.targets_png {
                let name = format!("targets-{:05}.png", examples.len());
                write_targets_png(&dir.join(name), &f0, &example.labels0, rtn)?;
            }
            counts = counts.plus(c);
            examples.push(example);
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    Ok((examples, counts, complete))
}

/// Frame t's colour at the network size with its targets over it: static green,
/// moving red, no target darkened.
fn write_targets_png(
    path: &Path,
    frame: &RgbdFrame,
    labels: &[u8],
    rtn: &crate::rtn::RtnConfig,
) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let (w, h) = (rtn.input_width, rtn.input_height);
    let (w0, h0) = (frame.color.width, frame.color.height);
    let mut img = crate::frame::ColorImage::filled(w, h, [0, 0, 0]);
    for y in 0..h {
        for x in 0..w {
            let src = frame.color.data[(y * h0 / h) * w0 + x * w0 / w];
            let grey = (u16::from(src[0]) + u16::from(src[1]) + u16::from(src[2])) / 3;
            let g = grey as u8;
            img.data[y * w + x] = match labels.get(y * w + x) {
                Some(1) => [g / 2, 128 + g / 2, g / 2],
                Some(0) => [128 + g / 2, g / 2, g / 2],
                _ => [g / 4, g / 4, g / 4],
            };
        }
    }
    super::synth::write_png(path, &img)
}

fn percent(part: usize, whole: usize) -> f64 {
    100.0 * part as f64 / whole.max(1) as f64
}

/// Runs `adapt`.
pub fn run(args: &AdaptArgs) -> anyhow::Result<Outcome> {
    set_threads(None)?;
    let started = Instant::now();
    let base = load_model(args.model.as_deref())?;
    let rtn = *base.config();
    let mut cfg = AdaptConfig::for_network(rtn);
    cfg.synth.steps = args.steps;
    cfg.synth.batch = args.batch;
    cfg.synth.lr = args.lr;
    cfg.synth.seed = args.seed;
    cfg.synth.pairs = args.synth_pairs;
    cfg.real_per_batch = args.real_per_batch;
    anyhow::ensure!(
        (1..=args.batch).contains(&args.real_per_batch),
        "--real-per-batch {} must be within 1..=--batch ({})",
        args.real_per_batch,
        args.batch
    );
    let dir = checkpoint_dir(args);
    let existing = if dir.is_dir() {
        checkpoints_in(&dir)?
    } else {
        Vec::new()
    };
    if !args.resume && !existing.is_empty() {
        anyhow::bail!(
            "{} holds the checkpoints of an earlier run: pass --resume to continue it, or choose another --checkpoint-dir",
            dir.display()
        );
    }

    let (real, counts, complete) = real_examples(args, &rtn)?;
    let labelled = counts.rigid + counts.moving + counts.ignored;
    eprintln!(
        "rigidflow: {} real pairs labelled by the geometry: {:.1} % rigid, {:.1} % moving, {:.1} % without a target (network pixels, both frames)",
        real.len(),
        percent(counts.rigid, labelled),
        percent(counts.moving, labelled),
        percent(counts.ignored, labelled)
    );
    let sidecar = sidecar_text(&cfg, fingerprint(&real), real.len());
    let resume = if args.resume {
        let Some((_, newest)) = existing.iter().max_by_key(|(step, _)| *step) else {
            anyhow::bail!("--resume: {} holds no checkpoint", dir.display());
        };
        let recorded = std::fs::read_to_string(sidecar_path(&dir))
            .with_context(|| format!("--resume: reading {}", sidecar_path(&dir).display()))?;
        anyhow::ensure!(
            recorded == sidecar,
            "--resume: the checkpoints in {} were made from other logs or settings ({} records {}, this run is {})",
            dir.display(),
            sidecar_path(&dir).display(),
            recorded.trim(),
            sidecar.trim()
        );
        let state = load_checkpoint(newest)
            .with_context(|| format!("reading checkpoint {}", newest.display()))?;
        eprintln!(
            "rigidflow: resuming at step {} of {}",
            state.step, args.steps
        );
        Some(state)
    } else {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(sidecar_path(&dir), &sidecar)
            .with_context(|| format!("writing {}", sidecar_path(&dir).display()))?;
        None
    };
    let opts = TrainOptions {
        device: args.device.open().context("--device")?,
        checkpoint_dir: Some(dir.clone()),
        checkpoint_every: args.checkpoint_every,
        keep_checkpoints: args.keep_checkpoints,
        validate_every: 0,
        validation_pairs: args.validation_pairs,
        restart_lr: None,
    };
    let bar = super::progress_bar(args.steps as u64, "adapting");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} adapting [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(format!("rendering {} synthetic pairs", args.synth_pairs));
    bar.enable_steady_tick(std::time::Duration::from_millis(250));
    let mut ema: Option<f32> = None;
    let model = adapt_with(&base, &real, &cfg, &opts, resume, |event| match event {
        TrainEvent::Started { first_step, .. } => bar.set_position(first_step as u64),
        TrainEvent::Step { step, loss, lr } => {
            let e = ema.map_or(loss, |e| 0.98 * e + 0.02 * loss);
            ema = Some(e);
            bar.set_position(step as u64 + 1);
            bar.set_message(format!("loss {e:.3} (ema) · lr {lr:.1e}"));
        }
        TrainEvent::Validated(report) => {
            let when = if report.step == 0 { "before" } else { "after" };
            bar.suspend(|| eprintln!("synthetic validation {when}: {}", report.figures()));
        }
        TrainEvent::Checkpointed(path) => {
            bar.suspend(|| eprintln!("checkpoint {}", path.display()));
        }
    })
    .context("adapting the RTN")?;
    bar.finish_and_clear();
    if let Some(parent) = args.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    save_complete(&model, &args.output)?;
    println!(
        "wrote {} ({} steps on {} real + {} synthetic pairs in {:.0} s; checkpoints in {})",
        args.output.display(),
        args.steps,
        real.len(),
        args.synth_pairs,
        started.elapsed().as_secs_f64(),
        dir.display()
    );
    Ok(if complete {
        Outcome::Complete
    } else {
        Outcome::DataLoss
    })
}

/// Writes the model under a temporary name and renames it, so an interrupted write
/// never leaves a file that looks like a model.
fn save_complete(model: &crate::rtn::RtnModel, output: &Path) -> anyhow::Result<()> {
    let partial = output.with_extension("safetensors.partial");
    model
        .save(&partial)
        .with_context(|| format!("writing {}", partial.display()))?;
    std::fs::rename(&partial, output)
        .with_context(|| format!("renaming {} to {}", partial.display(), output.display()))
}
