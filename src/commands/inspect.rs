//! `rigidflow inspect FILE`: what a log holds and which RGB-D stream rigidflow would use.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;

use super::Outcome;
use crate::cli::InspectArgs;
use crate::log::discovery::RgbdStreams;
use crate::log::scan::{self, LogScan};
use crate::log::{LogReader, ReadMode, RgbdOptions};

/// Runs `inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<Outcome> {
    inspect_file(&args.file, None, &args.stream.options(None))
}

/// Prints the report for `path` on stdout; damage is reported on stderr.
/// `display_name` replaces the path in the report (for the built-in sample).
pub fn inspect_file(
    path: &Path,
    display_name: Option<&Path>,
    options: &RgbdOptions,
) -> anyhow::Result<Outcome> {
    let reader = LogReader::open(path)?;
    let bar = super::progress_bar(reader.message_count_hint().unwrap_or(0), "scanning");
    let scan = scan::scan(&reader, |n| bar.set_position(n))?;
    bar.finish_and_clear();
    let streams = scan.rgbd_streams(path, options).map_err(|e| match e {
        crate::log::LogError::Content { detail, .. } => detail,
        other => other.to_string(),
    });
    if scan.messages_read == 0 {
        if let Some(err) = scan.damage {
            return Err(err).context("no message could be read");
        }
    }
    let report = render(
        display_name.unwrap_or(path),
        &reader,
        &scan,
        streams.as_ref().map_err(|e| e.clone()),
    );
    print!("{report}");
    match crate::outputs::Provenance::read(&reader) {
        Ok(Some(p)) => print!("{}", render_provenance(&p)),
        Ok(None) => {}
        Err(e) => eprintln!("rigidflow: the provenance record cannot be read: {e}"),
    }
    let skipped = super::report_unreadable(&scan);
    if let Some(err) = scan.damage {
        if scan.messages_read == 0 {
            return Err(err).context("no message could be read");
        }
        eprintln!("rigidflow: data loss: {err}");
        eprintln!(
            "rigidflow: read {} messages ({} of {} bytes) before the damage; the report covers those",
            scan.messages_read,
            scan.bytes_read,
            reader.file_len()
        );
        return Ok(Outcome::DataLoss);
    }
    if skipped {
        return Ok(Outcome::DataLoss);
    }
    Ok(Outcome::Complete)
}

/// The provenance record of an output (`process`, `live`), one key a line.
fn render_provenance(p: &crate::outputs::Provenance) -> String {
    let width = p.entries().keys().map(|k| k.len()).max().unwrap_or(0);
    let mut out = format!(
        "provenance: metadata record {:?}\n",
        crate::outputs::provenance::RECORD
    );
    for (k, v) in p.entries() {
        let _ = writeln!(out, "  {k:<width$}  {v}");
    }
    out
}

fn fmt_stamp(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// The report text (stdout).
pub fn render(
    name: &Path,
    reader: &LogReader,
    scan: &LogScan,
    streams: Result<&RgbdStreams, String>,
) -> String {
    let mut out = String::new();
    let mode = match scan.mode {
        ReadMode::Indexed => "indexed (read through the summary)".to_string(),
        ReadMode::Linear => match reader.summary_error() {
            Some(e) => format!("linear scan (summary unreadable: {e})"),
            None if reader.summary().is_none() => "linear scan (no summary)".to_string(),
            None => "linear scan (no chunk index)".to_string(),
        },
    };
    let _ = writeln!(out, "file:     {}", name.display());
    let _ = writeln!(out, "size:     {} bytes, {mode}", reader.file_len());
    let span = scan
        .topics
        .iter()
        .filter_map(|t| t.log_time_range_ns)
        .fold(None, |acc: Option<(u64, u64)>, (a, b)| {
            Some(acc.map_or((a, b), |(x, y)| (x.min(a), y.max(b))))
        });
    match span {
        Some((a, b)) => {
            let _ = writeln!(
                out,
                "messages: {} from {} to {} ({:.3} s)",
                scan.messages_read,
                fmt_stamp(a),
                fmt_stamp(b),
                (b - a) as f64 * 1e-9
            );
        }
        None => {
            let _ = writeln!(out, "messages: {}", scan.messages_read);
        }
    }
    let _ = writeln!(out, "topics:   {}", scan.topics.len());
    let tw = scan
        .topics
        .iter()
        .map(|t| t.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let sw = scan
        .topics
        .iter()
        .map(|t| t.schema.len())
        .max()
        .unwrap_or(6)
        .max(6);
    let _ = writeln!(
        out,
        "  {:tw$}  {:sw$}  {:>8}  {:>9}  {:14}  image",
        "topic", "schema", "messages", "rate", "encoding"
    );
    for t in &scan.topics {
        let rate = t
            .rate_hz()
            .map_or_else(|| "-".to_string(), |r| format!("{r:.2} Hz"));
        let size = t
            .image_size
            .map_or_else(String::new, |(w, h)| format!("{w}×{h}"));
        let enc = t.image_encoding.clone().unwrap_or_default();
        let _ = writeln!(
            out,
            "  {:tw$}  {:sw$}  {:>8}  {:>9}  {:14}  {}",
            t.topic, t.schema, t.message_count, rate, enc, size
        );
    }
    match streams {
        Ok(s) => {
            let _ = writeln!(out, "RGB-D stream:");
            let _ = writeln!(out, "  colour       {} ({})", s.color_topic, s.color_schema);
            let _ = writeln!(out, "  depth        {} ({})", s.depth_topic, s.depth_schema);
            let _ = writeln!(
                out,
                "  camera info  {}",
                s.camera_info_topic
                    .as_deref()
                    .unwrap_or("(given on the command line)")
            );
            let max_dt = s
                .pairs
                .iter()
                .map(|p| p.color_stamp_ns.abs_diff(p.depth_stamp_ns))
                .max()
                .unwrap_or(0);
            let _ = writeln!(
                out,
                "  pairs        {} (largest colour-depth |Δt| {:.3} ms); unpaired: {} colour, {} depth",
                s.pairs.len(),
                max_dt as f64 * 1e-6,
                s.unpaired_color,
                s.unpaired_depth
            );
            let colours = scan.color_candidates().len();
            let depths = scan.depth_candidates().len();
            if colours > 1 || depths > 1 {
                let _ = writeln!(
                    out,
                    "  ({colours} colour and {depths} depth topics in the log; choose others with --color-topic/--depth-topic)"
                );
            }
        }
        Err(e) => {
            let _ = writeln!(out, "RGB-D stream: none: {e}.");
        }
    }
    if !scan.transforms.is_empty() || scan.invalid_transforms > 0 {
        let _ = writeln!(
            out,
            "transforms: {} on tf topics{}",
            scan.transforms.len(),
            if scan.invalid_transforms > 0 {
                format!(
                    " ({} with a non-unit rotation skipped)",
                    scan.invalid_transforms
                )
            } else {
                String::new()
            }
        );
    }
    out
}
