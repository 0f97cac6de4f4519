//! The built-in sample, a five-frame TUM RGB-D excerpt at 160×120
//! (`samples/tum_fr1_160x120.mcap`, made by `scripts/make_sample.py`), embedded in the
//! binary so that `rigidflow` with no command, and `process` and `live` without an input,
//! work from any directory.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;

/// The built-in sample log.
pub const SAMPLE_MCAP: &[u8] = include_bytes!("../../samples/tum_fr1_160x120.mcap");

/// The folder the sample run writes into (under the system temp dir).
pub fn sample_dir() -> PathBuf {
    std::env::temp_dir().join("rigidflow-sample")
}

/// Writes the sample log into [`sample_dir`] and returns its path.
pub fn write_sample() -> anyhow::Result<PathBuf> {
    let dir = sample_dir();
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("tum_fr1_160x120.mcap");
    let mut f =
        std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?;
    f.write_all(SAMPLE_MCAP)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}
