//! The graph runner (ARCHITECTURE.md "The pipeline", issue 7): the source publishes frames,
//! the flow and rigidity stages read them concurrently, the pose stage joins their results
//! with the frames, and the sink gets the pairs in order. Every hop is a transport channel
//! ([`Transport`]: iceoryx2 shared memory or in-process), so the same loops run in one
//! process (threads) or one stage per process (`rigidflow stage`).
//!
//! ```text
//!  source ─frames─┬─► flow ─flows─────┐
//!                 ├─► rigidity ─rigs──┼─► pose ─pairs─► sink
//!                 └───────────────────┘
//! ```
//!
//! Offline channels block the publisher when a subscriber is full (nothing is dropped);
//! live channels overwrite the oldest sample, and the stages then skip pairs whose parts
//! went missing (counted). Frames are numbered by the source; a pair is two frames with
//! consecutive numbers, so a frame the source skipped breaks the chain instead of
//! pairing frames that are not neighbours. Stages are deterministic functions of their
//! inputs and run in sequence order, so the output does not depend on the transport, the
//! thread count or the process layout.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use thiserror::Error;

use super::messages::{FlowPairMsg, PairMsg, RigidityMsg};
use super::monitor::{self, Deadlines, RunFlags, RunMonitor, Stall, Timer};
use super::stages::{FlowStage, PoseStage, RigidityStage, StageError};
use super::transport::{
    ChannelConfig, Mode, Publisher, Received, Subscriber, Transport, TransportError,
};
use crate::frame::RgbdFrame;

/// Topic of the decoded frames.
pub const FRAMES: &str = "frames";
/// Topic of the forward/backward flow of each pair.
pub const FLOWS: &str = "flows";
/// Topic of the rigidity and initial pose of each pair.
pub const RIGIDITIES: &str = "rigidities";
/// Topic of the finished pairs.
pub const PAIRS: &str = "pairs";

/// How long a blocking receive waits before it looks at the stop flag again.
const POLL: Duration = Duration::from_millis(50);

/// Why a pipeline run failed.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// A stage could not process a pair.
    #[error(transparent)]
    Stage(#[from] StageError),
    /// A channel failed (a dead stage, a corrupt sample, shared memory refused).
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The source or the sink failed.
    #[error("{0}")]
    Edge(String),
    /// A stage thread panicked (a bug: reported, never silently ignored).
    #[error("the {0} stage panicked")]
    Panicked(&'static str),
    /// A part of the graph was busy on one item past `--stall-timeout-s`.
    #[error("{0}")]
    Stalled(Stall),
    /// A stage thread that did not end after the run was aborted (left behind; the
    /// process exits without it).
    #[error("the {0} stage did not end after the run was aborted")]
    Stuck(&'static str),
}

impl PipelineError {
    /// True for errors that only echo another stage's failure (its publisher vanished)
    /// or the run's abort.
    fn is_echo(&self) -> bool {
        matches!(
            self,
            PipelineError::Transport(TransportError::PublisherLost { .. })
                | PipelineError::Transport(TransportError::SubscriberDead { .. })
                | PipelineError::Transport(TransportError::Aborted { .. })
                | PipelineError::Transport(TransportError::PublisherFailed { .. })
        )
    }

    /// Order of the errors of a run, the root cause first: a stall (it caused the
    /// abort), a part's own error, then the echoes.
    fn rank(&self) -> u8 {
        match self {
            PipelineError::Stalled(_) => 0,
            e if e.is_echo() => 2,
            _ => 1,
        }
    }
}

/// The root cause among a run's errors; `None` when there was none, or when the run was
/// stopped by a signal and only echoes of the stop's abort came back.
fn root_cause(mut errors: Vec<PipelineError>, stop: &AtomicBool) -> Option<PipelineError> {
    errors.sort_by_key(PipelineError::rank);
    let first = errors.into_iter().next()?;
    (!(first.is_echo() && stop.load(Ordering::SeqCst))).then_some(first)
}

/// Names of the parts of an in-process run, as the watchdog reports them.
const READER: &str = "log reader";
const FLOW: &str = "flow stage";
const RIGIDITY: &str = "rigidity stage";
const POSE: &str = "pose stage";
const WRITER: &str = "output writer";

/// Channel settings of a run.
#[derive(Clone, Copy, Debug)]
pub struct GraphConfig {
    /// Offline (block, drop nothing) or live (bounded latency, drops counted).
    pub mode: Mode,
    /// Samples each subscriber buffers.
    pub depth: usize,
    /// Stall timeout and the graces of a stop (see [`monitor`]).
    pub deadlines: Deadlines,
}

impl GraphConfig {
    /// Offline: a few samples of slack between stages, publishers block beyond it.
    pub fn offline() -> Self {
        Self {
            mode: Mode::Offline,
            depth: 4,
            deadlines: Deadlines::default(),
        }
    }

    /// Live: a stage that falls behind loses the oldest samples (counted); `live`
    /// admits at most two pairs (four frames) at a time, which this depth holds.
    pub fn live() -> Self {
        Self {
            mode: Mode::Live,
            depth: 6,
            deadlines: Deadlines::default(),
        }
    }

    /// These settings with a stall timeout of `timeout`.
    pub fn with_stall_timeout(self, timeout: Duration) -> Self {
        Self {
            deadlines: Deadlines::with_stall_timeout(timeout),
            ..self
        }
    }

    /// The channel settings of every hop.
    pub fn channel(&self) -> ChannelConfig {
        match self.mode {
            Mode::Offline => ChannelConfig::offline(self.depth),
            Mode::Live => ChannelConfig::live(self.depth),
        }
    }
}

/// What one stage did: pairs, busy time, samples it missed.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageReport {
    /// Pairs it produced.
    pub pairs: u64,
    /// Time spent inside `process`, seconds.
    pub busy_s: f64,
    /// Input samples lost before it read them (live mode).
    pub dropped: u64,
    /// Pairs it could not form because a part was missing (live mode).
    pub skipped: u64,
}

/// Per-stage figures of a finished run.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunReport {
    /// The flow stage.
    pub flow: StageReport,
    /// The rigidity stage.
    pub rigidity: StageReport,
    /// The pose stage.
    pub pose: StageReport,
    /// The sink (pairs received; busy = writing).
    pub sink: StageReport,
}

