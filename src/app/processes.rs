//! `process --processes`: the offline graph with each stage a `rigidflow stage` child
//! process (src/commands/stage.rs) on iceoryx2 shared memory.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::edge;
use crate::cli::PipelineArgs;
use crate::pipeline::graph::{self, GraphConfig, PipelineError, RunReport};
use crate::pipeline::messages::PairMsg;
use crate::pipeline::transport::{shm, Transport};

/// How long the stage processes of a failed run get to end by themselves.
const CHILDREN_END_WITHIN: std::time::Duration = std::time::Duration::from_millis(700);

/// The offline graph with each stage a `rigidflow stage` child process on iceoryx2
/// shared memory; source and sink stay here. A child that exits early is reported, and
/// the children are stopped when the run fails.
pub fn run_in_processes<S, K>(
    pipeline: &PipelineArgs,
    input: &Path,
    stop: &AtomicBool,
    source: S,
    sink: K,
) -> Result<RunReport, PipelineError>
where
    S: FnOnce(&mut graph::FrameOutlet, &dyn Fn() -> bool) -> Result<(), PipelineError> + Send,
    K: FnMut(PairMsg) -> Result<(), PipelineError>,
{
    let run_id = shm::new_run_id();
    let transport = Transport::iceoryx2(&run_id)?;
    let exe = std::env::current_exe().map_err(edge)?;
    let mut children = Vec::new();
    for name in ["flow", "rigidity", "pose"] {
        let child = std::process::Command::new(&exe)
            .arg("stage")
            .arg(name)
            .args(["--run-id", &run_id])
            .arg("--input")
            .arg(input)
            .args(pipeline.to_cli_args())
            .arg("--max-message-mb")
            .arg((crate::log::max_record_bytes() >> 20).max(1).to_string())
            .stdin(std::process::Stdio::null())
            .spawn()
            .map_err(|e| edge(format!("starting the {name} stage process: {e}")))?;
        eprintln!(
            "rigidflow: stage {name}: process {} (run {run_id})",
            child.id()
        );
        children.push((name, child));
    }
    let mut alive = || -> Result<(), PipelineError> {
        for (name, child) in children.iter_mut() {
            if let Ok(Some(status)) = child.try_wait() {
                return Err(edge(format!(
                    "the {name} stage process ended early ({status})"
                )));
            }
        }
        Ok(())
    };
    let result = graph::run_edges(
        &transport,
        &GraphConfig::offline().with_stall_timeout(pipeline.stall_timeout()),
        stop,
        &mut alive,
        source,
        sink,
    );
    // On a failure, the stage killed by a signal (or else the first that exited with
    // an error) is the cause; the others' errors are its echoes.
    let cause = result.as_ref().err().and_then(|_| {
        use std::os::unix::process::ExitStatusExt;
        let ended: Vec<(&str, std::process::ExitStatus)> = children
            .iter_mut()
            .filter_map(|(name, child)| Some((*name, child.try_wait().ok()??)))
            .collect();
        let killed = ended.iter().find(|(_, s)| s.signal().is_some());
        killed
            .or_else(|| ended.iter().find(|(_, s)| !s.success()))
            .map(|(name, status)| {
                (
                    *name,
                    format!("the {name} stage process ended early ({status})"),
                )
            })
    });
    // On a failure the other children end by themselves once their peers are gone (a
    // stage that closed its outputs waits a moment for its readers): give them that
    // moment, so they remove their shared memory, then stop the rest.
    if result.is_err() {
        let deadline = Instant::now() + CHILDREN_END_WITHIN;
        while Instant::now() < deadline
            && children
                .iter_mut()
                .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }
    let mut failures = Vec::new();
    for (name, mut child) in children {
        if result.is_err() {
            let _ = child.kill();
        }
        match child.wait() {
            // An interrupted run's children saw the signal too and exit 3 after the end.
            Ok(status)
                if status.success()
                    || result.is_err()
                    || (stop.load(Ordering::SeqCst) && status.code() == Some(3)) => {}
            Ok(status) => failures.push(format!("the {name} stage process ended with {status}")),
            Err(e) => failures.push(format!("waiting for the {name} stage process: {e}")),
        }
    }
    let sink_report = match (result, cause) {
        // Unless the error already names that stage (`alive` saw it first).
        (Err(e), Some((name, cause)))
            if !e.to_string().contains(&format!("the {name} stage process")) =>
        {
            return Err(edge(format!("{cause}; then: {e}")))
        }
        (result, _) => result?,
    };
    if !failures.is_empty() {
        return Err(edge(failures.join("; ")));
    }
    Ok(RunReport {
        sink: sink_report,
        ..RunReport::default()
    })
}
