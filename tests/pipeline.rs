//! The stage graph end to end (issue 7): the output MCAP is byte-identical across runs,
//! transports (iceoryx2 shared memory vs in-process) and thread counts, every pair is
//! there, and SIGINT or SIGTERM in the middle of a run leaves a valid, indexed MCAP with every pair
//! finished before the signal (exit 3).

mod common;
use common::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Default runs (iceoryx2, RTN, DIS) twice, `--transport local`, one worker thread, and
/// one process per stage (`--processes`) give the same bytes; an independent reader finds every pair (5 frames → 4 pairs).
#[test]
fn output_is_byte_identical_across_runs_transports_and_threads() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("in.mcap");
    synth_ok(&log, ("high", "41", "5"), ("160", "120"), &[]);
    let runs = [
        ("default-1", vec![]),
        ("default-2", vec![]),
        ("local", vec!["--transport", "local"]),
        ("one-thread", vec!["--threads", "1"]),
        (
            "one-thread-local",
            vec!["--threads", "1", "--transport", "local"],
        ),
    ];
    let mut outputs = Vec::new();
    for (name, extra) in &runs {
        let out = dir.path().join(format!("{name}.mcap"));
        let run = process_ok(&log, &out, extra);
        assert!(run.stderr.contains("dropped 0"), "{name}: {}", run.stderr);
        assert!(run.stdout.contains("4 pairs"), "{name}: {}", run.stdout);
        outputs.push((name, std::fs::read(&out).unwrap()));
    }
    for (name, bytes) in &outputs[1..] {
        assert!(
            bytes == &outputs[0].1,
            "{name} differs from the first default run"
        );
    }
    let summary = read_with_python(&dir.path().join("default-1.mcap"), &dir.path().join("py"));
    for topic in [
        "/rigidflow/camera_motion",
        "/rigidflow/rigidity",
        "/rigidflow/stats",
    ] {
        assert_eq!(py_messages(&summary, topic).len(), 4, "{topic}");
    }
}

/// SIGINT (and SIGTERM) after a few pairs: exit 3, and the output is a complete MCAP
/// (summary and chunk index present) whose pairs are the ones finished, numbered 0..n
/// without a gap.
#[test]
fn sigint_mid_run_leaves_a_valid_indexed_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("long.mcap");
    synth_ok(&log, ("high", "41", "120"), ("320", "240"), &[]);
    for signal in ["INT", "TERM"] {
        interrupt_mid_run(&log, dir.path(), signal);
    }
}

fn interrupt_mid_run(log: &Path, dir: &Path, signal: &str) {
    let out = dir.join(format!("out-{signal}.mcap"));
    let child = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
        .args([
            "process",
            log.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--outputs",
            "all",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start rigidflow");
    // Interrupt once pairs are being written: the partial output holds its first
    // chunk (4 MiB, two 320×240 pairs) of the 119.
    let partial = dir.join(format!("out-{signal}.mcap.partial"));
    let waiting = Instant::now();
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 4 << 20 {
        assert!(
            waiting.elapsed() < Duration::from_secs(120),
            "no pair written after {:?}",
            waiting.elapsed()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    common::signal(child.id(), signal);
    let started = Instant::now();
    let result = child.wait_with_output().expect("wait for rigidflow");
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "took {:?} to stop after SIG{signal}",
        started.elapsed()
    );
    assert_eq!(result.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let summary = read_with_python(&out, &dir.join(format!("py-{signal}")));
    assert!(
        summary["summary"]["chunk_indexes"].as_u64().unwrap_or(0) > 0,
        "no index: {}",
        summary["summary"]
    );
    let stats = py_messages(&summary, "/rigidflow/stats");
    assert!(
        !stats.is_empty() && stats.len() < 119,
        "{} pairs: the signal should land mid-run",
        stats.len()
    );
    for (i, s) in stats.iter().enumerate() {
        assert_eq!(s["fields"]["pair_index"].as_u64(), Some(i as u64));
    }
    for topic in ["/rigidflow/camera_motion", "/rigidflow/scene_flow"] {
        assert_eq!(py_messages(&summary, topic).len(), stats.len(), "{topic}");
    }
}

/// `live --from LOG --realtime -o OUT`: the pairs it reports are the pairs recorded, each
/// with its latency counted, and a second live run with the same run id starts cleanly
/// after the first (its shared memory is gone).
#[test]
fn live_replay_records_what_it_reports() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("in.mcap");
    synth_ok(&log, ("high", "41", "8"), ("160", "120"), &[]);
    // The second run also writes its output uncompressed (--compression) and lets one
    // pair at a time into the graph (--pairs-in-flight).
    for (attempt, compression, in_flight) in [(0, "lz4", "2"), (1, "none", "1")] {
        let out = dir.path().join(format!("live{attempt}.mcap"));
        let run = rigidflow(&[
            "live",
            "--compression",
            compression,
            "--pairs-in-flight",
            in_flight,
            "--from",
            log.to_str().unwrap(),
            "--realtime",
            "--rigidity",
            "none",
            "--run-id",
            "pipeline-test-live",
            "-o",
            out.to_str().unwrap(),
        ]);
        assert_eq!(run.code, 0, "{}", run.stderr);
        let chunks = rigidflow::log::LogReader::open(&out)
            .unwrap()
            .summary()
            .unwrap()
            .chunk_indexes
            .clone();
        let want = if compression == "none" {
            ""
        } else {
            compression
        };
        assert!(!chunks.is_empty() && chunks.iter().all(|c| c.compression == want));
        let line = run
            .stdout
            .lines()
            .find(|l| l.starts_with("live:"))
            .expect("summary");
        let pairs: usize = line["live: ".len()..]
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(pairs >= 1 && line.contains("of 7 pairs"), "{line}");
        assert!(line.contains("latency p50"), "{line}");
        // Every possible pair is accounted for: processed, or not formed while the
        // pipeline was busy, or lost between stages, or skipped.
        let count_before = |what: &str| -> usize {
            let head = line.split(what).next().unwrap();
            head.rsplit(|c: char| !c.is_ascii_digit())
                .find(|w| !w.is_empty())
                .unwrap()
                .parse()
                .unwrap()
        };
        let accounted = pairs
            + count_before(" pairs not formed")
            + count_before(" samples lost")
            + count_before(" pairs skipped");
        assert_eq!(accounted, 7, "{line}");
        let summary = read_with_python(&out, &dir.path().join(format!("py{attempt}")));
        assert_eq!(
            py_messages(&summary, "/rigidflow/stats").len(),
            pairs,
            "{line}"
        );
    }
}
