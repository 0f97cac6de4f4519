//! The malformed-input corpus (issue 9): scripts/make_corpus.py turns a small synth log
//! and the real nav2 log into ~100 damaged or hostile MCAP files with a manifest of the
//! expected outcome of each; every case is run here under a timeout and checked for exit
//! code, the error line's content, the pairs left in the output, and that a failed run
//! leaves no output file. Cases marked `known_defect` are reported but do not fail the test;
//! a panic, a hang or a kill always does.

mod common;
use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What one case did.
struct Outcome {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    hung: bool,
}

/// Runs the binary with stdout/stderr in files (no pipe can fill up), killing it after
/// `limit`.
fn run_with_timeout(args: &[String], log_dir: &Path, limit: Duration) -> Outcome {
    let out_path = log_dir.join("stdout.txt");
    let err_path = log_dir.join("stderr.txt");
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .expect("start rigidflow");
    let start = Instant::now();
    let (code, hung) = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break (status.code(), false);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break (None, true);
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    Outcome {
        code,
        stdout: std::fs::read_to_string(&out_path).unwrap_or_default(),
        stderr: std::fs::read_to_string(&err_path).unwrap_or_default(),
        hung,
    }
}

/// Whether every number in the output's /rigidflow/camera_motion is finite, read with
/// Foxglove's Python reader (its JSON writes NaN/Infinity literals; they become null here).
fn camera_motion_finite(out: &Path, dir: &Path) -> Result<(), String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/read_with_python.py");
    let py = Command::new(python())
        .arg(&script)
        .arg(out)
        .arg(dir)
        .output()
        .expect("run python reader");
    if !py.status.success() {
        return Err(format!(
            "Python reader failed: {}",
            String::from_utf8_lossy(&py.stderr)
        ));
    }
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap()
        .replace("-Infinity", "null")
        .replace("Infinity", "null")
        .replace("NaN", "null");
    let summary: Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let messages = summary["topics"]["/rigidflow/camera_motion"]["messages"]
        .as_array()
        .ok_or("no /rigidflow/camera_motion in the output")?;
    fn has_null(v: &Value) -> bool {
        match v {
            Value::Null => true,
            Value::Array(a) => a.iter().any(has_null),
            Value::Object(o) => o.values().any(has_null),
            _ => false,
        }
    }
    if messages.iter().any(|m| has_null(&m["fields"]["transform"])) {
        return Err("/rigidflow/camera_motion holds NaN or infinite values".into());
    }
    Ok(())
}

fn exit_ok(expected: &Value, code: i32) -> bool {
    match expected {
        Value::Array(list) => list.iter().any(|v| v.as_i64() == Some(code.into())),
        v => v.as_i64() == Some(code.into()),
    }
}

/// Checks one case against its manifest entry; the list of what did not match.
fn check(case: &Value, dir: &Path, work: &Path) -> (Vec<String>, String, bool) {
    let name = case["name"].as_str().unwrap();
    let case_path = dir.join(case["file"].as_str().unwrap());
    let out = work.join(format!("{name}.out.mcap"));
    let args: Vec<String> = case["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            a.as_str()
                .unwrap()
                .replace("{case}", case_path.to_str().unwrap())
                .replace("{out}", out.to_str().unwrap())
        })
        .collect();
    let is_process = args[0] == "process";
    let run = run_with_timeout(&args, work, Duration::from_secs(60));
    let mut wrong = Vec::new();
    // A panic, a hang or a kill is never an acceptable outcome, known defect or not.
    let mut fatal = false;
    if run.hung {
        wrong.push("HANG (killed after 60 s)".to_string());
        return (wrong, "hang".into(), true);
    }
    if run.stderr.contains("panicked") {
        wrong.push(format!("PANIC: {}", run.stderr.trim()));
        fatal = true;
    }
    let Some(code) = run.code else {
        wrong.push("killed by a signal".into());
        return (wrong, "signal".into(), true);
    };
    if !exit_ok(&case["exit"], code) {
        wrong.push(format!("exit {code}, expected {}", case["exit"]));
    }
    for (stream, text) in [("stderr", &run.stderr), ("stdout", &run.stdout)] {
        for s in case[stream].as_array().into_iter().flatten() {
            let s = s.as_str().unwrap();
            if !text.contains(s) {
                wrong.push(format!("{stream} lacks {s:?}"));
            }
        }
    }
    let file_name = case["file"].as_str().unwrap();
    if code != 0 && !run.stderr.contains(file_name) {
        wrong.push(format!("exit {code} without naming {file_name}"));
    }
    let mut got_pairs = "-".to_string();
    if is_process {
        let partial = PathBuf::from(format!("{}.partial", out.display()));
        if partial.exists() {
            wrong.push("OUT.partial left behind".into());
        }
        let pairs = if out.exists() {
            match output_pairs(&out) {
                Ok(n) => Some(n),
                Err(e) => {
                    wrong.push(format!("output unreadable: {e}"));
                    None
                }
            }
        } else {
            None
        };
        got_pairs = pairs.map_or("no OUT".into(), |n| n.to_string());
        if code == 1 && out.exists() {
            wrong.push("a failed run (exit 1) left an output file".into());
        }
        match &case["pairs"] {
            Value::Null => {
                if out.exists() {
                    wrong.push("expected no output file".into());
                }
            }
            Value::Object(o) => {
                let min = o["min"].as_u64().unwrap();
                if code != 1 && pairs.is_none_or(|n| n < min) {
                    wrong.push(format!("pairs {got_pairs}, expected at least {min}"));
                }
            }
            v => {
                let want = v.as_u64().unwrap();
                if pairs != Some(want) {
                    wrong.push(format!("pairs {got_pairs}, expected {want}"));
                }
            }
        }
        if case["finite_motion"].as_bool() == Some(true) && out.exists() {
            let py_dir = work.join(format!("{name}.py"));
            if let Err(e) = camera_motion_finite(&out, &py_dir) {
                wrong.push(e);
            }
        }
    }
    let first_line = run
        .stderr
        .lines()
        .find(|l| l.contains("error") || l.contains("data loss") || l.contains("skipping"))
        .unwrap_or("")
        .replace(dir.to_str().unwrap(), "")
        .chars()
        .take(110)
        .collect::<String>();
    (
        wrong,
        format!("exit {code:>2}  pairs {got_pairs:>6}  {first_line}"),
        fatal,
    )
}

