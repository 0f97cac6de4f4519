//! `rigidflow import tum|sintel|redwood DIR -o OUT.mcap`.

use anyhow::Context;

use super::Outcome;
use crate::cli::{ImportArgs, ImportFormat};
use crate::import::{self, DepthEncoding};

/// Runs `import`.
pub fn run(args: &ImportArgs) -> anyhow::Result<Outcome> {
    let k = args.intrinsics.get();
    if let Some(k) = k {
        anyhow::ensure!(
            k.is_valid(),
            "--fx/--fy must be positive and all intrinsics finite"
        );
    }
    let plan = match args.format {
        ImportFormat::Tum => import::tum::plan(&args.dir, k.unwrap_or(import::tum::FR1_INTRINSICS)),
        ImportFormat::Sintel => import::sintel::plan(&args.dir, k, args.fps),
        ImportFormat::Redwood => import::redwood::plan(&args.dir, k, args.fps),
    }?;
    let depth_encoding = args.depth_encoding.map_or(
        match args.format {
            ImportFormat::Sintel => DepthEncoding::F32M,
            _ => DepthEncoding::U16Mm,
        },
        DepthEncoding::from,
    );
    let bar = super::progress_bar(plan.items.len() as u64, "importing");
    let summary = import::write_plan(
        &plan,
        &args.output,
        args.compression.into(),
        depth_encoding,
        |done, _| bar.set_position(done as u64),
    )
    .with_context(|| format!("importing {}", args.dir.display()))?;
    bar.finish_and_clear();
    println!(
        "wrote {}: {} colour, {} depth, {} poses, {} messages (intrinsics fx {} fy {} cx {} cy {})",
        args.output.display(),
        summary.color,
        summary.depth,
        summary.poses,
        summary.messages,
        plan.intrinsics.fx,
        plan.intrinsics.fy,
        plan.intrinsics.cx,
        plan.intrinsics.cy
    );
    Ok(Outcome::Complete)
}
