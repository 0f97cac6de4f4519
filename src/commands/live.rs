//! `rigidflow live`: the stage graph fed in real time, with live channels (bounded
//! latency: a stage that falls behind loses the oldest samples, counted; nothing queues
//! without bound). Frames come from a recorded log replayed at its own rate
//! (`--from IN.mcap --realtime`) or from another process publishing `RgbdFrame` samples
//! on the iceoryx2 service `rigidflow/<RUN_ID>/input/frame` (`--listen`, see
//! examples/live_publisher.rs). Results go out on `rigidflow/<RUN_ID>/pairs/pair` for
//! other processes (examples/live_subscriber.rs) and, with `-o`, into an MCAP. The
//! per-pair end-to-end latency (frame t+1 available → pair result out) is reported as
//! p50/p99 on stdout at the end; it is wall-clock, so it is printed, never recorded.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::Context;

use super::Outcome;
use crate::app::frames::{color_frame_id, KeptFrames};
use crate::app::provenance::{planned_provenance, InputHash};
use crate::app::stages::{build_stages, stages_without_log};
use crate::app::{edge, interrupt_flag, pair_record, set_threads};
use crate::cli::{LiveArgs, TransportArg};
use crate::frame::RgbdFrame;
use crate::log::discovery::scan_input;
use crate::log::rgbd::RgbdReader;
use crate::log::{LogError, LogReader, LogWriter};
use crate::pipeline::graph::{self, FrameOutlet, GraphConfig};
use crate::pipeline::messages::PairMsg;
use crate::pipeline::transport::{Received, Transport, TransportError};

/// Topic on which `--listen` takes frames from another process.
pub const INPUT: &str = "input";