impl RunReport {
    /// Samples lost anywhere in the graph.
    pub fn dropped(&self) -> u64 {
        self.flow.dropped + self.rigidity.dropped + self.pose.dropped + self.sink.dropped
    }
}

/// The source's handle: numbers and publishes frames.
pub struct FrameOutlet {
    publisher: Box<dyn Publisher<RgbdFrame>>,
    next_seq: u64,
    /// The reader's work clock (offline runs): busy between publishes.
    timer: Option<Timer>,
}

impl FrameOutlet {
    /// Publishes a frame as the next in the stream (overwriting its `seq`).
    pub fn publish(&mut self, mut frame: RgbdFrame) -> Result<(), TransportError> {
        frame.seq = self.next_seq;
        self.next_seq += 1;
        // Waiting for room downstream is not the reader's work.
        if let Some(t) = &self.timer {
            t.end();
        }
        let sent = self.publisher.send(&frame);
        if let Some(t) = &self.timer {
            t.begin(self.next_seq, frame.stamp_ns);
        }
        sent
    }

    /// A frame the source could not decode: the next frame does not pair with the last.
    pub fn skip(&mut self) {
        self.next_seq += 1;
    }

    /// Frames numbered so far (published and skipped).
    pub fn count(&self) -> u64 {
        self.next_seq
    }
}

/// Runs a stage that turns each pair of consecutive frames into one message.
fn pair_stage<M: super::wire::Wire>(
    frames: &mut dyn Subscriber<RgbdFrame>,
    out: &mut dyn Publisher<M>,
    timer: Option<&Timer>,
    mut process: impl FnMut(&RgbdFrame, &RgbdFrame) -> Result<M, StageError>,
) -> Result<StageReport, PipelineError> {
    let mut report = StageReport::default();
    let mut prev: Option<RgbdFrame> = None;
    let result = (|| loop {
        match frames.recv(POLL)? {
            Received::Item(frame) => {
                if let Some(f0) = prev.take() {
                    if f0.seq + 1 == frame.seq {
                        let started = Instant::now();
                        let msg = timed(timer, &f0, || process(&f0, &frame))?;
                        report.busy_s += started.elapsed().as_secs_f64();
                        out.send(&msg)?;
                        report.pairs += 1;
                    }
                }
                prev = Some(frame);
            }
            Received::End => return Ok(()),
            Received::Timeout => continue,
        }
    })();
    closed(out, result)?;
    report.dropped = frames.dropped();
    Ok(report)
}

