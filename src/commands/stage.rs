//! `rigidflow stage NAME --run-id ID`: one stage of the graph as its own process, joined
//! to the other stages of the run through the iceoryx2 services `rigidflow/ID/...`
//! (issue 7's one-stage-per-process layout; `process --processes` starts them). A dead
//! peer is reported within a poll interval, and the stage exits non-zero.

use anyhow::Context;

use super::Outcome;
use crate::app::stages::{flow_stage, pose_stage, rigidity_stage};
use crate::app::{interrupt_flag, set_threads};
use crate::cli::{FlowArg, RigidityArg, StageArgs, StageName};
use crate::log::LogReader;
use crate::pipeline::graph::{self, GraphConfig, OneStage};
use crate::pipeline::transport::Transport;

/// Runs `stage`.
pub fn run(args: &StageArgs) -> anyhow::Result<Outcome> {
    let stop = interrupt_flag()?;
    set_threads(args.pipeline.threads)?;
    let p = &args.pipeline;
    let needs_log = (args.name == StageName::Flow && p.flow == FlowArg::Gt)
        || (args.name == StageName::Rigidity && p.rigidity == RigidityArg::Gt);
    let reader = match (&args.input, needs_log) {
        (Some(path), _) => Some(LogReader::open(path)?),
        (None, true) => {
            anyhow::bail!("--input IN.mcap is needed: this stage reads ground truth from the log")
        }
        (None, false) => None,
    };
    let reader = reader.as_ref();
    let stage = match args.name {
        StageName::Flow => OneStage::Flow(flow_stage(p, reader)?),
        StageName::Rigidity => OneStage::Rigidity(rigidity_stage(p, reader)?),
        StageName::Pose => OneStage::Pose(Box::new(pose_stage(p))),
    };
    let transport = Transport::iceoryx2(&args.run_id).context("joining the iceoryx2 services")?;
    let cfg = if args.live {
        GraphConfig::live()
    } else {
        GraphConfig::offline()
    }
    .with_stall_timeout(p.stall_timeout());
    let name = format!("{:?}", args.name).to_lowercase();
    let report = graph::run_one_stage(&transport, &cfg, stage, &stop)
        .with_context(|| format!("stage {name} of run {}", args.run_id))?;
    eprintln!(
        "rigidflow stage {name}: {} pairs, busy {:.2} s, dropped {}, skipped {}",
        report.pairs, report.busy_s, report.dropped, report.skipped
    );
    if stop.load(std::sync::atomic::Ordering::SeqCst) {
        return Ok(Outcome::DataLoss);
    }
    Ok(Outcome::Complete)
}
