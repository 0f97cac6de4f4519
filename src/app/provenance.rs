//! The provenance record a run plans before it starts (settings, outputs, model) and
//! completes at the end with its input's hash, computed beside the run.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;

use super::model::SHIPPED_MODEL;
use crate::cli::{PipelineArgs, RigidityArg};
use crate::log::LogError;
use crate::outputs::{provenance, Provenance};

/// The hash of the input log: computed before the run (`--skip-existing`) or on a
/// thread beside it, which a signal cancels.
pub enum InputHash {
    /// Computed.
    Done((String, u64)),
    /// Being computed (`None`: cancelled).
    Running(std::thread::JoinHandle<Result<Option<(String, u64)>, LogError>>),
}

impl InputHash {
    /// Starts hashing `input` on a thread of its own, given up once `cancel` is set.
    pub fn start(input: &Path, cancel: &Arc<AtomicBool>) -> Self {
        let (path, cancel) = (input.to_path_buf(), Arc::clone(cancel));
        InputHash::Running(std::thread::spawn(move || {
            provenance::sha256_file_until(&path, &cancel)
        }))
    }

    /// Sets the input of `provenance`, waiting for the hash if need be. Without one (an
    /// interrupted run, an input that could not be read again) the record names the
    /// input only, and says why on stderr.
    pub fn record(self, input: &Path, provenance: &mut Provenance) {
        let hash = match self {
            InputHash::Done(h) => Ok(Some(h)),
            InputHash::Running(thread) => thread.join().unwrap_or_else(|_| {
                Err(LogError::Content {
                    path: input.to_path_buf(),
                    detail: "the hashing thread panicked".into(),
                })
            }),
        };
        match hash {
            Ok(Some(h)) => provenance.set_input(input, h),
            Ok(None) => provenance.set_input_name(input),
            Err(e) => {
                eprintln!("rigidflow: the output's provenance names no input hash: {e}");
                provenance.set_input_name(input);
            }
        }
    }
}

/// The provenance a run with these settings will write (without its input and status):
/// version, commit, `command`, the settings that shape the output (`extra`: stream
/// selection, intrinsics, compression), the outputs and the model.
pub fn planned_provenance(
    command: &str,
    pipeline: &PipelineArgs,
    extra: Vec<String>,
) -> anyhow::Result<Provenance> {
    let config = [pipeline.output_config_args(), extra].concat();
    let mut p = Provenance::new(command, &config, &pipeline.outputs.to_string());
    if pipeline.rigidity == RigidityArg::Rtn {
        match &pipeline.model {
            Some(path) => {
                let bytes = std::fs::read(path)
                    .with_context(|| format!("reading the RTN model {}", path.display()))?;
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                p.set_model(&name, &bytes);
            }
            None => p.set_model("shipped", SHIPPED_MODEL),
        }
    } else {
        p.set(provenance::keys::MODEL, "none");
    }
    Ok(p)
}