/// Closes a stage's output however the stage ended: the end-of-stream marker after its
/// last message, or, when it failed, the marker that says so (the next stage finishes
/// what came before it, then ends with [`TransportError::PublisherFailed`], an echo of
/// this stage's own error). Dropping the publisher instead would lose, on iceoryx2, the
/// messages it had sent that the next stage had not read yet: pairs that could still be
/// finished.
fn closed<M: super::wire::Wire>(
    out: &mut dyn Publisher<M>,
    result: Result<(), PipelineError>,
) -> Result<(), PipelineError> {
    match result {
        Ok(()) => out.finish().map_err(PipelineError::from),
        Err(e) => {
            let _ = out.close_after_failure();
            Err(e)
        }
    }
}

/// Runs `work` on the pair of frame `f0` with `timer` (if any) running.
fn timed<T>(timer: Option<&Timer>, f0: &RgbdFrame, work: impl FnOnce() -> T) -> T {
    if let Some(t) = timer {
        t.begin(f0.seq, f0.stamp_ns);
    }
    let out = work();
    if let Some(t) = timer {
        t.end();
    }
    out
}

/// The flow stage's loop: frames in, [`FlowPairMsg`] out (`timer`: its watchdog clock).
pub fn run_flow_stage(
    stage: &mut FlowStage,
    frames: &mut dyn Subscriber<RgbdFrame>,
    out: &mut dyn Publisher<FlowPairMsg>,
    timer: Option<&Timer>,
) -> Result<StageReport, PipelineError> {
    pair_stage(frames, out, timer, |a, b| stage.process(a, b))
}

/// The rigidity stage's loop: frames in, [`RigidityMsg`] out.
pub fn run_rigidity_stage(
    stage: &mut RigidityStage,
    frames: &mut dyn Subscriber<RgbdFrame>,
    out: &mut dyn Publisher<RigidityMsg>,
    timer: Option<&Timer>,
) -> Result<StageReport, PipelineError> {
    pair_stage(frames, out, timer, |a, b| stage.process(a, b))
}

/// The next item of a subscriber, or `None` at the end of its stream.
fn next<M: super::wire::Wire>(sub: &mut dyn Subscriber<M>) -> Result<Option<M>, PipelineError> {
    next_or_idle(sub, || Ok::<(), PipelineError>(()))
}

/// [`next`], calling `idle` whenever a poll interval passes without a message.
fn next_or_idle<M: super::wire::Wire, E: Into<PipelineError>>(
    sub: &mut dyn Subscriber<M>,
    mut idle: impl FnMut() -> Result<(), E>,
) -> Result<Option<M>, PipelineError> {
    loop {
        match sub.recv(POLL)? {
            Received::Item(m) => return Ok(Some(m)),
            Received::End => return Ok(None),
            Received::Timeout => idle().map_err(Into::into)?,
        }
    }
}

