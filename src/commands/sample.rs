//! `rigidflow` with no command: the main job on the built-in sample, a five-frame TUM
//! RGB-D excerpt at 160×120 written by Foxglove's Python MCAP writer
//! (`samples/tum_fr1_160x120.mcap`, made by `scripts/make_sample.py`). It is embedded in
//! the binary so the command works from any directory.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;

use super::Outcome;
use crate::log::RgbdOptions;

/// The built-in sample log.
pub const SAMPLE_MCAP: &[u8] = include_bytes!("../../samples/tum_fr1_160x120.mcap");

/// Writes the sample to a fresh file in the temp dir and returns its path.
pub fn sample_path() -> anyhow::Result<PathBuf> {
    let path = std::env::temp_dir().join(format!("rigidflow-sample-{}.mcap", std::process::id()));
    let mut f =
        std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?;
    f.write_all(SAMPLE_MCAP)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Runs the main job on the built-in sample.
pub fn run() -> anyhow::Result<Outcome> {
    let path = sample_path()?;
    eprintln!(
        "rigidflow: no command given; inspecting the built-in sample (see --help for the commands)"
    );
    let result = super::inspect::inspect_file(
        &path,
        Some(std::path::Path::new(
            "built-in sample (samples/tum_fr1_160x120.mcap)",
        )),
        &RgbdOptions::default(),
    );
    let _ = std::fs::remove_file(&path);
    result
}