/// The most pairs a case's expectation allows (`None`: no output, or unbounded).
fn pairs_bound(case: &Value) -> Option<u64> {
    match &case["pairs"] {
        Value::Null => Some(0),
        Value::Object(_) => None,
        v => v.as_u64(),
    }
}

/// Runs a `process` case with `mode` in place of its `--rigidity none` and checks what
/// holds whatever the flow and rigidity source: no hang, panic or kill; exit 0, 1 or 3,
/// and 0 only where the default run may succeed (damage is never silent); an error line
/// naming the file; no OUT.partial, no output after exit 1, a valid output otherwise,
/// with no more pairs than the default run may keep.
fn check_mode(case: &Value, mode: &[String], dir: &Path, work: &Path) -> Vec<String> {
    let name = case["name"].as_str().unwrap();
    let file = case["file"].as_str().unwrap();
    let case_path = dir.join(file);
    let out = work.join(format!("{name}.mode.mcap"));
    let _ = std::fs::remove_file(&out);
    let mut args: Vec<String> = Vec::new();
    let mut template = case["args"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap());
    while let Some(a) = template.next() {
        if a == "--rigidity" {
            template.next();
            continue;
        }
        args.push(
            a.replace("{case}", case_path.to_str().unwrap())
                .replace("{out}", out.to_str().unwrap()),
        );
    }
    args.extend(mode.iter().cloned());
    let run = run_with_timeout(&args, work, Duration::from_secs(60));
    let mut wrong = Vec::new();
    if run.hung {
        return vec!["HANG (killed after 60 s)".into()];
    }
    if run.stderr.contains("panicked") {
        wrong.push("PANIC".into());
    }
    let Some(code) = run.code else {
        return vec!["killed by a signal".into()];
    };
    let default_may_succeed = exit_ok(&case["exit"], 0);
    if ![0, 1, 3].contains(&code) || (code == 0 && !default_may_succeed) {
        wrong.push(format!("exit {code} (default run: {})", case["exit"]));
    }
    if code != 0 && !run.stderr.contains(file) {
        wrong.push(format!("exit {code} without naming {file}"));
    }
    if PathBuf::from(format!("{}.partial", out.display())).exists() {
        wrong.push("OUT.partial left behind".into());
    }
    match (code, out.exists()) {
        (1, true) => wrong.push("a failed run (exit 1) left an output file".into()),
        (0 | 3, true) => match output_pairs(&out) {
            Ok(n) if pairs_bound(case).is_some_and(|max| n > max) => wrong.push(format!(
                "{n} pairs, more than the default's {}",
                case["pairs"]
            )),
            Ok(_) => {}
            Err(e) => wrong.push(format!("output unreadable: {e}")),
        },
        _ => {}
    }
    wrong
}

