//! `rigidflow view OUT.mcap [--input IN.mcap] [--rrd OUT.rrd | --connect[=URL] | --spawn]`:
//! turns a rigidflow output log (the `/rigidflow/*` topics of ARCHITECTURE.md, one message
//! per topic and pair, stamped with frame t's stamp) into the Rerun recording that
//! `process --rrd` writes (`crate::viz`), afterwards. With `--input` (the log `process`
//! read) frame t's colour, depth and intrinsics are added, so the frustum, the point
//! cloud and the scene-flow arrows appear; without it the images, trajectory and stats.
//! Without a sink flag it writes OUT.rrd beside OUT.mcap.

use std::path::Path;

use anyhow::Context;

use super::Outcome;
use crate::cli::ViewArgs;
use crate::frame::RgbdFrame;
use crate::log::discovery::scan_input;
use crate::log::rgbd::RgbdReader;
use crate::log::{LogError, LogReader};
use crate::outputs::read::{stats_count, OutputPairs};
use crate::viz::{PairView, Recorder};

/// Runs `view`.
pub fn run(args: &ViewArgs) -> anyhow::Result<Outcome> {
    let mut viz = args.viz.options();
    if !viz.wants_recording() {
        viz.rrd = Some(args.output.with_extension("rrd"));
    }
    let out_reader = LogReader::open(&args.output)?;
    let pairs_total = stats_count(&out_reader);
    let mut pairs = OutputPairs::new(&out_reader)?;
    let absent = pairs.absent_fields();
    if !absent.is_empty() {
        eprintln!(
            "rigidflow: {} has no {} (not among its --outputs): those views stay empty; `process --outputs all` writes them",
            args.output.display(),
            absent.join(", ")
        );
    }

    let input = match &args.input {
        Some(path) => {
            let reader = LogReader::open(path)?;
            let options = args.stream.options(None);
            let log = scan_input(&reader, &options, |_| {})?;
            if log.messages_read == 0 {
                if let Some(e) = log.damage {
                    return Err(e).context("no message of the input log could be read");
                }
            }
            let streams = log.rgbd_streams(path, &options)?;
            Some((reader, streams, log.damage))
        }
        None => None,
    };
    let mut data_loss: Vec<String> = Vec::new();
    let mut frames = match &input {
        Some((reader, streams, damage)) => {
            if let Some(e) = damage {
                data_loss.push(e.to_string());
            }
            Some(InputFrames::new(RgbdReader::new(reader, streams)?))
        }
        None => None,
    };

    let mut recorder = Recorder::open(&viz, "rigidflow")?.context("no Rerun output was chosen")?;
    let bar = super::progress_bar(pairs_total, "pairs");
    let mut logged = 0u64;
    let result = (|| -> anyhow::Result<()> {
        while let Some(pair) = pairs.next_pair(&mut data_loss)? {
            let frame0 = match &mut frames {
                Some(frames) => {
                    let f = frames.frame_at(pair.stamp0_ns, &mut data_loss, |m| {
                        bar.suspend(|| eprintln!("rigidflow: {m}"))
                    })?;
                    if f.is_none() {
                        anyhow::bail!(
                            "{}: no RGB-D frame stamped {} for pair {} of {}: is it the log {} was made from?",
                            args.input.as_deref().unwrap_or(Path::new("")).display(),
                            pair.stamp0_ns,
                            pair.pair_index,
                            args.output.display(),
                            args.output.display()
                        );
                    }
                    f
                }
                None => None,
            };
            let view = PairView {
                pair_index: pair.pair_index,
                stamp0_ns: pair.stamp0_ns,
                stamp1_ns: pair.stamp1_ns,
                frame0: frame0.as_ref(),
                optical_flow: &pair.optical_flow,
                result: &pair.result,
                stage_ms: &[],
            };
            recorder.log_pair(&view).with_context(|| {
                format!(
                    "{}: pair {} (stamp {})",
                    args.output.display(),
                    pair.pair_index,
                    pair.stamp0_ns
                )
            })?;
            logged += 1;
            bar.inc(1);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    let result = result.and_then(|()| {
        if logged == 0 {
            anyhow::bail!(
                "{}: no complete pair on the /rigidflow/* topics{}: is it an output log of `rigidflow process`?",
                args.output.display(),
                incomplete_note(&pairs)
            );
        }
        Ok(())
    });
    if let Err(e) = result {
        recorder.abandon();
        return Err(e);
    }
    let gaps = recorder.trajectory_gaps();
    recorder.finish()?;
    let target = match (&viz.rrd, &viz.connect) {
        (Some(p), _) => p.display().to_string(),
        (None, Some(url)) => url.clone(),
        (None, None) => "the spawned viewer".to_string(),
    };
    println!("wrote {target}: {logged} pairs");
    if gaps > 0 {
        eprintln!(
            "rigidflow: {gaps} pair(s) do not start where the previous one ended (skipped frames); the trajectory keeps the last pose there"
        );
    }
    for (stamp, missing) in pairs.incomplete() {
        data_loss.push(format!(
            "{}: the pair at stamp {stamp} lacks {}",
            args.output.display(),
            missing.join(", ")
        ));
    }
    if data_loss.is_empty() {
        Ok(Outcome::Complete)
    } else {
        for why in &data_loss {
            eprintln!("rigidflow: data loss: {why}");
        }
        Ok(Outcome::DataLoss)
    }
}

fn incomplete_note(pairs: &OutputPairs) -> String {
    match pairs.incomplete().first() {
        Some((stamp, missing)) => {
            format!(" (the first at stamp {stamp} lacks {})", missing.join(", "))
        }
        None => String::new(),
    }
}

/// Frames of the input log, looked up by stamp in increasing order.
struct InputFrames<'a> {
    frames: RgbdReader<'a>,
    pending: Option<RgbdFrame>,
    done: bool,
}

impl<'a> InputFrames<'a> {
    fn new(frames: RgbdReader<'a>) -> Self {
        Self {
            frames,
            pending: None,
            done: false,
        }
    }

    /// The frame stamped `stamp_ns`, skipping earlier ones; `None` when the input has
    /// none (or is past it). Frames that cannot be decoded are reported through `warn`
    /// and skipped, as `process` skips them; damage ends the input (added to `data_loss`).
    fn frame_at(
        &mut self,
        stamp_ns: u64,
        data_loss: &mut Vec<String>,
        mut warn: impl FnMut(String),
    ) -> Result<Option<RgbdFrame>, LogError> {
        loop {
            if let Some(f) = &self.pending {
                if f.stamp_ns == stamp_ns {
                    return Ok(self.pending.take());
                }
                if f.stamp_ns > stamp_ns {
                    return Ok(None);
                }
            }
            if self.done {
                return Ok(None);
            }
            match self.frames.next() {
                None => self.done = true,
                Some(Ok(f)) => self.pending = Some(f),
                Some(Err(e @ LogError::Damaged { .. })) => {
                    data_loss.push(e.to_string());
                    self.done = true;
                }
                Some(Err(e)) => warn(format!("skipping an input frame: {e}")),
            }
        }
    }
}
