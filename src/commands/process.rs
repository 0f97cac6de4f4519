//! `rigidflow process [IN.mcap] -o OUT.mcap`: every consecutive frame pair through the
//! stage graph (src/pipeline/graph.rs: flow and rigidity concurrently, then pose and
//! composition), written as the `/rigidflow/*` topics of ARCHITECTURE.md, one message per
//! pair stamped with frame t's header stamp. Offline: nothing is dropped, and the output is
//! byte-identical whatever the transport or thread count. SIGINT/SIGTERM stop reading,
//! finish the pairs in flight and close the output with its index (exit 3) within the
//! watchdog's graces (src/pipeline/monitor.rs: 2 s); a second signal exits at once.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::cli::{FlowArg, PipelineArgs, ProcessArgs, RigidityArg, TransportArg};
use crate::flow::ground_truth::GroundTruthFlow;
use crate::flow::PairFlow;
use crate::log::auxiliary::AuxReader;
use crate::log::discovery::scan_input;
use crate::log::rgbd::RgbdReader;
use crate::log::scan::LogScan;
use crate::log::{topics, LogError, LogReader, LogWriter};
pub use crate::outputs::Sources;
use crate::outputs::{provenance, PairWriter, Provenance};
use crate::pipeline::graph::{self, GraphConfig, PipelineError, RunReport, Stages};
use crate::pipeline::messages::PairMsg;
use crate::pipeline::stages::{FlowStage, PoseStage, RigiditySource, RigidityStage};
use crate::pipeline::transport::{shm, Transport};
use crate::refine::depth_guide::DepthGuideConfig;
use crate::refine::direct::DirectConfig;
use crate::refine::pair::{PoseConfig, VerifyConfig};
use crate::rtn::RtnModel;

