//! The live soak (issue 24): `rigidflow live --listen` fed at 30 fps by the example
//! publisher (examples/live_publisher.rs, `--loop`), the publisher killed with SIGKILL
//! and restarted, the example subscriber joining and leaving. The live run must never
//! stop or hang, keep producing pairs after every restart, keep its memory flat, and end
//! on SIGTERM within 2 s with its report (pairs, drops, latency, publishers lost).
//!
//! The test suite runs one minute with one restart. The long soak (outside CI):
//!
//!     RIGIDFLOW_SOAK_S=1800 cargo test --release --test soak -- --ignored --nocapture
//!
//! restarts the publisher every 3 minutes and the subscriber every 40 s.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// An example binary built beside this test (cargo builds the examples for `test`).
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let path = dir.join("examples").join(name);
    assert!(path.exists(), "{} not built", path.display());
    path
}

/// Resident memory of `pid`, kB.
fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| {
            l.strip_prefix("VmRSS:")?
                .trim()
                .strip_suffix("kB")?
                .trim()
                .parse()
                .ok()
        })
        .unwrap_or(0)
}

fn spawn(program: &Path, args: &[&str], stdout: &Path) -> Child {
    Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(stdout).unwrap())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("start {}: {e}", program.display()))
}

fn kill9(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

/// Pairs the subscriber example printed so far.
fn pairs_seen(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("pair "))
        .count()
}

/// Runs the soak for `total`, restarting the publisher every `publisher_every` and the
/// subscriber every `subscriber_every`; returns the live run's report line.
fn soak(total: Duration, publisher_every: Duration, subscriber_every: Duration) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("loop.mcap");
    synth_ok(&log, ("mid", "11", "60"), ("160", "120"), &[]);
    let run_id = format!("soak-{}", std::process::id());
    let rigidflow_bin = Path::new(env!("CARGO_BIN_EXE_rigidflow"));
    let live_out = tmp.path().join("live.txt");
    let live_err = tmp.path().join("live.err");
    let mut live = Command::new(rigidflow_bin)
        .args(["live", "--listen", "--run-id", &run_id])
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&live_out).unwrap())
        .stderr(std::fs::File::create(&live_err).unwrap())
        .spawn()
        .unwrap();
    let (publisher, subscriber) = (example("live_publisher"), example("live_subscriber"));
    let log_s = log.to_str().unwrap();
    let start_publisher = |k: usize| {
        spawn(
            &publisher,
            &[log_s, &run_id, "--loop"],
            &tmp.path().join(format!("pub{k}.txt")),
        )
    };
    let sub_out = |k: usize| tmp.path().join(format!("sub{k}.txt"));
    let start_subscriber = |k: usize| spawn(&subscriber, &[&run_id], &sub_out(k));
    let started = Instant::now();
    let (mut pub_k, mut sub_k) = (0, 0);
    let mut publisher_child = start_publisher(pub_k);
    let mut subscriber_child = start_subscriber(sub_k);
    let (mut last_pub, mut last_sub) = (Instant::now(), Instant::now());
    // Memory once the pipeline is warm.
    std::thread::sleep(Duration::from_secs(5));
    let rss_start = rss_kb(live.id());
    let mut restarts = 0;
    while started.elapsed() < total {
        std::thread::sleep(Duration::from_millis(200));
        assert!(
            live.try_wait().unwrap().is_none(),
            "the live run ended by itself: {}",
            std::fs::read_to_string(&live_err).unwrap_or_default()
        );
        if last_sub.elapsed() >= subscriber_every {
            // Every subscriber in turn saw pairs while it was there.
            let seen = pairs_seen(&sub_out(sub_k));
            assert!(seen > 0, "subscriber {sub_k} saw no pair");
            kill9(&mut subscriber_child);
            sub_k += 1;
            subscriber_child = start_subscriber(sub_k);
            last_sub = Instant::now();
        }
        if last_pub.elapsed() >= publisher_every
            && total.saturating_sub(started.elapsed()) > Duration::from_secs(10)
        {
            kill9(&mut publisher_child);
            restarts += 1;
            std::thread::sleep(Duration::from_millis(500));
            pub_k += 1;
            publisher_child = start_publisher(pub_k);
            last_pub = Instant::now();
        }
    }
    // Pairs still come after the last restart.
    let seen_before = pairs_seen(&sub_out(sub_k));
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        pairs_seen(&sub_out(sub_k)) > seen_before,
        "no pairs after {restarts} publisher restarts"
    );
    let rss_end = rss_kb(live.id());
    let signalled = Instant::now();
    signal(live.id(), "TERM");
    let (code, _) = wait_at_most(&mut live, Duration::from_secs(30));
    assert!(code.is_some(), "the live run did not end on SIGTERM");
    let stop_s = signalled.elapsed().as_secs_f64();
    kill9(&mut publisher_child);
    kill9(&mut subscriber_child);
    let report = std::fs::read_to_string(&live_out).unwrap_or_default();
    let line = report
        .lines()
        .find(|l| l.starts_with("live:"))
        .unwrap_or_else(|| panic!("no report: {report}"))
        .to_string();
    println!("{line}");
    println!(
        "soak {:.0} s: {restarts} publisher restarts, {sub_k} subscriber restarts, RSS {} -> {} MB, ended {stop_s:.2} s after SIGTERM (exit {code:?})",
        total.as_secs_f64(),
        rss_start / 1024,
        rss_end / 1024
    );
    assert_eq!(code, Some(3), "an interrupted live run exits 3");
    assert!(stop_s <= 2.0, "{stop_s:.2} s from SIGTERM to exit");
    assert!(
        line.contains(&format!("{restarts} publishers lost")),
        "every restart is counted: {line}"
    );
    // A restart does not hold the door: before the new stream was told apart, each one
    // kept frames out for the 2 s an unanswered pair is waited for (~55 frames at 30 fps);
    // a 160×120 pair takes a few ms, so a run without restarts drops none.
    let door: u64 = line
        .split(" frames dropped at the door")
        .next()
        .and_then(|l| l.rsplit('(').next()?.parse().ok())
        .unwrap_or_else(|| panic!("no door count in {line}"));
    assert!(
        door < 25 * (restarts as u64 + 1),
        "{door} frames dropped at the door with {restarts} restarts"
    );
    // Flat memory: the working set of a warm 160×120 run; a leak of one frame a pair
    // (57 kB) would add over 100 MB a minute.
    assert!(
        rss_end <= rss_start + rss_start / 4 + 16 * 1024,
        "RSS {rss_start} -> {rss_end} kB"
    );
    line
}

/// One minute, one publisher restart, two subscriber restarts.
#[test]
fn live_survives_a_publisher_restart_and_subscribers_coming_and_going() {
    let line = soak(
        Duration::from_secs(60),
        Duration::from_secs(25),
        Duration::from_secs(20),
    );
    assert!(line.contains("1 publishers lost"), "{line}");
}

/// The long soak: `RIGIDFLOW_SOAK_S` seconds (default 1800).
#[test]
#[ignore = "30 minutes; run by hand (see the module comment)"]
fn live_soak_long() {
    let secs = std::env::var("RIGIDFLOW_SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1800);
    soak(
        Duration::from_secs(secs),
        Duration::from_secs(180),
        Duration::from_secs(40),
    );
}