/// Runs `live`.
pub fn run(args: &LiveArgs) -> anyhow::Result<Outcome> {
    let stop = interrupt_flag()?;
    let p = &args.pipeline;
    set_threads(p.threads)?;
    let transport = if args.listen || p.transport == TransportArg::Iceoryx2 {
        Transport::iceoryx2(&args.run_id).context("opening the iceoryx2 services of the run")?
    } else {
        Transport::local()
    };
    let cfg = GraphConfig::live().with_stall_timeout(p.stall_timeout());
    let from = match (&args.from, args.listen) {
        (Some(path), _) => Some(path.clone()),
        (None, false) => {
            let path = crate::app::sample::write_sample()?;
            eprintln!(
                "rigidflow: no --from or --listen; replaying the built-in sample in real time"
            );
            Some(path)
        }
        (None, true) => None,
    };
    let realtime = args.realtime || args.from.is_none();
    let reader = from.as_deref().map(LogReader::open).transpose()?;
    let options = args.stream.options(args.intrinsics.get());
    let scanned = reader
        .as_ref()
        .map(|r| scan_input(r, &options, |_| {}))
        .transpose()?;
    let streams = match (&scanned, &from) {
        (Some(log), Some(path)) => Some(log.rgbd_streams(path, &options)?),
        _ => None,
    };
    let (stages, sources) = match (&reader, &scanned, &from) {
        (Some(r), Some(log), Some(path)) => build_stages(p, r, log, path)?,
        _ => stages_without_log(p)?,
    };
    let mut recorder = crate::viz::BackgroundRecorder::start(&args.viz.options(), "rigidflow")?;
    let mut provenance = planned_provenance(
        "live",
        p,
        [
            args.stream.to_cli_args(),
            args.intrinsics.to_cli_args(),
            vec![
                "--compression".into(),
                crate::cli::value_name(&args.compression),
                "--pairs-in-flight".into(),
                args.pairs_in_flight.to_string(),
            ],
            if args.realtime {
                vec!["--realtime".into()]
            } else {
                vec![]
            },
        ]
        .concat(),
    )?;
    let frame_id = match (&scanned, &streams) {
        (Some(log), Some(streams)) => color_frame_id(log, streams),
        _ => crate::import::CAMERA_FRAME.to_string(),
    };
    let input_hash = match (&from, args.output.is_some()) {
        (Some(path), true) => Some(InputHash::start(path, &stop)),
        (None, _) => {
            provenance.set(
                crate::outputs::provenance::keys::INPUT,
                format!("listen:{}", args.run_id),
            );
            None
        }
        (Some(_), false) => None,
    };
    let mut writer = args
        .output
        .as_deref()
        .map(|o| LogWriter::create_dropping_cache(o, args.compression.into()))
        .transpose()?
        .map(|w| {
            crate::outputs::PairWriter::new(
                w,
                p.outputs.clone(),
                &frame_id,
                p.point_stride.map(usize::from),
                sources,
                provenance,
            )
        });
    let kept_frames =
        KeptFrames::new(recorder.is_some() || writer.as_ref().is_some_and(|w| w.needs_frames()));

    // When each frame became available, by stamp: the start of its pair's latency.
    let available: Mutex<HashMap<u64, Instant>> = Mutex::new(HashMap::new());
    // Pairs admitted and not yet out, by the stamp of their frame t+1.
    let in_flight: Mutex<HashMap<u64, Instant>> = Mutex::new(HashMap::new());
    let mut latencies_ms: Vec<f64> = Vec::new();
    let mut frames_in = 0u64;
    let mut publishers_lost = 0u64;
    let started = Instant::now();
    let listen_transport = transport.clone();
    let mut admission = Admission::default();
    let source = |outlet: &mut FrameOutlet, should_stop: &dyn Fn() -> bool| {
        // `new_stream`: the frame is the first of a new publisher's stream.
        let mut publish = |outlet: &mut FrameOutlet, frame: RgbdFrame, new_stream: bool| {
            let now = Instant::now();
            if let Ok(mut a) = available.lock() {
                a.insert(frame.stamp_ns, now);
            }
            frames_in += 1;
            kept_frames.keep(&frame);
            let busy = in_flight.lock().map(|mut f| {
                // A pair that has not come back within the timeout was lost on the way.
                f.retain(|_, t: &mut Instant| now.duration_since(*t) < LOST_AFTER);
                f.len() >= usize::from(args.pairs_in_flight)
            });
            if new_stream {
                admission.new_stream(outlet);
            }
            admission.offer(outlet, frame, busy.unwrap_or(false), |stamp| {
                if let Ok(mut f) = in_flight.lock() {
                    f.insert(stamp, now);
                }
            })
        };
        match (&reader, &streams) {
            (Some(reader), Some(streams)) => {
                let mut clock: Option<(Instant, u64)> = None;
                for item in RgbdReader::new(reader, streams).map_err(edge)? {
                    if should_stop() {
                        break;
                    }
                    let frame = match item {
                        Ok(f) => f,
                        Err(e @ LogError::Damaged { .. }) => return Err(edge(e)),
                        Err(e) => {
                            eprintln!("rigidflow: skipping a frame: {e}");
                            outlet.skip();
                            continue;
                        }
                    };
                    if realtime {
                        let (t0, s0) = *clock.get_or_insert((Instant::now(), frame.stamp_ns));
                        let due = t0 + Duration::from_nanos(frame.stamp_ns.saturating_sub(s0));
                        if let Some(wait) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(wait);
                        }
                    }
                    publish(outlet, frame, false)?;
                }
            }
            _ => {
                let subscribe = || listen_transport.subscriber::<RgbdFrame>(INPUT, &cfg.channel());
                let mut input = subscribe()?;
                let mut new_stream = false;
                eprintln!(
                    "rigidflow: listening on rigidflow/{}/{INPUT}/frame",
                    args.run_id
                );
                loop {
                    if should_stop() {
                        break;
                    }
                    match input.recv(Duration::from_millis(50)) {
                        Ok(Received::Item(frame)) => {
                            publish(outlet, frame, std::mem::take(&mut new_stream))?
                        }
                        // The publisher finished its stream: the run is over.
                        Ok(Received::End) => break,
                        Ok(Received::Timeout) => {}
                        // A publisher that died (a camera driver restarted): wait for
                        // the next one. Its first frame does not pair with the last.
                        Err(TransportError::PublisherLost { .. }) => {
                            publishers_lost += 1;
                            eprintln!(
                                "rigidflow: the publisher of rigidflow/{}/{INPUT}/frame went away without finishing; waiting for a new one",
                                args.run_id
                            );
                            new_stream = true;
                            // The old stream's pairs no longer hold the door (the new
                            // one's stamps may even run below theirs).
                            if let Ok(mut f) = in_flight.lock() {
                                f.clear();
                            }
                            input = subscribe()?;
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
            }
        }
        Ok(())
    };
    let sink = |pair: PairMsg| {
        let now = Instant::now();
        if let Ok(mut f) = in_flight.lock() {
            f.retain(|&stamp, _| stamp > pair.stamp_next_ns);
        }
        let t = available.lock().ok().and_then(|mut a| {
            a.retain(|&stamp, _| stamp >= pair.stamp_ns);
            a.get(&pair.stamp_next_ns).copied()
        });
        if let Some(t) = t {
            latencies_ms.push(now.duration_since(t).as_secs_f64() * 1e3);
        }
        let frame0 = kept_frames.take(pair.stamp_ns);
        if let Some(w) = writer.as_mut() {
            w.write(&pair, frame0.as_ref()).map_err(edge)?;
        }
        if let Some(rec) = recorder.as_mut() {
            let latency = vec![("latency", latencies_ms.last().copied().unwrap_or(f64::NAN))];
            rec.log_pair(pair_record(pair, frame0, latency))
                .map_err(edge)?;
        }
        Ok(())
    };
    let result = graph::run_graph(&transport, &cfg, stages, &stop, source, sink);
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            if let Some(w) = writer {
                w.abandon();
            }
            if let Some(rec) = recorder {
                rec.abandon();
            }
            return Err(e).context("live run");
        }
    };
    if let Some(mut w) = writer {
        if let (Some(hash), Some(path)) = (input_hash, &from) {
            hash.record(path, w.provenance_mut());
        }
        w.finish(if stop.load(Ordering::SeqCst) {
            "incomplete: interrupted"
        } else {
            crate::outputs::provenance::COMPLETE
        })?;
    }
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    latencies_ms.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        if latencies_ms.is_empty() {
            f64::NAN
        } else {
            latencies_ms[((latencies_ms.len() - 1) as f64 * q).round() as usize]
        }
    };
    let possible = frames_in.saturating_sub(1);
    println!(
        "live: {} of {possible} pairs in {elapsed:.1} s ({:.1} pairs/s); {} pairs not formed while the pipeline was busy ({} frames dropped at the door), {} samples lost between stages, {} pairs skipped; latency p50 {:.1} ms, p99 {:.1} ms; {publishers_lost} publishers lost",
        report.sink.pairs,
        report.sink.pairs as f64 / elapsed.max(1e-9),
        admission.pairs_not_formed,
        admission.dropped,
        report.dropped(),
        report.flow.skipped + report.rigidity.skipped + report.pose.skipped,
        pct(0.5),
        pct(0.99),
    );
    if stop.load(Ordering::SeqCst) {
        return Ok(Outcome::DataLoss);
    }
    Ok(Outcome::Complete)
}