/// Runs `process`.
pub fn run(args: &ProcessArgs) -> anyhow::Result<Outcome> {
    let input = match &args.input {
        Some(p) => p.clone(),
        None => {
            let p = super::sample::write_sample()?;
            eprintln!(
                "rigidflow: no input given; processing the built-in sample {}",
                p.display()
            );
            p
        }
    };
    let output = args
        .output
        .clone()
        .unwrap_or_else(|| default_output(&input));
    let stop = interrupt_flag()?;
    // Before the scan, which decompresses on the pool too.
    set_threads(args.pipeline.threads)?;
    let reader = LogReader::open(&input)?;
    let bar = super::progress_bar(reader.message_count_hint().unwrap_or(0), "scanning");
    let options = args.stream.options(args.intrinsics.get());
    let log = scan_input(&reader, &options, |n| bar.set_position(n))?;
    bar.finish_and_clear();
    if log.messages_read == 0 {
        if let Some(e) = log.damage {
            return Err(e).context("no message could be read");
        }
    }
    let streams = log
        .rgbd_streams(&input, &options)
        .map_err(|e| match &log.damage {
            // Stream discovery only saw the part before the damage: say so first.
            Some(damage) => anyhow::anyhow!(
                "{e}\n(the log is damaged: {damage}; only the {} messages before the damage were read)",
                log.messages_read
            ),
            None => e.into(),
        })?;
    let skipped_messages = super::report_unreadable(&log);
    let pipeline = &args.pipeline;
    let provenance = planned_provenance(
        "process",
        pipeline,
        [
            args.stream.to_cli_args(),
            args.intrinsics.to_cli_args(),
            vec![
                "--compression".into(),
                crate::cli::value_name(&args.compression),
            ],
        ]
        .concat(),
    )?;
    let input_hash = if args.skip_existing {
        let Some(hash) = provenance::sha256_file_until(&input, &stop)? else {
            eprintln!(
                "rigidflow: interrupted while hashing {} for --skip-existing; nothing was written",
                input.display()
            );
            return Ok(Outcome::DataLoss);
        };
        let mut planned = provenance.clone();
        planned.set_input(&input, hash.clone());
        if let Some(why) = already_done(&output, &planned) {
            eprintln!(
                "rigidflow: {}: {why}; skipped (--skip-existing)",
                output.display()
            );
            println!("kept {}", output.display());
            return Ok(Outcome::Complete);
        }
        InputHash::Done(hash)
    } else {
        // Beside the run; joined when the output is finished.
        InputHash::start(&input, &stop)
    };
    let (stages, sources) = build_stages(pipeline, &reader, &log, &input)?;
    // Opened before any output exists, so a refused transport leaves nothing behind.
    let transport = if args.processes {
        None
    } else {
        Some(open_transport(pipeline.transport)?)
    };

    let mut recorder = crate::viz::BackgroundRecorder::start(&args.viz, "rigidflow")?;
    let frame_id = color_frame_id(&log, &streams);
    let mut writer = PairWriter::new(
        LogWriter::create_dropping_cache(&output, args.compression)?,
        pipeline.outputs.clone(),
        &frame_id,
        pipeline.point_stride.map(usize::from),
        sources,
        provenance,
    );
    // Frames kept for the recording, the point cloud and the renderings (the sink sees
    // only the pair results).
    let kept_frames = KeptFrames::new(recorder.is_some() || writer.needs_frames());
    let pairs_total = streams.pairs.len().saturating_sub(1) as u64;
    let bar = super::progress_bar(pairs_total, "pairs");
    let started = Instant::now();
    let mut data_loss = log.damage.as_ref().map(|e| e.to_string());
    let mut skipped_frames = 0u64;
    let mut notes = Notes::default();
    let source_bar = bar.clone();
    let source = |outlet: &mut graph::FrameOutlet, should_stop: &dyn Fn() -> bool| {
        let mut last_stamp_ns: Option<u64> = None;
        for item in RgbdReader::new(&reader, &streams).map_err(edge)? {
            if should_stop() {
                break;
            }
            match item {
                Ok(frame) if last_stamp_ns == Some(frame.stamp_ns) => {
                    // Two frames with one stamp would give a pair with no time between
                    // its frames and two outputs at one stamp: keep the first.
                    source_bar.suspend(|| {
                        eprintln!(
                            "rigidflow: {}: skipping frame {} of the colour stream: its stamp {} repeats the previous frame's",
                            input.display(),
                            frame.seq,
                            frame.stamp_ns
                        )
                    });
                    skipped_frames += 1;
                }
                Ok(frame) => {
                    last_stamp_ns = Some(frame.stamp_ns);
                    kept_frames.keep(&frame);
                    outlet.publish(frame)?
                }
                Err(e @ LogError::Damaged { .. }) => {
                    // Reported once at the end; frames on either side of the damage do
                    // not pair with each other.
                    source_bar.suspend(|| eprintln!("rigidflow: data loss: {e}"));
                    data_loss.get_or_insert(e.to_string());
                    outlet.skip();
                }
                Err(e) => {
                    // A frame that cannot be decoded breaks the chain of pairs; go on.
                    source_bar.suspend(|| eprintln!("rigidflow: skipping a frame: {e}"));
                    skipped_frames += 1;
                    outlet.skip();
                }
            }
        }
        Ok(())
    };
    let mut last_pair_at = Instant::now();
    let mut pairs_written = 0u64;
    let sink = |pair: PairMsg| {
        notes.observe(&pair, &bar);
        let t = Instant::now();
        let frame0 = kept_frames.take(pair.stamp_ns);
        writer.write(&pair, frame0.as_ref()).map_err(edge)?;
        if let Some(rec) = recorder.as_mut() {
            let ms = vec![
                ("write", t.elapsed().as_secs_f64() * 1e3),
                (
                    "pair_interval",
                    t.duration_since(last_pair_at).as_secs_f64() * 1e3,
                ),
            ];
            rec.log_pair(pair, frame0, ms).map_err(edge)?;
        }
        last_pair_at = t;
        pairs_written += 1;
        bar.inc(1);
        Ok(())
    };
    let result = match &transport {
        Some(transport) => graph::run_graph(
            transport,
            &GraphConfig::offline().with_stall_timeout(pipeline.stall_timeout()),
            stages,
            &stop,
            source,
            sink,
        ),
        None => {
            // The stage processes build their own stages (this run checked the settings).
            drop(stages);
            run_in_processes(pipeline, &input, &stop, source, sink)
        }
    };
    bar.finish_and_clear();
    let report = match result {
        Ok(r) => r,
        // A stall keeps its (possibly empty) output: the run was cut short, not refused.
        Err(e) if pairs_written == 0 && !matches!(e, PipelineError::Stalled(_)) => {
            writer.abandon();
            if let Some(rec) = recorder {
                rec.abandon();
            }
            return Err(e).with_context(|| format!("processing {}", input.display()));
        }
        Err(e) => {
            // A stage died or failed mid-run: keep what was finished (a valid, indexed
            // log of those pairs) and say that the rest is missing; unless the output
            // itself is what failed (a full disk) and cannot be closed either.
            let status = match e {
                PipelineError::Stalled(_) => "incomplete: a stage stalled",
                _ => "incomplete: the run failed",
            };
            input_hash.record(&input, writer.provenance_mut());
            if let Err(closing) = writer.finish(status) {
                if let Some(rec) = recorder {
                    rec.abandon();
                }
                // The closing error is usually the failure itself (the same full disk).
                let closing = closing.to_string();
                let also = if closing == e.to_string() {
                    String::new()
                } else {
                    format!(" ({closing})")
                };
                return Err(anyhow::anyhow!(
                    "{e}; the output could not be closed either{also}, so nothing was kept"
                ))
                .with_context(|| format!("processing {}", input.display()));
            }
            if let Some(rec) = recorder {
                rec.finish()?;
            }
            eprintln!("rigidflow: error: processing {}: {e}", input.display());
            eprintln!(
                "rigidflow: data loss: the output holds the {pairs_written} pairs finished before the failure; the rest of the input was not processed"
            );
            println!("wrote {}: {pairs_written} pairs", output.display());
            return Ok(Outcome::DataLoss);
        }
    };
    let status = if stop.load(Ordering::SeqCst) {
        "incomplete: interrupted"
    } else if data_loss.is_some() {
        "incomplete: the input is damaged"
    } else if skipped_frames > 0 || skipped_messages {
        "incomplete: unreadable frames were skipped"
    } else {
        provenance::COMPLETE
    };
    input_hash.record(&input, writer.provenance_mut());
    writer.finish(status)?;
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    eprintln!("{}", summary_line(&report, &notes, skipped_frames, elapsed));
    println!("wrote {}: {} pairs", output.display(), report.sink.pairs);
    if stop.load(Ordering::SeqCst) {
        eprintln!(
            "rigidflow: interrupted: the output holds the {} pairs finished before the signal; the rest of the input was not processed",
            report.sink.pairs
        );
        return Ok(Outcome::DataLoss);
    }
    if let Some(why) = data_loss {
        eprintln!("rigidflow: data loss: {why}; the output holds every pair that could be read");
        return Ok(Outcome::DataLoss);
    }
    if skipped_frames > 0 || skipped_messages {
        return Ok(Outcome::DataLoss);
    }
    Ok(Outcome::Complete)
}

