//! Helpers shared by the whole-tool tests: running the built binary, the shared data
//! folder, and the Python venv with Foxglove's MCAP reader.
#![allow(dead_code)]

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// What a run of the binary printed and returned.
pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

/// Runs `rigidflow ARGS`, and fails the test if it panicked.
pub fn rigidflow(args: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
        .args(args)
        .output()
        .expect("run rigidflow");
    let run = Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    assert!(
        !run.stderr.contains("panicked"),
        "rigidflow {args:?} panicked:\n{}",
        run.stderr
    );
    assert!(
        out.status.code().is_some(),
        "rigidflow {args:?} was killed by a signal"
    );
    run
}

/// `../shared/data/NAME`, the third-party data beside the repository.
pub fn shared_data(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(name);
    assert!(
        p.exists(),
        "{} is missing: the tests need ../shared/data",
        p.display()
    );
    p
}

/// The venv python with mcap + mcap-ros2-support (created on first use by scripts/pyenv.sh).
pub fn python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/pyenv.sh");
        let out = Command::new("bash")
            .arg(&script)
            .output()
            .expect("run scripts/pyenv.sh");
        assert!(
            out.status.success(),
            "scripts/pyenv.sh failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    })
}

/// Runs scripts/read_with_python.py on `log` into `out_dir` and returns summary.json.
pub fn read_with_python(log: &Path, out_dir: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/read_with_python.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(log)
        .arg(out_dir)
        .output()
        .expect("run python reader");
    assert!(
        out.status.success(),
        "Python reader failed on {}:\n{}",
        log.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json parses")
}

/// The messages of `topic` in a Python summary.
pub fn py_messages<'a>(summary: &'a serde_json::Value, topic: &str) -> &'a Vec<serde_json::Value> {
    summary["topics"][topic]["messages"]
        .as_array()
        .unwrap_or_else(|| panic!("Python reader found no topic {topic}"))
}

/// Runs `rigidflow import FORMAT ../shared/data/DATASET -o OUT EXTRA...` and fails the
/// test unless it succeeds.
pub fn import_ok(format: &str, dataset: &str, out: &Path, extra: &[&str]) -> Run {
    let dir = shared_data(dataset);
    let args = [
        "import",
        format,
        dir.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    let run = rigidflow(&[&args[..], extra].concat());
    assert_eq!(run.code, 0, "import {format} {dataset}: {}", run.stderr);
    run
}

/// `rigidflow eval OUT --gt GT --json`, parsed; fails the test unless it succeeds.
pub fn eval(out: &Path, gt: &Path) -> serde_json::Value {
    let run = rigidflow(&[
        "eval",
        out.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    serde_json::from_str(&run.stdout).expect("eval --json")
}

/// The "all" group of an `eval --json` report: the means over every pair.
pub fn all(report: &serde_json::Value) -> &serde_json::Value {
    report["groups"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["group"] == "all")
        .unwrap()
}

/// Runs `rigidflow process INPUT -o OUT EXTRA...`, whatever its exit code.
pub fn process_run(input: &Path, out: &Path, extra: &[&str]) -> Run {
    let args = [
        "process",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    rigidflow(&[&args[..], extra].concat())
}

/// Runs `rigidflow process INPUT -o OUT EXTRA...` and fails the test unless it succeeds.
pub fn process_ok(input: &Path, out: &Path, extra: &[&str]) -> Run {
    let run = process_run(input, out, extra);
    assert_eq!(run.code, 0, "process {}: {}", input.display(), run.stderr);
    run
}

/// Runs `rigidflow synth --preset PRESET --seed SEED --frames FRAMES --width W --height H
/// -o OUT EXTRA...` and fails the test unless it succeeds.
pub fn synth_ok(
    out: &Path,
    (preset, seed, frames): (&str, &str, &str),
    (width, height): (&str, &str),
    extra: &[&str],
) -> Run {
    let args = [
        "synth",
        "--preset",
        preset,
        "--seed",
        seed,
        "--frames",
        frames,
        "--width",
        width,
        "--height",
        height,
        "-o",
        out.to_str().unwrap(),
    ];
    let run = rigidflow(&[&args[..], extra].concat());
    assert_eq!(run.code, 0, "synth: {}", run.stderr);
    run
}

/// Per-pair rigid fractions (and box shares with `regions`) of an output, read by
/// scripts/score_rigidity.py.
pub fn score(out: &Path, regions: Option<(&Path, &str)>) -> serde_json::Value {
    let mut args = vec![out.as_os_str()];
    if let Some((file, scene)) = regions {
        args.extend([OsStr::new("--regions"), file.as_os_str(), OsStr::new(scene)]);
    }
    script_json(python(), "score_rigidity.py", &args)
}

/// Runs `scripts/SCRIPT ARGS` with `python` and returns the JSON it prints on stdout,
/// failing the test (with the script's stderr) if it fails.
pub fn script_json(python: &Path, script: &str, args: &[&OsStr]) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(script);
    let run = Command::new(python)
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("run scripts/{script}: {e}"));
    assert!(
        run.status.success(),
        "scripts/{script} {args:?} failed:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&run.stdout)
        .unwrap_or_else(|e| panic!("scripts/{script} {args:?} printed no JSON: {e}"))
}

/// The per-pair figures under `key` of a [`score`] report.
pub fn fractions(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Pairs in an output log (its /rigidflow/stats messages), read by `inspect`; an error
/// when the file is not a valid log, indexed unless it holds no message.
pub fn output_pairs(out: &Path) -> Result<u64, String> {
    let run = rigidflow(&["inspect", out.to_str().unwrap()]);
    let empty = run.stdout.lines().any(|l| l.trim() == "messages: 0");
    if run.code != 0 || !(empty || run.stdout.contains("indexed")) {
        return Err(format!("inspect exit {}: {}", run.code, run.stderr.trim()));
    }
    Ok(run
        .stdout
        .lines()
        .find_map(|l| {
            let mut f = l.split_whitespace();
            (f.next() == Some("/rigidflow/stats")).then(|| f.nth(1)?.parse().ok())?
        })
        .unwrap_or(0))
}

/// The iceoryx2 files in /dev/shm.
pub fn shm_entries() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("iox2_"))
                .collect()
        })
        .unwrap_or_default()
}