/// An admitted pair that has not come out after this long counts as lost.
const LOST_AFTER: Duration = Duration::from_secs(2);

/// Admission control at the source: a frame enters the graph only while fewer than
/// `--pairs-in-flight` pairs are in it, so every stage works on the same pairs and
/// latency stays bounded; a frame that arrives while the graph is busy waits as the
/// start of the next pair and is dropped (counted) when a newer one replaces it.
#[derive(Default)]
struct Admission {
    /// The newest frame not let in yet.
    pending: Option<RgbdFrame>,
    /// The last frame let in is the one just before the next (a pair can form).
    chain_open: bool,
    /// Frames that never entered the graph.
    dropped: u64,
    /// Pairs that could not form because a frame waited or was dropped (each wait breaks
    /// the pair before it, each drop the pair it would have started).
    pairs_not_formed: u64,
}

impl Admission {
    /// The next frame starts a new stream (its publisher replaced one that died): it does
    /// not pair with the last, and a frame of the old stream still waiting is dropped.
    fn new_stream(&mut self, outlet: &mut FrameOutlet) {
        if self.pending.take().is_some() {
            self.dropped += 1;
        }
        self.chain_open = false;
        outlet.skip();
    }

    /// Offers the newest frame; `admitted(stamp_next_ns)` is called for a pair let in.
    fn offer(
        &mut self,
        outlet: &mut FrameOutlet,
        frame: RgbdFrame,
        busy: bool,
        admitted: impl FnOnce(u64),
    ) -> Result<(), crate::pipeline::transport::TransportError> {
        if busy {
            if self.pending.replace(frame).is_some() {
                self.dropped += 1;
                self.pairs_not_formed += 1;
            } else if self.chain_open {
                self.pairs_not_formed += 1;
            }
            self.chain_open = false;
            return Ok(());
        }
        if let Some(start) = self.pending.take() {
            // A new chain: frame t is the one that waited, frame t+1 the new one.
            outlet.skip();
            outlet.publish(start)?;
            self.chain_open = true;
        }
        let stamp = frame.stamp_ns;
        outlet.publish(frame)?;
        if self.chain_open {
            admitted(stamp);
        }
        self.chain_open = true;
        Ok(())
    }
}