/// Every corpus case has its expected outcome; no panic, no hang, no half-written output.
/// Every `process` case is run again under each flow/rigidity mode of the manifest.
#[test]
fn malformed_corpus_outcomes() {
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let synth = tmp.path().join("synth.mcap");
    let run = rigidflow(&[
        "synth",
        "--preset",
        "high",
        "--seed",
        "5",
        "--frames",
        "4",
        "--width",
        "64",
        "--height",
        "48",
        "-o",
        synth.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 0, "synth: {}", run.stderr);
    let dir = tmp.path().join("corpus");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/make_corpus.py");
    let gen = Command::new(python())
        .arg(&script)
        .arg(&synth)
        .arg(shared_data("ros2-mcap-evo/nav2_turtlebot.mcap"))
        .arg(&dir)
        .output()
        .expect("run make_corpus.py");
    assert!(
        gen.status.success(),
        "make_corpus.py failed:\n{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    let cases = manifest["cases"].as_array().unwrap();
    assert!(cases.len() >= 50, "only {} cases", cases.len());
    let modes: Vec<Vec<String>> = manifest["modes"]
        .as_array()
        .expect("the manifest's modes")
        .iter()
        .map(|m| {
            m.as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_str().unwrap().to_string())
                .collect()
        })
        .collect();
    assert!(modes.len() >= 3, "{} modes", modes.len());
    let mut mode_runs = 0;

    let work = tmp.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let (mut failures, mut defects_seen, mut defects_fixed) = (Vec::new(), 0, Vec::new());
    println!("{:<34} {:<14} outcome", "case", "verdict");
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let (wrong, outcome, fatal) = check(case, &dir, &work);
        let known = case.get("known_defect").and_then(Value::as_str);
        let verdict = match (wrong.is_empty(), known) {
            (true, None) => "ok",
            (true, Some(_)) => {
                defects_fixed.push(name.to_string());
                "ok (flag?)"
            }
            (false, Some(_)) if !fatal => {
                defects_seen += 1;
                "KNOWN DEFECT"
            }
            _ => {
                failures.push(format!("{name}: {}", wrong.join("; ")));
                "FAIL"
            }
        };
        println!("{name:<34} {verdict:<14} {outcome}");
        if !wrong.is_empty() {
            println!("{:<34} {:<14} -> {}", "", "", wrong.join("; "));
        }
        let default_process = case["args"][0] == "process"
            && case["args"].as_array().unwrap().iter().any(|a| a == "none");
        for mode in modes.iter().filter(|_| default_process) {
            mode_runs += 1;
            let wrong = check_mode(case, mode, &dir, &work);
            if !wrong.is_empty() {
                let mode = mode.join(" ");
                println!("{:<34} {:<14} -> [{mode}] {}", "", "FAIL", wrong.join("; "));
                failures.push(format!("{name} [{mode}]: {}", wrong.join("; ")));
            }
        }
    }
    println!("{mode_runs} runs of the process cases under the other flow/rigidity modes");
    println!(
        "{} cases, {} failures, {} known defects still present, {} flagged cases now pass {:?}; {:.1} s",
        cases.len(),
        failures.len(),
        defects_seen,
        defects_fixed.len(),
        defects_fixed,
        started.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "corpus cases with the wrong outcome:\n{}",
        failures.join("\n")
    );
}

/// `--max-message-mb`: chunks that declare more than the limit are refused before any
/// allocation, each with an error naming the file, the chunk and the limit, and the run
/// ends with data loss (exit 3) instead of allocating what the file asks for.
#[test]
fn records_above_the_allocation_limit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("in.mcap");
    let log_s = log.to_str().unwrap();
    // 640×480: each frame's colour and depth (2.1 MB) is a chunk above the 1 MiB limit.
    let synth = rigidflow(&[
        "synth", "--frames", "6", "--width", "640", "--height", "480", "-o", log_s,
    ]);
    assert_eq!(synth.code, 0, "{}", synth.stderr);
    let out = dir.path().join("out.mcap");
    let run = rigidflow(&[
        "process",
        log_s,
        "-o",
        out.to_str().unwrap(),
        "--rigidity",
        "none",
        "--max-message-mb",
        "1",
    ]);
    assert!(!run.stderr.contains("panicked"), "{}", run.stderr);
    assert!(
        run.code == 3 || run.code == 1,
        "exit {}: {}",
        run.code,
        run.stderr
    );
    assert!(
        run.stderr.contains(log_s)
            && run.stderr.contains("outside 9..=1048576")
            && run.stderr.contains("--max-message-mb"),
        "{}",
        run.stderr
    );
    // The default limit reads the same log in full.
    let ok = rigidflow(&["inspect", log_s]);
    assert_eq!(ok.code, 0, "{}", ok.stderr);
    // A limit of 0 is a usage error.
    assert_eq!(
        rigidflow(&["--max-message-mb", "0", "inspect", log_s]).code,
        2
    );
}