/// The pose stage's loop: joins each flow message with the rigidity message and the two
/// frames of the same pair (by frame number), refines and composes.
pub fn run_pose_stage(
    stage: &mut PoseStage,
    frames: &mut dyn Subscriber<RgbdFrame>,
    flows: &mut dyn Subscriber<FlowPairMsg>,
    rigidities: &mut dyn Subscriber<RigidityMsg>,
    out: &mut dyn Publisher<PairMsg>,
    timer: Option<&Timer>,
) -> Result<StageReport, PipelineError> {
    let mut report = StageReport::default();
    let mut held: VecDeque<RgbdFrame> = VecDeque::new();
    let mut frames_done = false;
    let mut pending_rigidity: Option<RigidityMsg> = None;
    let result = (|| -> Result<(), PipelineError> {
        frames.connect()?;
        rigidities.connect()?;
        // While it waits for a flow, keep the late-read inputs connected (a publisher in
        // another process may appear at any time).
        while let Some(flow) = next_or_idle(flows, || -> Result<(), TransportError> {
            frames.connect()?;
            rigidities.connect()
        })? {
            let seq = flow.seq;
            // The rigidity of the same pair (earlier ones were lost with their flows).
            let mut rigidity = pending_rigidity.take();
            while rigidity.as_ref().is_none_or(|r| r.seq < seq) {
                match next(rigidities)? {
                    Some(r) => rigidity = Some(r),
                    None => {
                        rigidity = None;
                        break;
                    }
                }
            }
            let rigidity = match rigidity {
                Some(r) if r.seq == seq => r,
                other => {
                    // Live mode lost this pair's rigidity: skip the pair, keep what came.
                    pending_rigidity = other;
                    report.skipped += 1;
                    continue;
                }
            };
            // Frames seq and seq + 1.
            held.retain(|f| f.seq >= seq);
            while !frames_done && held.back().is_none_or(|f| f.seq < seq + 1) {
                match next(frames)? {
                    Some(f) if f.seq >= seq => held.push_back(f),
                    Some(_) => {}
                    None => frames_done = true,
                }
            }
            let f0 = held.iter().position(|f| f.seq == seq);
            let f1 = held.iter().position(|f| f.seq == seq + 1);
            let (Some(i0), Some(i1)) = (f0, f1) else {
                report.skipped += 1;
                continue;
            };
            let started = Instant::now();
            let msg = timed(timer, &held[i0], || {
                stage.process(&held[i0], &held[i1], flow, &rigidity)
            })?;
            report.busy_s += started.elapsed().as_secs_f64();
            out.send(&msg)?;
            report.pairs += 1;
        }
        Ok(())
    })();
    closed(out, result)?;
    report.dropped = frames.dropped() + flows.dropped() + rigidities.dropped();
    Ok(report)
}

/// Starts the source on its own thread: it publishes through a [`FrameOutlet`] until the
/// input ends or it should stop (signal, or `failed`), then ends the stream. `timer`
/// is the reader's watchdog clock (offline runs; a live source waits for its input).
fn spawn_source<'scope, 'env, S>(
    scope: &'scope std::thread::Scope<'scope, 'env>,
    frames_out: Box<dyn Publisher<RgbdFrame>>,
    stop: &'env AtomicBool,
    failed: &'env AtomicBool,
    timer: Option<Timer>,
    source: S,
) -> std::io::Result<std::thread::ScopedJoinHandle<'scope, Result<(), PipelineError>>>
where
    S: FnOnce(&mut FrameOutlet, &dyn Fn() -> bool) -> Result<(), PipelineError> + Send + 'scope,
{
    std::thread::Builder::new()
        .name("rigidflow-source".into())
        .spawn_scoped(scope, move || {
            if let Some(t) = &timer {
                t.begin(0, 0);
            }
            let mut outlet = FrameOutlet {
                publisher: frames_out,
                next_seq: 0,
                timer,
            };
            let should_stop = || stop.load(Ordering::SeqCst) || failed.load(Ordering::SeqCst);
            // The stream is closed however the source ended (see [`closed`]).
            let result = source(&mut outlet, &should_stop);
            let result = closed(outlet.publisher.as_mut(), result);
            if let Some(t) = &outlet.timer {
                t.end();
            }
            if result.is_err() {
                failed.store(true, Ordering::SeqCst);
            }
            result
        })
}

/// Hands every pair to `sink` in order until the stream ends.
fn sink_loop<K>(
    pairs: &mut dyn Subscriber<PairMsg>,
    sink: &mut K,
    timer: Option<&Timer>,
    idle: &mut dyn FnMut() -> Result<(), PipelineError>,
) -> (StageReport, Result<(), PipelineError>)
where
    K: FnMut(PairMsg) -> Result<(), PipelineError>,
{
    let mut report = StageReport::default();
    let result = (|| -> Result<(), PipelineError> {
        while let Some(pair) = next_or_idle(pairs, &mut *idle)? {
            let started = Instant::now();
            if let Some(t) = timer {
                t.begin(pair.pair_index, pair.stamp_ns);
            }
            let written = sink(pair);
            if let Some(t) = timer {
                t.end();
            }
            written?;
            report.busy_s += started.elapsed().as_secs_f64();
            report.pairs += 1;
        }
        Ok(())
    })();
    report.dropped = pairs.dropped();
    (report, result)
}

