//! `rigidflow process [IN.mcap] -o OUT.mcap`: every consecutive frame pair through the
//! stage graph (src/pipeline/graph.rs: flow and rigidity concurrently, then pose and
//! composition), written as the `/rigidflow/*` topics of ARCHITECTURE.md, one message per
//! pair stamped with frame t's header stamp. Offline: nothing is dropped, and the output is
//! byte-identical whatever the transport or thread count. SIGINT/SIGTERM stop reading,
//! finish the pairs in flight and close the output with its index (exit 3) within the
//! watchdog's graces (src/pipeline/monitor.rs: 2 s); a second signal exits at once.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::app::frames::{color_frame_id, KeptFrames};
use crate::app::processes::run_in_processes;
use crate::app::provenance::{planned_provenance, InputHash};
use crate::app::stages::build_stages;
use crate::app::{edge, interrupt_flag, open_transport, pair_record, set_threads};
use crate::cli::ProcessArgs;
use crate::log::discovery::scan_input;
use crate::log::rgbd::RgbdReader;
use crate::log::{LogError, LogReader, LogWriter};
use crate::outputs::{provenance, PairWriter, Provenance};
use crate::pipeline::graph::{self, GraphConfig, PipelineError, RunReport};
use crate::pipeline::messages::PairMsg;

/// Runs `process`.
pub fn run(args: &ProcessArgs) -> anyhow::Result<Outcome> {
    let input = match &args.input {
        Some(p) => p.clone(),
        None => {
            let p = crate::app::sample::write_sample()?;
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

    let mut recorder = crate::viz::BackgroundRecorder::start(&args.viz.options(), "rigidflow")?;
    let frame_id = color_frame_id(&log, &streams);
    let mut writer = PairWriter::new(
        LogWriter::create_dropping_cache(&output, args.compression.into())?,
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
            rec.log_pair(pair_record(pair, frame0, ms)).map_err(edge)?;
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

/// `IN.rigidflow.mcap` beside the input.
fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    input.with_file_name(format!("{stem}.rigidflow.mcap"))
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

/// Why `output` needs no new run for `planned`, if it does not: it is a finished log whose
/// provenance is a complete run with the same settings and input.
fn already_done(output: &Path, planned: &Provenance) -> Option<&'static str> {
    let reader = LogReader::open(output).ok()?;
    let found = Provenance::read(&reader).ok()??;
    found
        .is_complete_run_of(planned)
        .then_some("already holds a complete run of this input with these settings")
}