/// How long the stage processes of a failed run get to end by themselves.
const CHILDREN_END_WITHIN: std::time::Duration = std::time::Duration::from_millis(700);

/// The offline graph with each stage a `rigidflow stage` child process on iceoryx2
/// shared memory; source and sink stay here. A child that exits early is reported, and
/// the children are stopped when the run fails.
fn run_in_processes<S, K>(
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

/// Copies of the frames the source read, by stamp, until the sink has logged their pair
/// to Rerun (the graph hands the sink only the results). Empty and free without a
/// recording.
pub struct KeptFrames {
    frames: Option<std::sync::Mutex<std::collections::BTreeMap<u64, crate::frame::RgbdFrame>>>,
}

impl KeptFrames {
    /// Keeps frames only when `wanted`.
    pub fn new(wanted: bool) -> Self {
        Self {
            frames: wanted.then(Default::default),
        }
    }

    /// Keeps a copy of `frame`.
    pub fn keep(&self, frame: &crate::frame::RgbdFrame) {
        if let Some(Ok(mut f)) = self.frames.as_ref().map(|m| m.lock()) {
            f.insert(frame.stamp_ns, frame.clone());
        }
    }

    /// The frame stamped `stamp_ns`, forgetting it and every older one.
    pub fn take(&self, stamp_ns: u64) -> Option<crate::frame::RgbdFrame> {
        let mut f = self.frames.as_ref()?.lock().ok()?;
        let frame = f.remove(&stamp_ns);
        f.retain(|&s, _| s > stamp_ns);
        frame
    }
}

/// `IN.rigidflow.mcap` beside the input.
fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    input.with_file_name(format!("{stem}.rigidflow.mcap"))
}

