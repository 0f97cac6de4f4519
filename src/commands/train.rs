//! `rigidflow train`: trains the Rigidity-Transform Network (paper section 4.1) on
//! synthetic pairs that `synth` renders in memory, with the paper's augmentation,
//! periodic validation, resumable checkpoints and a device choice, and writes the model
//! as safetensors.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::cli::TrainArgs;
use crate::rtn::train::validate::{evaluate, validation_set};
use crate::rtn::train::{
    load_checkpoint, train_with, TrainConfig, TrainEvent, TrainOptions, ValidationReport,
};
use crate::rtn::{RtnConfig, RtnModel};

/// The checkpoint folder: `--checkpoint-dir`, else the output with extension `.ckpt`.
fn checkpoint_dir(args: &TrainArgs) -> PathBuf {
    args.checkpoint_dir
        .clone()
        .unwrap_or_else(|| args.output.with_extension("ckpt"))
}

/// Appends a validation report to `dir/validation.csv` (header when new). A log begun by
/// an older rigidflow, whose header has fewer columns, gets rows of its own columns (new
/// columns are only ever appended), so that it stays one table.
fn append_validation(dir: &Path, report: &ValidationReport) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("validation.csv");
    let columns = match std::fs::read_to_string(&path) {
        Ok(text) => text.lines().next().map(|h| h.split(',').count()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    if columns.is_none() {
        writeln!(f, "{}", ValidationReport::CSV_HEADER)?;
    }
    let row = report.csv_row();
    let row = match columns {
        Some(n) => row.split(',').take(n).collect::<Vec<_>>().join(","),
        None => row,
    };
    writeln!(f, "{row}").with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The configuration of a fresh run from the command line (the defaults give
/// [`TrainConfig::shipped`]).
fn fresh_config(args: &TrainArgs) -> TrainConfig {
    TrainConfig {
        rtn: RtnConfig {
            width_multiplier: args.width_multiplier,
            input_width: args.input_width,
            input_height: args.input_height,
        },
        steps: args.steps.unwrap_or(TrainConfig::default().steps),
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        pairs: args.pairs,
        static_camera_fraction: args.static_camera_fraction,
        frame_intervals: args.frame_intervals.clone(),
        identical_view_fraction: args.identical_view_fraction,
        realism_probability: args.realism_probability,
        realism_traits: crate::cli::realism_of(&args.realism_traits),
        ..TrainConfig::default()
    }
}

/// `train --validate MODEL`: the validation report of a model, no training.
fn validate_model(args: &TrainArgs, path: &Path) -> anyhow::Result<Outcome> {
    anyhow::ensure!(
        args.validation_pairs > 0,
        "--validate needs --validation-pairs of at least 1"
    );
    let model = RtnModel::load(path).with_context(|| format!("loading {}", path.display()))?;
    let cfg = TrainConfig {
        rtn: *model.config(),
        ..fresh_config(args)
    };
    eprintln!(
        "rendering {} validation pairs at {} x {}",
        args.validation_pairs, cfg.rtn.input_width, cfg.rtn.input_height
    );
    let set = validation_set(&cfg, args.validation_pairs).context("the validation set")?;
    let report = evaluate(model.network(), &set, 0).context("validating")?;
    println!("{}: {}", path.display(), report.figures());
    Ok(Outcome::Complete)
}

/// Runs `train`.
pub fn run(args: &TrainArgs) -> anyhow::Result<Outcome> {
    if let Some(path) = &args.validate {
        return validate_model(args, path);
    }
    let resume = match &args.resume {
        Some(path) => Some(
            load_checkpoint(path)
                .with_context(|| format!("reading checkpoint {}", path.display()))?,
        ),
        None => None,
    };
    let cfg = match &resume {
        Some(state) => state
            .config
            .with_steps(args.steps.unwrap_or(state.config.steps)),
        None => fresh_config(args),
    };
    cfg.rtn.validate().context("network shape")?;
    let device = args.device.open().context("--device")?;
    let dir = checkpoint_dir(args);
    let opts = TrainOptions {
        device,
        checkpoint_dir: Some(dir.clone()),
        checkpoint_every: args.checkpoint_every,
        keep_checkpoints: args.keep_checkpoints,
        validate_every: args.validate_every,
        validation_pairs: args.validation_pairs,
        restart_lr: args.restart_lr,
    };
    if let Some(parent) = args.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    if let Some(state) = &resume {
        eprintln!(
            "resuming at step {} of {} from {} (settings of the checkpoint)",
            state.step,
            cfg.steps,
            args.resume.as_deref().unwrap_or(Path::new("")).display()
        );
    }

    let bar = super::progress_bar(cfg.steps as u64, "training");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} training [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(format!(
        "rendering {} training + {} validation pairs",
        cfg.pairs, args.validation_pairs
    ));
    bar.enable_steady_tick(std::time::Duration::from_millis(250));
    let started = Instant::now();
    let mut clock = (Instant::now(), 0usize);
    let mut ema: Option<f32> = resume.as_ref().and_then(|s| s.ema_loss);
    let mut log_error: Option<anyhow::Error> = None;
    let model = train_with(&cfg, &opts, resume, |event| match event {
        TrainEvent::Started {
            first_step,
            total_steps,
            ..
        } => {
            bar.set_length(total_steps as u64);
            bar.set_position(first_step as u64);
            clock = (Instant::now(), first_step);
        }
        TrainEvent::Step { step, loss, lr } => {
            let e = ema.map_or(loss, |e| 0.98 * e + 0.02 * loss);
            ema = Some(e);
            let done = step + 1;
            let elapsed = clock.0.elapsed().as_secs_f64().max(1e-9);
            let steps_per_s = (done - clock.1) as f64 / elapsed;
            let eta_s = (cfg.steps - done) as f64 / steps_per_s.max(1e-9);
            bar.set_position(done as u64);
            bar.set_message(format!(
                "loss {e:.3} (ema; last {loss:.3}) · lr {lr:.1e} · {:.2} pairs/s · eta {}",
                steps_per_s * cfg.batch as f64,
                indicatif::HumanDuration(std::time::Duration::from_secs_f64(eta_s))
            ));
        }
        TrainEvent::Validated(report) => {
            bar.suspend(|| eprintln!("{}", report.summary()));
            if let Err(e) = append_validation(&dir, report) {
                log_error.get_or_insert(e);
            }
        }
        TrainEvent::Checkpointed(path) => {
            bar.suspend(|| eprintln!("checkpoint {}", path.display()));
        }
    })
    .context("training the RTN")?;
    bar.finish_and_clear();
    if let Some(e) = log_error {
        return Err(e.context("writing the validation log"));
    }
    model
        .save(&args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    println!(
        "wrote {} ({} steps of {} pairs in {:.0} s; checkpoints in {})",
        args.output.display(),
        cfg.steps,
        cfg.batch,
        started.elapsed().as_secs_f64(),
        dir.display()
    );
    Ok(Outcome::Complete)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};

    /// `TrainArgs` of `rigidflow ARGV…` (ARGV starts with `train`).
    fn parse(argv: Vec<&str>) -> TrainArgs {
        let argv = [vec!["rigidflow"], argv].concat();
        match Cli::parse_args(argv).unwrap().command {
            Some(Command::Train(a)) => a,
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn the_default_command_is_the_shipped_recipe() {
        // Proves that `rigidflow train` with no options trains models/rtn.safetensors's
        // configuration, so the model card's regeneration command is just that.
        let args = parse(vec!["train"]);
        assert_eq!(fresh_config(&args), TrainConfig::shipped());
    }

    fn args(out: &Path, extra: &[&str]) -> TrainArgs {
        let mut argv = vec![
            "train",
            "-o",
            out.to_str().unwrap(),
            "--batch",
            "2",
            "--pairs",
            "3",
            "--width-multiplier",
            "0.125",
            "--input-width",
            "32",
            "--input-height",
            "32",
            "--validation-pairs",
            "2",
        ];
        argv.extend_from_slice(extra);
        parse(argv)
    }

    #[test]
    fn train_writes_checkpoints_and_a_validation_log_and_resumes() {
        // Proves the command's wiring: checkpoints every step (2 kept), validation rows
        // per --validate-every and at the end, and --resume of the folder continuing to
        // a larger total (one more checkpoint, one more validation row).
        let dir = std::env::temp_dir().join(format!("rtn-cmd-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let out = dir.join("m.safetensors");
        let a = args(
            &out,
            &[
                "--steps",
                "3",
                "--checkpoint-every",
                "1",
                "--keep-checkpoints",
                "2",
                "--validate-every",
                "2",
            ],
        );
        run(&a).unwrap();
        let ckpt = dir.join("m.ckpt");
        let steps: Vec<usize> = crate::rtn::train::checkpoint::checkpoints_in(&ckpt)
            .unwrap()
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        assert_eq!(steps, vec![2, 3]);
        let log = std::fs::read_to_string(ckpt.join("validation.csv")).unwrap();
        let rows: Vec<&str> = log.lines().collect();
        assert_eq!(rows[0], ValidationReport::CSV_HEADER);
        assert_eq!(rows.len(), 3, "{log}"); // header, steps 2 and 3
        assert!(rows[2].starts_with("3,2,"));
        let b = args(&out, &["--resume", ckpt.to_str().unwrap(), "--steps", "4"]);
        run(&b).unwrap();
        let log = std::fs::read_to_string(ckpt.join("validation.csv")).unwrap();
        assert!(log.lines().last().unwrap().starts_with("4,2,"), "{log}");
        assert!(out.exists());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_log_with_an_older_header_keeps_its_columns() {
        // Proves that resuming a run whose validation.csv has the older, shorter header
        // appends rows of that header's width (the new columns come last), and that a
        // new log gets the full header and row.
        let dir = std::env::temp_dir().join(format!("rtn-csv-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        let report = ValidationReport {
            step: 7,
            pairs: 2,
            iou_moving: Some(0.5),
            iou_rigid: Some(0.75),
            mean_iou: Some(0.625),
            pooled_iou_moving: Some(0.6),
            pooled_iou_rigid: Some(0.8),
            pooled_mean_iou: Some(0.7),
            translation_cm: (1.0, 0.5),
            rotation_deg: (0.25, 0.125),
        };
        let old_header = ValidationReport::CSV_HEADER
            .split(',')
            .take(9)
            .collect::<Vec<_>>()
            .join(",");
        std::fs::write(dir.join("validation.csv"), format!("{old_header}\n")).unwrap();
        append_validation(&dir, &report).unwrap();
        let log = std::fs::read_to_string(dir.join("validation.csv")).unwrap();
        let rows: Vec<&str> = log.lines().collect();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].split(',').count(), 9, "{log}");
        assert!(rows[1].starts_with("7,2,0.500000,"));
        std::fs::remove_file(dir.join("validation.csv")).unwrap();
        append_validation(&dir, &report).unwrap();
        let log = std::fs::read_to_string(dir.join("validation.csv")).unwrap();
        let rows: Vec<&str> = log.lines().collect();
        assert_eq!(rows[0], ValidationReport::CSV_HEADER);
        assert!(rows[1].ends_with(",0.600000,0.800000,0.700000"), "{log}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn cuda_without_the_feature_is_a_clear_error() {
        // Proves `--device cuda` in a CPU-only build fails before any work with the
        // rebuild hint, and that a bad device name is a parse error.
        if candle_core::utils::cuda_is_available() {
            return;
        }
        let dir = std::env::temp_dir().join(format!("rtn-cmd-cuda-{}", std::process::id()));
        let a = args(&dir.join("m.safetensors"), &["--device", "cuda"]);
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(e.contains("--features cuda"), "{e}");
        assert!(!dir.exists());
        assert!(Cli::parse_args(["rigidflow", "train", "--device", "tpu"]).is_err());
    }
}
