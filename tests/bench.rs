//! `rigidflow bench` as a user runs it: on two tiny sizes, both thread counts, one live
//! rate and this binary compared against itself, it must print a row for every setting
//! whose figures agree with what it ran (the pairs asked for, the live pairs of the log),
//! keep the logs it was told to keep, and refuse a compared binary that does not exist.

mod common;
use common::*;

/// The cells of the Markdown rows of `table` (header and rule left out).
fn rows(table: &str) -> Vec<Vec<String>> {
    table
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| binary") && !l.starts_with("| ---"))
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect()
        })
        .collect()
}

#[test]
fn bench_prints_a_row_for_every_setting() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("work");
    let run = rigidflow(&[
        "bench",
        "--sizes",
        "160x120,192x144",
        "--threads",
        "2,1",
        "--pairs",
        "2",
        "--runs",
        "2",
        "--live-fps",
        "15",
        "--live-size",
        "160x120",
        "--compare",
        env!("CARGO_BIN_EXE_rigidflow"),
        "--work-dir",
        work.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let (offline, live) = run
        .stdout
        .split_once("## live")
        .expect("a live section after the process one");
    let offline = rows(offline);
    // 2 binaries × 2 sizes × 2 thread counts.
    assert_eq!(offline.len(), 8, "{}", run.stdout);
    for row in &offline {
        let pairs_per_s: f64 = row[3].parse().unwrap();
        let wall_s: f64 = row[4].parse().unwrap();
        // 2 pairs in the measured wall time, to the table's rounding.
        assert!(
            (pairs_per_s * wall_s - 2.0).abs() < 0.1 + 0.05 * pairs_per_s,
            "{row:?}"
        );
        let cpu_ms: f64 = row[5].parse().unwrap();
        assert!(cpu_ms > 0.0, "{row:?}");
        let busy: Vec<f64> = row[7].split(" / ").map(|v| v.parse().unwrap()).collect();
        assert_eq!(busy.len(), 4, "{row:?}");
        assert!(busy.iter().all(|&b| b >= 0.0), "{row:?}");
    }
    // This binary against itself: the ratio is 1 for its own rows.
    assert!(offline[..4].iter().all(|r| r[8] == "1.000"), "{offline:?}");
    let live = rows(live);
    // 2 binaries × 1 rate × pairs in flight 1 and 2.
    assert_eq!(live.len(), 4, "{}", run.stdout);
    let in_flight: Vec<&str> = live.iter().map(|r| r[2].as_str()).collect();
    assert_eq!(in_flight, ["1", "2", "1", "2"], "{}", run.stdout);
    for row in &live {
        // Each run's count of pairs processed out of the log's 2.
        for count in row[3].split(", ") {
            let (done, of) = count.split_once('/').unwrap();
            assert_eq!(of, "2", "{row:?}");
            assert!(done.parse::<usize>().unwrap() <= 2, "{row:?}");
        }
        let (p50, p99): (f64, f64) = (row[4].parse().unwrap(), row[5].parse().unwrap());
        assert!(p50 > 0.0 && p99 >= p50, "{row:?}");
    }
    // The logs stay in --work-dir: two sizes and the live one.
    let kept = std::fs::read_dir(&work)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "mcap")
        })
        .count();
    assert_eq!(kept, 3);
}

#[test]
fn bench_refuses_a_missing_binary_to_compare() {
    let run = rigidflow(&[
        "bench",
        "--compare",
        "/nonexistent/rigidflow",
        "--runs",
        "1",
    ]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("/nonexistent/rigidflow"),
        "{}",
        run.stderr
    );
}