/// A source or sink failure as a pipeline error.
pub(super) fn edge(e: impl std::fmt::Display) -> PipelineError {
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
        pose: args.pose.name(),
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
        method: args.pose,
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
fn output_rigid_from(p: f64) -> u8 {
    (p * 255.0).ceil().clamp(1.0, 255.0) as u8
}

/// Counts of the notes the pose stage left on pairs.
#[derive(Default)]
struct Notes {
    failures: usize,
    rigidity_dropped: usize,
    /// Pairs whose dense-alignment pose was kept.
    aligned: usize,
}

impl Notes {
    fn observe(&mut self, pair: &PairMsg, bar: &indicatif::ProgressBar) {
        let r = &pair.result;
        self.aligned += usize::from(r.aligned);
        if let Some(why) = &r.failure {
            let what = if r.refined {
                self.rigidity_dropped += 1;
                "note"
            } else {
                self.failures += 1;
                "camera motion kept at its initial value (RTN pose or identity)"
            };
            bar.suspend(|| eprintln!("rigidflow: pair {}: {what}: {why}", pair.pair_index));
        }
    }
}

fn summary_line(report: &RunReport, notes: &Notes, skipped_frames: u64, elapsed: f64) -> String {
    let pairs = report.sink.pairs;
    format!(
        "rigidflow: {pairs} pairs in {elapsed:.2} s ({:.1} pairs/s), dropped {}; pose failures {}, refined without rigidity {}, dense alignment kept {}, frames skipped {skipped_frames}; busy time per stage: flow {:.2} s, rigidity {:.2} s, pose+compose {:.2} s, write {:.2} s",
        pairs as f64 / elapsed.max(1e-9),
        report.dropped(),
        notes.failures,
        notes.rigidity_dropped,
        notes.aligned,
        report.flow.busy_s,
        report.rigidity.busy_s,
        report.pose.busy_s,
        report.sink.busy_s,
    )
}

/// The shipped RTN model (models/rtn.safetensors; see models/README.md).
pub const SHIPPED_MODEL: &[u8] = include_bytes!("../../models/rtn.safetensors");

/// The RTN model at `path`, or the shipped one.
pub fn load_model(path: Option<&std::path::Path>) -> anyhow::Result<RtnModel> {
    match path {
        Some(p) => {
            RtnModel::load(p).with_context(|| format!("loading the RTN model {}", p.display()))
        }
        None => {
            let tensors =
                candle_core::safetensors::load_buffer(SHIPPED_MODEL, &candle_core::Device::Cpu)
                    .context("reading the shipped RTN model")?;
            RtnModel::from_named(tensors).context("the shipped RTN model")
        }
    }
}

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

/// Why `output` needs no new run for `planned`, if it does not: it is a finished log whose
/// provenance is a complete run with the same settings and input.
fn already_done(output: &Path, planned: &Provenance) -> Option<&'static str> {
    let reader = LogReader::open(output).ok()?;
    let found = Provenance::read(&reader).ok()??;
    found
        .is_complete_run_of(planned)
        .then_some("already holds a complete run of this input with these settings")
}

/// The frame id of the input's colour images (the camera's optical frame, as the
/// input's `/tf` names it), or [`crate::import::CAMERA_FRAME`] when unknown.
pub fn color_frame_id(log: &LogScan, streams: &crate::log::RgbdStreams) -> String {
    log.topics
        .iter()
        .find(|t| t.topic == streams.color_topic)
        .and_then(|t| t.frame_id.clone())
        .filter(|f| !f.is_empty())
        .unwrap_or_else(|| crate::import::CAMERA_FRAME.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use crate::refine::pair::DEFAULT_OUTPUT_RIGID_FROM;
    use clap::Parser;

    fn rigid_probability(extra: &[&str]) -> Result<f64, clap::Error> {
        let argv = [&["rigidflow", "process", "in.mcap"], extra].concat();
        match Cli::try_parse_from(argv)?.command {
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
