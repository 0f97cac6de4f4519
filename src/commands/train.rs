//! `rigidflow train`: trains the Rigidity-Transform Network (paper section 4.1) on
//! synthetic pairs that `synth` renders in memory, and writes the model as safetensors.

use anyhow::Context;

use super::Outcome;
use crate::cli::TrainArgs;
use crate::rtn::{train, RtnConfig, TrainConfig};

/// Runs `train`.
pub fn run(args: &TrainArgs) -> anyhow::Result<Outcome> {
    let cfg = TrainConfig {
        rtn: RtnConfig {
            width_multiplier: args.width_multiplier,
            input_width: args.input_width,
            input_height: args.input_height,
        },
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        pairs: args.pairs,
        ..TrainConfig::default()
    };
    cfg.rtn.validate().context("network shape")?;
    if let Some(dir) = args.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let bar = super::progress_bar(args.steps as u64, "training");
    let started = std::time::Instant::now();
    let model = train(&cfg, |step, loss| {
        bar.set_position(step as u64);
        bar.set_message(format!("loss {loss:.4}"));
    })
    .context("training the RTN")?;
    bar.finish_and_clear();
    model
        .save(&args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    println!(
        "wrote {} ({} steps of {} pairs in {:.0} s)",
        args.output.display(),
        args.steps,
        args.batch,
        started.elapsed().as_secs_f64()
    );
    Ok(Outcome::Complete)
}