/// Waits for a scoped thread; a panic becomes [`PipelineError::Panicked`].
fn join<T>(
    handle: std::io::Result<std::thread::ScopedJoinHandle<'_, Result<T, PipelineError>>>,
    name: &'static str,
) -> Result<T, PipelineError> {
    match handle {
        Ok(h) => h.join().unwrap_or(Err(PipelineError::Panicked(name))),
        Err(e) => Err(PipelineError::Edge(format!(
            "starting the {name} thread: {e}"
        ))),
    }
}

/// A stage thread of an in-process run. Not scoped, so that a stage stuck in its work
/// after the run was aborted can be left behind: the output is still closed with every
/// finished pair and the process exits without it.
type StageThread = std::io::Result<std::thread::JoinHandle<Result<StageReport, PipelineError>>>;

/// Starts the thread of stage `name` that runs `work`; its failure sets `failed`.
fn spawn_stage(
    name: &'static str,
    failed: &Arc<AtomicBool>,
    work: impl FnOnce() -> Result<StageReport, PipelineError> + Send + 'static,
) -> (&'static str, StageThread) {
    let failed = failed.clone();
    let thread = std::thread::Builder::new()
        .name(format!("rigidflow-{name}"))
        .spawn(move || {
            let r = work();
            if r.is_err() {
                failed.store(true, Ordering::SeqCst);
            }
            r
        });
    (name, thread)
}

