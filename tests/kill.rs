//! Kill tests of the multi-process layout (issue 9): SIGKILL of one stage process of
//! `process --processes` is detected and reported by the parent within a second (the
//! test allows two on a loaded machine), the output keeps every pair finished before it
//! (a valid, indexed MCAP, exit 3), no shared memory is left in /dev/shm, and the next
//! run starts cleanly. Its own test binary, so no other test's shared memory is counted.

mod common;
use common::*;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Starts `process --processes`, kills `stage` with SIGKILL once the output holds a few
/// pairs; returns (exit code, stderr, seconds from the kill to the exit).
fn kill_stage_mid_run(log: &Path, out: &Path, stage: &str) -> (Option<i32>, String, f64) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
        .args([
            "process",
            log.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--outputs",
            "all",
        ])
        .arg("--processes")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start rigidflow");
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    // "rigidflow: stage NAME: process PID (run ...)"
    let prefix = format!("rigidflow: stage {stage}: process ");
    let pid: u32 = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the stage processes are announced");
        if let Some(rest) = line.strip_prefix(&prefix) {
            break rest.split(' ').next().unwrap().parse().unwrap();
        }
    };
    // Mid-run: the partial output has a few chunks (a 160×120 pair is ~0.6 MB).
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    let started = Instant::now();
    while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 6 << 20 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no pairs written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let killed_at = Instant::now();
    signal(pid, "KILL");
    let status = child.wait().expect("wait for rigidflow");
    let seconds = killed_at.elapsed().as_secs_f64();
    (status.code(), reader.join().unwrap(), seconds)
}

#[test]
fn a_killed_stage_process_is_reported_fast_and_the_finished_pairs_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("long.mcap");
    synth_ok(&log, ("mid", "3", "400"), ("160", "120"), &[]);
    let before = shm_entries();
    for stage in ["flow", "rigidity", "pose"] {
        let out = dir.path().join(format!("killed-{stage}.mcap"));
        let (code, stderr, seconds) = kill_stage_mid_run(&log, &out, stage);
        eprintln!("{stage}: reported and exited {seconds:.3} s after SIGKILL");
        assert_eq!(code, Some(3), "{stage}: {stderr}");
        assert!(
            stderr.contains(&format!("the {stage} stage process ended early"))
                && stderr.contains("SIGKILL"),
            "{stage}: the dead stage is not named:\n{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            seconds < 2.0,
            "{stage}: {seconds:.3} s from SIGKILL to exit"
        );
        // "the output holds the N pairs finished before the failure"
        let n: usize = stderr
            .split("the output holds the ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no pair count in:\n{stderr}"));
        assert!(n > 0 && n < 399, "{stage}: {n} pairs");
        let summary = read_with_python(&out, &dir.path().join(format!("py-{stage}")));
        assert!(summary["summary"]["chunk_indexes"].as_u64().unwrap_or(0) > 0);
        let stats = py_messages(&summary, "/rigidflow/stats");
        assert_eq!(stats.len(), n, "{stage}");
        for (i, s) in stats.iter().enumerate() {
            assert_eq!(s["fields"]["pair_index"].as_u64(), Some(i as u64));
        }
        assert_eq!(py_messages(&summary, "/rigidflow/scene_flow").len(), n);
    }
    let left: Vec<String> = shm_entries().difference(&before).cloned().collect();
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    // The next run starts cleanly and finishes.
    let short = dir.path().join("short.mcap");
    synth_ok(&short, ("mid", "3", "4"), ("160", "120"), &[]);
    let run = process_ok(&short, &dir.path().join("after.mcap"), &["--processes"]);
    assert!(run.stdout.contains("3 pairs"), "{}", run.stdout);
}