/// Sends signal `name` (TERM, INT, KILL) to `pid` with `kill -NAME`.
pub fn signal(pid: u32, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .expect("kill");
    assert!(ok.success(), "kill -{name} {pid}");
}

/// Waits for `child` at most `limit`, killing it then; its exit code (`None`: killed
/// or ended by a signal) and the seconds waited.
pub fn wait_at_most(
    child: &mut std::process::Child,
    limit: std::time::Duration,
) -> (Option<i32>, f64) {
    let started = std::time::Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return (status.code(), started.elapsed().as_secs_f64());
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return (None, started.elapsed().as_secs_f64());
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// The venv python with rerun-sdk and its `rerun` command (target/rerun-venv, created on
/// first use from scripts/requirements-rerun.txt; pip must reach PyPI the first time).
pub fn rerun_python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let venv = root.join("target/rerun-venv");
        let req = root.join("scripts/requirements-rerun.txt");
        let stamp = venv.join(".rigidflow-requirements");
        let python = venv.join("bin/python");
        let wanted = std::fs::read(&req).expect("scripts/requirements-rerun.txt");
        if !python.exists() || std::fs::read(&stamp).ok().as_ref() != Some(&wanted) {
            let out = Command::new("python3")
                .args(["-m", "venv"])
                .arg(&venv)
                .output()
                .expect("python3 -m venv (is python3 installed?)");
            assert!(
                out.status.success(),
                "could not create {}: {}",
                venv.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            let out = Command::new(venv.join("bin/pip"))
                .args(["install", "--quiet", "--disable-pip-version-check", "-r"])
                .arg(&req)
                .output()
                .expect("run pip");
            assert!(
                out.status.success(),
                "could not install rerun-sdk from {} into {} (the Rerun check needs PyPI the first time): {}",
                req.display(),
                venv.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            std::fs::write(&stamp, &wanted).expect("write the venv stamp");
        }
        python
    })
}

/// scripts/read_rrd.py's JSON summary of a Rerun recording (read with the Rerun SDK).
pub fn read_rrd(rrd: &Path) -> serde_json::Value {
    script_json(rerun_python(), "read_rrd.py", &[rrd.as_os_str()])
}

/// The venv python with Ray, s3fs, moto and the rigidflow-ray package of python/
/// (target/ray-venv, created on first use by scripts/ray-pyenv.sh; PyPI the first time).
pub fn ray_python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/ray-pyenv.sh");
        let out = Command::new("bash")
            .arg(&script)
            .output()
            .expect("run scripts/ray-pyenv.sh");
        assert!(
            out.status.success(),
            "scripts/ray-pyenv.sh failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    })
}
