//! The three stages of the graph built from the pipeline settings (`process`, `live`,
//! `stage`, and `adapt`, which runs them on its real pairs), and the source names the
//! output's `PairStats` records.

use std::path::Path;

use anyhow::Context;

use super::model::load_model;
use crate::cli::{FlowArg, PipelineArgs, RigidityArg};
use crate::flow::ground_truth::GroundTruthFlow;
use crate::flow::PairFlow;
use crate::log::auxiliary::AuxReader;
use crate::log::scan::LogScan;
use crate::log::{topics, LogReader};
use crate::outputs::Sources;
use crate::pipeline::graph::Stages;
use crate::pipeline::stages::{FlowStage, PoseStage, RigiditySource, RigidityStage};
use crate::refine::depth_guide::DepthGuideConfig;
use crate::refine::direct::DirectConfig;
use crate::refine::pair::{PoseConfig, PoseMethod, VerifyConfig};

/// The three stages for the settings, and the source names written to `PairStats`.
pub fn build_stages(
    args: &PipelineArgs,
    reader: &LogReader,
    log: &LogScan,
    input: &Path,
) -> anyhow::Result<(Stages, Sources<'static>)> {
    let mut needed = Vec::new();
    if args.flow == FlowArg::Gt {
        needed.extend([topics::GT_OPTICAL_FLOW, topics::GT_OPTICAL_FLOW_BACKWARD]);
    }
    if args.rigidity == RigidityArg::Gt {
        needed.push(topics::GT_RIGIDITY);
    }
    for topic in &needed {
        if !log.topics.iter().any(|t| &t.topic == topic) {
            anyhow::bail!(
                "{}: the log has no ground truth on {topic} (needed by {}); logs made by `rigidflow synth` have it",
                input.display(),
                if topic.contains("flow") { "--flow gt" } else { "--rigidity gt" }
            );
        }
    }
    let stages = Stages {
        flow: flow_stage(args, Some(reader))?,
        rigidity: rigidity_stage(args, Some(reader))?,
        pose: pose_stage(args),
    };
    let sources = Sources {
        flow: match args.flow {
            FlowArg::Dis => "dis",
            FlowArg::Gt => "gt",
        },
        rigidity: rigidity_name(args.rigidity),
        pose: PoseMethod::from(args.pose).name(),
    };
    Ok((stages, sources))
}

/// The three stages for settings that read no log (`live --listen`), and the source
/// names written to `PairStats`.
pub fn stages_without_log(args: &PipelineArgs) -> anyhow::Result<(Stages, Sources<'static>)> {
    let stages = Stages {
        flow: flow_stage(args, None)?,
        rigidity: rigidity_stage(args, None)?,
        pose: pose_stage(args),
    };
    let sources = Sources {
        flow: "dis",
        rigidity: rigidity_name(args.rigidity),
        pose: PoseMethod::from(args.pose).name(),
    };
    Ok((stages, sources))
}

/// The name of a rigidity source in `PairStats.rigidity_source`.
pub fn rigidity_name(rigidity: RigidityArg) -> &'static str {
    match rigidity {
        RigidityArg::Rtn => "rtn",
        RigidityArg::Gt => "gt",
        RigidityArg::None => "none",
    }
}

/// The flow stage for the settings; ground-truth flow reads `reader`.
pub fn flow_stage(args: &PipelineArgs, reader: Option<&LogReader>) -> anyhow::Result<FlowStage> {
    let flow: Box<dyn PairFlow> = match (args.flow, reader) {
        (FlowArg::Dis, _) => Box::new(
            args.dis
                .dis(crate::cli::DisPresetArg::Auto)
                .context("DIS parameters")?,
        ),
        (FlowArg::Gt, Some(reader)) => Box::new(GroundTruthFlow::new(reader)?),
        (FlowArg::Gt, None) => anyhow::bail!("--flow gt needs the input log"),
    };
    Ok(FlowStage::new(flow))
}

/// The rigidity stage for the settings; ground-truth rigidity reads `reader`.
pub fn rigidity_stage(
    args: &PipelineArgs,
    reader: Option<&LogReader>,
) -> anyhow::Result<RigidityStage> {
    // `--rtn-output-size` with another source is refused in main (PipelineArgs::check).
    let source = match (args.rigidity, reader) {
        (RigidityArg::Rtn, _) => RigiditySource::Rtn(Box::new(
            load_model(args.model.as_deref())?
                .with_output_size(args.rtn_output_size)
                .context("--rtn-output-size")?,
        )),
        (RigidityArg::Gt, Some(reader)) => {
            RigiditySource::GroundTruth(Box::new(AuxReader::new(reader, &[topics::GT_RIGIDITY])?))
        }
        (RigidityArg::Gt, None) => anyhow::bail!("--rigidity gt needs the input log"),
        (RigidityArg::None, _) => RigiditySource::None,
    };
    Ok(RigidityStage::new(source))
}

/// The pose stage for the settings.
pub fn pose_stage(args: &PipelineArgs) -> PoseStage {
    let mut pose = PoseConfig {
        method: args.pose.into(),
        // The geometric check is for a learned mask; ground truth stays as it is.
        verify: (args.rigidity == RigidityArg::Rtn && !args.no_rigidity_check)
            .then(VerifyConfig::default),
        // The alignment corrects the errors of estimated flow; oracle flow has none.
        direct: (!args.no_dense_alignment && args.flow != FlowArg::Gt).then(DirectConfig::default),
        output_rigid_from: output_rigid_from(args.rigid_probability),
        // For a learned mask, like the check; ground truth stays as it is.
        depth_guide: (args.rigidity == RigidityArg::Rtn && !args.no_depth_guide)
            .then(DepthGuideConfig::default),
        ..PoseConfig::default()
    };
    pose.ransac.seed = args.ransac_seed;
    PoseStage::new(pose)
}

/// The graded-mask value (probability × 255, see `rtn::model::RtnOutput`) from which the
/// output calls a pixel rigid: the smallest value whose probability is at least `p`.
pub(crate) fn output_rigid_from(p: f64) -> u8 {
    (p * 255.0).ceil().clamp(1.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command, ParseError};
    use crate::refine::pair::DEFAULT_OUTPUT_RIGID_FROM;

    fn rigid_probability(extra: &[&str]) -> Result<f64, ParseError> {
        let argv = [&["rigidflow", "process", "in.mcap"], extra].concat();
        match Cli::parse_args(argv)?.command {
            Some(Command::Process(a)) => Ok(a.pipeline.rigid_probability),
            other => panic!("parsed as {other:?}"),
        }
    }

    /// The CLI's default probability is the library's default threshold, 0.5 is the
    /// network's own decision (128), and values outside (0, 1] are refused.
    #[test]
    fn the_rigid_probability_maps_to_the_output_threshold() {
        assert_eq!(
            output_rigid_from(rigid_probability(&[]).unwrap()),
            DEFAULT_OUTPUT_RIGID_FROM
        );
        assert_eq!(output_rigid_from(0.5), crate::refine::RIGID_FROM);
        assert_eq!(output_rigid_from(1.0), 255);
        assert_eq!(output_rigid_from(1e-9), 1);
        for bad in ["0", "1.5", "-0.2", "NaN", "half"] {
            assert!(
                rigid_probability(&["--rigid-probability", bad]).is_err(),
                "{bad}"
            );
        }
    }
}
