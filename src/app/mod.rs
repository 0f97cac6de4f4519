//! What the commands that run the pipeline share, apart from any one command: the
//! stages built from the settings ([`stages`], also for `adapt`), the shipped model
//! ([`model`]), the run's signals, threads and transport (here), the frames the sink keeps
//! for the recording and the point cloud ([`frames`]), the provenance a run plans and
//! completes ([`provenance`]), the stage processes of `process --processes`
//! ([`processes`]) and the built-in sample the commands fall back to ([`sample`]).
//! `process`, `live` and `stage` (src/commands/) are what is left: each command's own
//! source, sink and report.

pub mod frames;
pub mod model;
pub mod processes;
pub mod provenance;
pub mod sample;
pub mod stages;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;

use crate::cli::TransportArg;
use crate::frame::RgbdFrame;
use crate::pipeline::graph::PipelineError;
use crate::pipeline::messages::PairMsg;
use crate::pipeline::transport::{shm, Transport};
use crate::viz::PairRecord;

/// A source or sink failure as a pipeline error.
pub fn edge(e: impl std::fmt::Display) -> PipelineError {
    PipelineError::Edge(e.to_string())
}

/// A flag set by the first SIGINT or SIGTERM (the run then stops reading, finishes the
/// pairs in flight within the watchdog's grace and closes its output); a second signal
/// ends the process at once with exit 1, leaving the output as its `.partial` file.
pub fn interrupt_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it runs before the flag is set: it exits only when an
        // earlier signal already set it.
        signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&flag))
            .context("installing the SIGINT/SIGTERM handler")?;
        signal_hook::flag::register(signal, Arc::clone(&flag))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    Ok(flag)
}

/// Sizes rayon's global pool (once per process; the output does not depend on it).
pub fn set_threads(threads: Option<usize>) -> anyhow::Result<()> {
    if let Some(n) = threads {
        if n == 0 {
            anyhow::bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting the thread count")?;
    }
    Ok(())
}

/// The transport of a run; iceoryx2 services are namespaced by a fresh run id, and
/// shared memory left by crashed runs is cleaned up first.
pub fn open_transport(kind: TransportArg) -> anyhow::Result<Transport> {
    match kind {
        TransportArg::Local => Ok(Transport::local()),
        TransportArg::Iceoryx2 => {
            let t = Transport::iceoryx2(&shm::new_run_id())
                .context("opening the iceoryx2 transport (use --transport local to run without shared memory)")?;
            if let Transport::Iceoryx2(hub) = &t {
                if hub.stale_cleaned() > 0 {
                    eprintln!(
                        "rigidflow: removed the shared memory of {} dead pipeline node(s) from an earlier run",
                        hub.stale_cleaned()
                    );
                }
            }
            Ok(t)
        }
    }
}

/// A pair as the graph's sink hands it to the recording: the stage result, frame t when
/// it was kept, and the wall-clock milliseconds (the stages', which travelled with the
/// pair, then the sink's own `sink_ms`).
pub fn pair_record(
    pair: PairMsg,
    frame0: Option<RgbdFrame>,
    sink_ms: Vec<(&'static str, f64)>,
) -> PairRecord {
    let m = pair.stage_ms;
    let stage_ms = [
        ("flow", m.flow),
        ("rigidity", m.rigidity),
        ("pose_compose", m.pose_compose),
    ]
    .into_iter()
    .chain(sink_ms)
    .collect();
    PairRecord {
        pair_index: pair.pair_index,
        stamp0_ns: pair.stamp_ns,
        stamp1_ns: pair.stamp_next_ns,
        frame0,
        optical_flow: pair.optical_flow,
        result: pair.result,
        stage_ms,
    }
}
