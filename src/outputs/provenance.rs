//! Where an output came from: the MCAP metadata record `rigidflow` of every log that
//! `process` and `live` write. It names the tool version and git commit, the command and
//! its full configuration (every setting that changes the output; not threads, transport
//! or watchdog), the SHA-256 of the input log and of the RTN model, and whether the run
//! was complete. Nothing host- or time-dependent: the same run gives the same record.
//!
//! SHA-256 because every reader has it (Python's `hashlib`, `sha256sum`). With the CPU's
//! SHA extensions it costs well under a second a GB: `process --skip-existing` on a
//! 145 MB log, scan and hash included, takes 0.19 s on the 2-core box; a normal run
//! hashes on a thread of its own while the pairs are computed.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::log::{LogError, LogReader};

/// Name of the metadata record.
pub const RECORD: &str = "rigidflow";

/// Keys of the record.
pub mod keys {
    /// `rigidflow` version (Cargo.toml).
    pub const VERSION: &str = "version";
    /// Git commit of the build, when built from a checkout (`COMMIT-dirty.HASH` from a
    /// tree with uncommitted changes).
    pub const COMMIT: &str = "git_commit";
    /// `process` or `live`.
    pub const COMMAND: &str = "command";
    /// The settings that shape the output, as command-line arguments, space-separated.
    pub const CONFIG: &str = "config";
    /// The outputs written (`--outputs`, canonical).
    pub const OUTPUTS: &str = "outputs";
    /// The input log's file name (no directory: the record names no host path).
    pub const INPUT: &str = "input";
    /// The input log's size in bytes.
    pub const INPUT_BYTES: &str = "input_bytes";
    /// SHA-256 of the input log's bytes, lowercase hex.
    pub const INPUT_SHA256: &str = "input_sha256";
    /// `shipped` or the model file's name; `none` without the RTN.
    pub const MODEL: &str = "model";
    /// SHA-256 of the model file's bytes (absent without the RTN).
    pub const MODEL_SHA256: &str = "model_sha256";
    /// `complete`, or `incomplete: WHY` (interrupted, damaged input, a failed stage).
    pub const STATUS: &str = "status";
}

/// The `status` of a run that wrote every pair of its input.
pub const COMPLETE: &str = "complete";

/// SHA-256 of `bytes`, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of the file at `path` and its length, read in 1 MiB blocks.
pub fn sha256_file(path: &Path) -> Result<(String, u64), LogError> {
    let never = std::sync::atomic::AtomicBool::new(false);
    sha256_file_until(path, &never).map(|h| h.unwrap_or_default())
}

/// [`sha256_file`], given up (`None`) as soon as `cancel` is set: an interrupted run
/// does not wait for the hash of a large input.
pub fn sha256_file_until(
    path: &Path,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<Option<(String, u64)>, LogError> {
    let io_err = |cause| LogError::Io {
        path: path.to_path_buf(),
        cause,
    };
    let mut file = std::fs::File::open(path).map_err(io_err)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut len = 0u64;
    loop {
        if cancel.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(None);
        }
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(io_err(e)),
        };
        hasher.update(&buf[..n]);
        len += n as u64;
    }
    Ok(Some((hex(&hasher.finalize()), len)))
}

/// The git commit this binary was built from, when built from a checkout.
pub fn git_commit() -> Option<&'static str> {
    Some(env!("RIGIDFLOW_GIT_COMMIT")).filter(|c| !c.is_empty())
}

/// The record of a run, built up before the output is finished.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Provenance {
    entries: BTreeMap<String, String>,
}

impl Provenance {
    /// A record for `command` with `config` (arguments) and `outputs`.
    pub fn new(command: &str, config: &[String], outputs: &str) -> Self {
        let mut entries = BTreeMap::new();
        entries.insert(keys::VERSION.into(), env!("CARGO_PKG_VERSION").into());
        if let Some(c) = git_commit() {
            entries.insert(keys::COMMIT.into(), c.into());
        }
        entries.insert(keys::COMMAND.into(), command.into());
        entries.insert(keys::CONFIG.into(), config.join(" "));
        entries.insert(keys::OUTPUTS.into(), outputs.into());
        Self { entries }
    }

    /// Sets a key.
    pub fn set(&mut self, key: &str, value: impl Into<String>) {
        self.entries.insert(key.into(), value.into());
    }

    /// The input log: its file name, size and hash.
    pub fn set_input(&mut self, path: &Path, (sha256, bytes): (String, u64)) {
        self.set_input_name(path);
        self.set(keys::INPUT_BYTES, bytes.to_string());
        self.set(keys::INPUT_SHA256, sha256);
    }

    /// The input log's file name only (its hash is not known: the run was interrupted
    /// before it was computed, or the file could not be read again).
    pub fn set_input_name(&mut self, path: &Path) {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.set(keys::INPUT, name);
    }

    /// The model: `name` (`shipped` or the file name) and the hash of its bytes.
    pub fn set_model(&mut self, name: &str, bytes: &[u8]) {
        self.set(keys::MODEL, name);
        self.set(keys::MODEL_SHA256, sha256_hex(bytes));
    }

    /// The entries.
    pub fn entries(&self) -> &BTreeMap<String, String> {
        &self.entries
    }

    /// The record of the log at `reader`, if it has one.
    pub fn read(reader: &LogReader) -> Result<Option<Self>, LogError> {
        Ok(reader.metadata(RECORD)?.map(|entries| Self { entries }))
    }

    /// A key's value.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.get(key).map(String::as_str)
    }

    /// True when `self` (an existing output's record) is what a run described by
    /// `planned` would write, complete: same tool, commit, command, configuration,
    /// outputs, input and model.
    pub fn is_complete_run_of(&self, planned: &Provenance) -> bool {
        let settings = |p: &Provenance| {
            let mut e = p.entries.clone();
            e.remove(keys::STATUS);
            e
        };
        self.get(keys::STATUS) == Some(COMPLETE) && settings(self) == settings(planned)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hash is SHA-256 (a known vector), and a record matches only a run with the
    /// same settings and input that completed.
    #[test]
    fn hashes_and_matching() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("in.mcap");
        std::fs::write(&p, b"abc").unwrap();
        let (h, n) = sha256_file(&p).unwrap();
        assert_eq!((h.as_str(), n), (sha256_hex(b"abc").as_str(), 3));

        let planned = |config: &str| {
            let mut p = Provenance::new("process", &[config.to_string()], "rigidity");
            p.set_input(Path::new("/x/in.mcap"), (h.clone(), 3));
            p
        };
        let mut done = planned("--flow dis");
        assert!(
            !done.is_complete_run_of(&planned("--flow dis")),
            "no status yet"
        );
        done.set(keys::STATUS, COMPLETE);
        assert!(done.is_complete_run_of(&planned("--flow dis")));
        assert!(!done.is_complete_run_of(&planned("--flow gt")));
        done.set(keys::STATUS, "incomplete: interrupted");
        assert!(!done.is_complete_run_of(&planned("--flow dis")));
        assert_eq!(done.get(keys::INPUT), Some("in.mcap"));
    }
}