/// Waits for the stage threads: all of them, or, once the run was aborted, those that
/// end within a short while (a stuck one is reported and left behind).
fn join_stages(
    threads: Vec<(&'static str, StageThread)>,
    transport: &Transport,
) -> Vec<(&'static str, Result<StageReport, PipelineError>)> {
    const LEAVE_AFTER: Duration = Duration::from_millis(300);
    let mut aborted_at: Option<Instant> = None;
    loop {
        let pending = threads
            .iter()
            .any(|(_, t)| t.as_ref().is_ok_and(|h| !h.is_finished()));
        if !pending {
            break;
        }
        if transport.is_aborted() {
            let at = *aborted_at.get_or_insert_with(Instant::now);
            if at.elapsed() >= LEAVE_AFTER {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    threads
        .into_iter()
        .map(|(name, t)| {
            let r = match t {
                Ok(h) if h.is_finished() => h.join().unwrap_or(Err(PipelineError::Panicked(name))),
                // Left behind; it ends with the process.
                Ok(_) => Err(PipelineError::Stuck(name)),
                Err(e) => Err(PipelineError::Edge(format!(
                    "starting the {name} thread: {e}"
                ))),
            };
            (name, r)
        })
        .collect()
}

/// The three processing stages of a run.
pub struct Stages {
    /// Optical flow.
    pub flow: FlowStage,
    /// Rigidity and initial pose.
    pub rigidity: RigidityStage,
    /// Refinement and composition.
    pub pose: PoseStage,
}

/// Runs the whole graph in this process: the stages on their own threads, `source` on
/// another (it publishes frames through the [`FrameOutlet`] and returns when the input
/// ends or its `should_stop` says so: `stop` was set or a part failed), and `sink` on
/// the calling thread, which gets every pair in order. A watcher thread enforces
/// `cfg.deadlines` ([`monitor`]). Returns the per-stage report (also after a signal:
/// the pairs finished before it), or the root cause of a failure (a stall, or a stage
/// error rather than the "publisher lost" it caused downstream).
///
/// How every ending reaches every stage: a part that ends cleanly finishes its outputs
/// (end of stream); one that fails closes them with the failure marker ([`closed`]), and
/// its subscribers end with an echo of its error once they have finished what it sent;
/// one that panics or dies drops them, which its subscribers report as a lost
/// publisher. A stage that fails drops its inputs too, which unblocks the publishers
/// waiting for room in them. Any wait that still lasts past the graces is ended by the
/// transport's abort.
pub fn run_graph<S, K>(
    transport: &Transport,
    cfg: &GraphConfig,
    stages: Stages,
    stop: &AtomicBool,
    source: S,
    mut sink: K,
) -> Result<RunReport, PipelineError>
where
    S: FnOnce(&mut FrameOutlet, &dyn Fn() -> bool) -> Result<(), PipelineError> + Send,
    K: FnMut(PairMsg) -> Result<(), PipelineError>,
{
    let ch = cfg.channel();
    let Stages {
        flow,
        rigidity,
        pose,
    } = stages;
    // Every subscriber exists before any publisher sends (see transport's semantics).
    let mut flow_frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
    let mut rig_frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
    let mut pose_frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
    let mut pose_flows = transport.subscriber::<FlowPairMsg>(FLOWS, &ch)?;
    let mut pose_rigs = transport.subscriber::<RigidityMsg>(RIGIDITIES, &ch)?;
    let mut pairs = transport.subscriber::<PairMsg>(PAIRS, &ch)?;
    let mut flow_out = transport.publisher::<FlowPairMsg>(FLOWS, &ch)?;
    let mut rig_out = transport.publisher::<RigidityMsg>(RIGIDITIES, &ch)?;
    let mut pose_out = transport.publisher::<PairMsg>(PAIRS, &ch)?;
    let frames_out = transport.publisher::<RgbdFrame>(FRAMES, &ch)?;
    // Connect every subscriber to its publisher before anything is sent.
    flow_frames.connect()?;
    rig_frames.connect()?;
    pose_frames.connect()?;
    pose_flows.connect()?;
    pose_rigs.connect()?;
    pairs.connect()?;
    let failed = Arc::new(AtomicBool::new(false));
    let done = AtomicBool::new(false);
    let watched = RunMonitor::new(&[READER, FLOW, RIGIDITY, POSE, WRITER]);
    let clock = |part: &str| watched.clock(part);

    // Each thread owns its stage and ports, so a stage that ends in any way releases
    // its subscribers (the publishers upstream stop waiting for it), and one that
    // panics drops its publishers (the stages downstream see "publisher lost").
    let (mut stage, timer) = (flow, clock(FLOW));
    let flow_thread = spawn_stage("flow", &failed, move || {
        run_flow_stage(
            &mut stage,
            flow_frames.as_mut(),
            flow_out.as_mut(),
            timer.as_ref(),
        )
    });
    let (mut stage, timer) = (rigidity, clock(RIGIDITY));
    let rigidity_thread = spawn_stage("rigidity", &failed, move || {
        run_rigidity_stage(
            &mut stage,
            rig_frames.as_mut(),
            rig_out.as_mut(),
            timer.as_ref(),
        )
    });
    let (mut stage, timer) = (pose, clock(POSE));
    let pose_thread = spawn_stage("pose", &failed, move || {
        run_pose_stage(
            &mut stage,
            pose_frames.as_mut(),
            pose_flows.as_mut(),
            pose_rigs.as_mut(),
            pose_out.as_mut(),
            timer.as_ref(),
        )
    });
    let stage_threads = vec![flow_thread, rigidity_thread, pose_thread];
    let reader_timer = (cfg.mode == Mode::Offline).then(|| clock(READER)).flatten();
    let writer_timer = clock(WRITER);

    let flags = RunFlags {
        stop,
        failed: &failed,
        done: &done,
    };
    std::thread::scope(|scope| {
        let failed: &AtomicBool = &failed;
        let (watched, flags) = (&watched, &flags);
        let watcher =
            scope.spawn(move || monitor::watch(watched, transport, &cfg.deadlines, flags));
        let source_t = spawn_source(scope, frames_out, stop, failed, reader_timer, source);
        // The sink on this thread.
        let (sink_report, sink_result) = sink_loop(
            pairs.as_mut(),
            &mut sink,
            writer_timer.as_ref(),
            &mut || Ok(()),
        );
        if sink_result.is_err() {
            failed.store(true, Ordering::SeqCst);
        }
        // A failed sink leaves the pose stage blocked on a full channel: drop our end.
        drop(pairs);

        let source_r = join(source_t, "source");
        let stage_rs = join_stages(stage_threads, transport);
        done.store(true, Ordering::SeqCst);
        let _ = watcher.join();
        let mut errors: Vec<PipelineError> = watched
            .stall()
            .map(PipelineError::Stalled)
            .into_iter()
            .collect();
        let mut report = RunReport {
            sink: sink_report,
            ..RunReport::default()
        };
        errors.extend(source_r.err());
        for (name, r) in stage_rs {
            match (name, r) {
                ("flow", Ok(r)) => report.flow = r,
                ("rigidity", Ok(r)) => report.rigidity = r,
                (_, Ok(r)) => report.pose = r,
                (_, Err(e)) => errors.push(e),
            }
        }
        errors.extend(sink_result.err());
        match root_cause(errors, stop) {
            Some(e) => Err(e),
            None => Ok(report),
        }
    })
}

/// How long the multi-process layout waits for the other processes at start-up.
pub const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);

/// One stage of the graph, for the one-stage-per-process layout.
pub enum OneStage {
    /// Optical flow.
    Flow(FlowStage),
    /// Rigidity and initial pose.
    Rigidity(RigidityStage),
    /// Refinement and composition.
    Pose(Box<PoseStage>),
}

/// Waits until `sub`'s topic has a publisher, then connects to it.
fn connect_when_published<M: super::wire::Wire>(
    sub: &mut dyn Subscriber<M>,
    what: &str,
    stop: &AtomicBool,
) -> Result<(), PipelineError> {
    let started = Instant::now();
    while sub.publisher_count() == 0 {
        if stop.load(Ordering::SeqCst) {
            return Err(PipelineError::Edge(format!(
                "stopped while waiting for {what}"
            )));
        }
        if started.elapsed() > STARTUP_TIMEOUT {
            return Err(PipelineError::Edge(format!(
                "no publisher of {what} after {} s: is the rest of the run started?",
                STARTUP_TIMEOUT.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    sub.connect()?;
    Ok(())
}

/// Runs one stage against the services of a run whose other parts live in other
/// processes (`rigidflow stage`), watched like an in-process stage (its stall or a
/// signal's grace aborts it). Start-up order, which makes sure no sample is sent
/// before every subscriber is connected: subscribe to the inputs, wait for their
/// publishers and connect, then publish the output and wait for its subscriber.
pub fn run_one_stage(
    transport: &Transport,
    cfg: &GraphConfig,
    stage: OneStage,
    stop: &AtomicBool,
) -> Result<StageReport, PipelineError> {
    let ch = cfg.channel();
    let wait_out = |count: Result<(), TransportError>| count.map_err(PipelineError::from);
    let name = match stage {
        OneStage::Flow(_) => FLOW,
        OneStage::Rigidity(_) => RIGIDITY,
        OneStage::Pose(_) => POSE,
    };
    let watched = RunMonitor::new(&[name]);
    let timer = watched.clock(name);
    let (failed, done) = (AtomicBool::new(false), AtomicBool::new(false));
    let run = || match stage {
        OneStage::Flow(mut stage) => {
            let mut frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
            connect_when_published(frames.as_mut(), "frames", stop)?;
            let mut out = transport.publisher::<FlowPairMsg>(FLOWS, &ch)?;
            wait_out(out.wait_for_subscribers(1, STARTUP_TIMEOUT))?;
            run_flow_stage(&mut stage, frames.as_mut(), out.as_mut(), timer.as_ref())
        }
        OneStage::Rigidity(mut stage) => {
            let mut frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
            connect_when_published(frames.as_mut(), "frames", stop)?;
            let mut out = transport.publisher::<RigidityMsg>(RIGIDITIES, &ch)?;
            wait_out(out.wait_for_subscribers(1, STARTUP_TIMEOUT))?;
            run_rigidity_stage(&mut stage, frames.as_mut(), out.as_mut(), timer.as_ref())
        }
        OneStage::Pose(mut stage) => {
            let mut frames = transport.subscriber::<RgbdFrame>(FRAMES, &ch)?;
            let mut flows = transport.subscriber::<FlowPairMsg>(FLOWS, &ch)?;
            let mut rigs = transport.subscriber::<RigidityMsg>(RIGIDITIES, &ch)?;
            connect_when_published(frames.as_mut(), "frames", stop)?;
            connect_when_published(flows.as_mut(), "flows", stop)?;
            connect_when_published(rigs.as_mut(), "rigidities", stop)?;
            let mut out = transport.publisher::<PairMsg>(PAIRS, &ch)?;
            wait_out(out.wait_for_subscribers(1, STARTUP_TIMEOUT))?;
            run_pose_stage(
                &mut stage,
                frames.as_mut(),
                flows.as_mut(),
                rigs.as_mut(),
                out.as_mut(),
                timer.as_ref(),
            )
        }
    };
    let flags = RunFlags {
        stop,
        failed: &failed,
        done: &done,
    };
    std::thread::scope(|scope| {
        let (watched, flags) = (&watched, &flags);
        let watcher =
            scope.spawn(move || monitor::watch(watched, transport, &cfg.deadlines, flags));
        let result = run();
        done.store(true, Ordering::SeqCst);
        let _ = watcher.join();
        match (watched.stall(), result) {
            (Some(stall), _) => Err(PipelineError::Stalled(stall)),
            // Stopped by a signal, and aborted after its grace: not a failure.
            (None, Err(e)) if e.is_echo() && stop.load(Ordering::SeqCst) => {
                Ok(StageReport::default())
            }
            (None, result) => result,
        }
    })
}

/// The source and the sink of a run whose stages are other processes: publishes the
/// frames once every stage is connected (the pairs publisher exists only after the pose
/// stage connected its inputs, which exist only after theirs), and gets the pairs in
/// order. `alive` is polled while waiting (at start-up and between pairs), so a child
/// that dies is reported within a poll interval. The reader and the writer are watched
/// as in [`run_graph`]; each stage process watches its own stage.
pub fn run_edges<S, K>(
    transport: &Transport,
    cfg: &GraphConfig,
    stop: &AtomicBool,
    alive: &mut dyn FnMut() -> Result<(), PipelineError>,
    source: S,
    mut sink: K,
) -> Result<StageReport, PipelineError>
where
    S: FnOnce(&mut FrameOutlet, &dyn Fn() -> bool) -> Result<(), PipelineError> + Send,
    K: FnMut(PairMsg) -> Result<(), PipelineError>,
{
    let ch = cfg.channel();
    let mut pairs = transport.subscriber::<PairMsg>(PAIRS, &ch)?;
    let frames_out = transport.publisher::<RgbdFrame>(FRAMES, &ch)?;
    let started = Instant::now();
    while pairs.publisher_count() == 0 || frames_out.subscriber_count()? < 3 {
        alive()?;
        if stop.load(Ordering::SeqCst) || started.elapsed() > STARTUP_TIMEOUT {
            return Err(PipelineError::Edge(
                "the stage processes did not connect (stopped or timed out)".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    pairs.connect()?;
    let (failed, done) = (AtomicBool::new(false), AtomicBool::new(false));
    let watched = RunMonitor::new(&[READER, WRITER]);
    let (reader_timer, writer_timer) = (watched.clock(READER), watched.clock(WRITER));
    let flags = RunFlags {
        stop,
        failed: &failed,
        done: &done,
    };
    std::thread::scope(|scope| {
        let (watched, flags) = (&watched, &flags);
        let watcher =
            scope.spawn(move || monitor::watch(watched, transport, &cfg.deadlines, flags));
        let source_t = spawn_source(scope, frames_out, stop, &failed, reader_timer, source);
        // A stage process that dies is noticed while the sink waits, not only when the
        // pairs stop (its peers may be blocked on it and never end their streams).
        let (report, sink_result) =
            sink_loop(pairs.as_mut(), &mut sink, writer_timer.as_ref(), alive);
        if sink_result.is_err() {
            failed.store(true, Ordering::SeqCst);
        }
        drop(pairs);
        let source_r = join(source_t, "source");
        done.store(true, Ordering::SeqCst);
        let _ = watcher.join();
        let errors: Vec<PipelineError> = watched
            .stall()
            .map(PipelineError::Stalled)
            .into_iter()
            .chain(source_r.err())
            .chain(sink_result.err())
            .collect();
        match root_cause(errors, stop) {
            Some(e) => Err(e),
            None => Ok(report),
        }
    })
}
