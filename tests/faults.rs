//! Fault injection (issue 24): every kind of fault, under each way of running the graph
//! (iceoryx2 threads, in-process channels, one process per stage) and each flow and
//! rigidity source, ends the run within seconds with the right exit code, an error line
//! naming the file, a valid output holding only finished pairs (or none at all), and
//! nothing left in /dev/shm. Signals too: SIGTERM mid-run leaves a valid, indexed MCAP
//! (exit 3) within 2 s; a stage process waiting for peers that never come ends on
//! SIGTERM; a second signal ends the run at once and leaves only `OUT.partial`. Its own
//! test binary, so the shared memory it counts is its own.

mod common;
use common::*;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The ways of running the graph: iceoryx2 threads, in-process channels, one process
/// per stage.
const LAYOUTS: [&[&str]; 3] = [&[], &["--transport", "local"], &["--processes"]];

/// One test at a time: each checks /dev/shm after its runs.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// What one run did.
struct Ended {
    code: Option<i32>,
    stderr: String,
    secs: f64,
}

/// Runs rigidflow with `args`, killing it after 30 s (a hang), with a file-size limit of
/// `fsize_limit` bytes when given (the process catches SIGXFSZ, so writes fail instead).
fn run(args: &[&str], fsize_limit: Option<u64>) -> Ended {
    let bin = env!("CARGO_BIN_EXE_rigidflow");
    let mut cmd = match fsize_limit {
        None => Command::new(bin),
        Some(bytes) => {
            // `ulimit -f` counts 1024-byte blocks.
            let sh = format!("ulimit -f {} && exec \"$0\" \"$@\"", bytes.div_ceil(1024));
            let mut sh_cmd = Command::new("sh");
            sh_cmd.arg("-c").arg(sh).arg(bin);
            sh_cmd
        }
    };
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let started = Instant::now();
    let mut child = cmd.spawn().expect("start rigidflow");
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let (code, _) = wait_at_most(&mut child, Duration::from_secs(30));
    Ended {
        code,
        secs: started.elapsed().as_secs_f64(),
        stderr: reader.join().unwrap_or_default(),
    }
}

/// The top-level records of an MCAP file: (offset, opcode, content range).
fn records(b: &[u8]) -> Vec<(usize, u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= b.len() {
        let op = b[at];
        let len = u64::from_le_bytes(b[at + 1..at + 9].try_into().unwrap()) as usize;
        let body = at + 9..at + 9 + len;
        if body.end > b.len() {
            break;
        }
        out.push((at, op, body.clone()));
        if op == 0x02 {
            break; // Footer
        }
        at = body.end;
    }
    out
}

/// The content ranges of the chunks that hold messages of `topic` (from the channel
/// records of the summary and the message index records after each chunk).
fn chunks_with(b: &[u8], topic: &str) -> Vec<std::ops::Range<usize>> {
    let recs = records(b);
    let mut ids = BTreeSet::new();
    for (_, op, body) in &recs {
        if *op == 0x04 {
            let c = &b[body.clone()];
            let id = u16::from_le_bytes([c[0], c[1]]);
            let len = u32::from_le_bytes(c[4..8].try_into().unwrap()) as usize;
            if &c[8..8 + len] == topic.as_bytes() {
                ids.insert(id);
            }
        }
    }
    let mut out = Vec::new();
    let mut current: Option<(std::ops::Range<usize>, bool)> = None;
    for (_, op, body) in recs {
        match op {
            0x06 => {
                if let Some((r, true)) = current.take() {
                    out.push(r);
                }
                current = Some((body, false));
            }
            0x07 => {
                let id = u16::from_le_bytes([b[body.start], b[body.start + 1]]);
                if let Some((_, has)) = current.as_mut() {
                    *has |= ids.contains(&id);
                }
            }
            _ => {}
        }
    }
    if let Some((r, true)) = current {
        out.push(r);
    }
    out
}

/// `log` with one byte flipped in its first, middle or last chunk holding `topic`.
fn damaged(log: &[u8], topic: &str, which: &str) -> Vec<u8> {
    let chunks = chunks_with(log, topic);
    assert!(chunks.len() >= 3, "{} chunks of {topic}", chunks.len());
    let chunk = match which {
        "start" => &chunks[0],
        "middle" => &chunks[chunks.len() / 2],
        _ => &chunks[chunks.len() - 1],
    };
    let mut b = log.to_vec();
    // Past the chunk's own header (times, sizes, CRC, compression name).
    let at = chunk.start + (chunk.end - chunk.start) * 2 / 3;
    b[at] ^= 0x5a;
    b
}

/// Where the output of a case goes, and how it may fail.
enum Output {
    /// A file in a writable folder.
    File,
    /// A device that accepts no byte (`/dev/full`).
    Full,
    /// A folder where no file can be created (procfs refuses, even to root).
    Unwritable,
    /// A disk that fills up mid-run: a 64 KiB tmpfs where this machine lets the test
    /// mount one, else a file-size limit.
    FillsUp,
}

struct Case {
    name: String,
    input: PathBuf,
    args: Vec<String>,
    output: Output,
    /// Exit codes allowed.
    exit: &'static [i32],
    /// Texts the error output must contain.
    stderr: Vec<String>,
}

/// A small tmpfs mounted at `dir`, if this machine allows it (root, or a user namespace
/// is not tried: the fallback is the file-size limit).
fn mount_small_tmpfs(dir: &Path) -> bool {
    std::fs::create_dir_all(dir).unwrap();
    Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
        .arg(dir)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Runs one case; what was wrong with its outcome, and a line for the matrix.
fn check(case: &Case, work: &Path, tmpfs: Option<&Path>) -> (Vec<String>, String) {
    let out = match (&case.output, tmpfs) {
        (Output::File, _) => work.join(format!("{}.out.mcap", case.name.replace('/', "_"))),
        (Output::Full, _) => PathBuf::from("/dev/full"),
        (Output::Unwritable, _) => PathBuf::from("/proc/rigidflow-faults/out.mcap"),
        (Output::FillsUp, Some(dir)) => dir.join("out.mcap"),
        (Output::FillsUp, None) => work.join(format!("{}.out.mcap", case.name.replace('/', "_"))),
    };
    let mut args: Vec<&str> = vec![
        "process",
        case.input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    args.extend(case.args.iter().map(String::as_str));
    // Without a tmpfs, the limit sits above iceoryx2's segments only for the in-process
    // transport, which these cases then use (see `matrix`).
    let limit = matches!((&case.output, tmpfs), (Output::FillsUp, None)).then_some(64 << 10);
    let ended = run(&args, limit);
    let mut wrong = Vec::new();
    let partial = PathBuf::from(format!("{}.partial", out.display()));
    let pairs = match ended.code {
        None => {
            wrong.push(format!("HANG or killed after {:.1} s", ended.secs));
            None
        }
        Some(code) => {
            if !case.exit.contains(&code) {
                wrong.push(format!("exit {code}, expected {:?}", case.exit));
            }
            if ended.stderr.contains("panicked") {
                wrong.push("PANIC".into());
            }
            for s in &case.stderr {
                if !ended.stderr.contains(s.as_str()) {
                    wrong.push(format!("stderr lacks {s:?}"));
                }
            }
            // The whole run, start-up included, within the 2 s allowed from the fault
            // (these faults all come within the first few frames).
            if ended.secs > 2.0 {
                wrong.push(format!("took {:.1} s", ended.secs));
            }
            if partial.exists() {
                wrong.push("OUT.partial left behind".into());
            }
            let is_file = out.is_file();
            match code {
                1 if is_file && matches!(case.output, Output::File | Output::FillsUp) => {
                    wrong.push("a failed run (exit 1) left an output file".into());
                    None
                }
                3 | 0 if matches!(case.output, Output::File) => match output_pairs(&out) {
                    Ok(n) => Some(n),
                    Err(e) => {
                        wrong.push(format!("output not a valid log: {e}"));
                        None
                    }
                },
                _ => None,
            }
        }
    };
    let first = ended
        .stderr
        .lines()
        .find(|l| l.contains("error") || l.contains("data loss") || l.contains("stalled"))
        .unwrap_or("")
        .replace(work.to_str().unwrap(), "")
        .chars()
        .take(100)
        .collect::<String>();
    let line = format!(
        "{:<44} exit {:>4} pairs {:>4} {:>5.2} s  {first}",
        case.name,
        ended.code.map_or("-".into(), |c| c.to_string()),
        pairs.map_or("-".into(), |n| n.to_string()),
        ended.secs
    );
    (wrong, line)
}

/// The fault matrix: input damage at the start, middle and end under each flow and
/// rigidity source, a log without the ground truth a mode reads, an unreadable model, an
/// output device that is full, a folder that cannot be written and a disk that fills up,
/// each on the three layouts. 0 hangs, 0 panics, the right exit code and error line, only
/// valid outputs, every run ended within seconds, nothing left in /dev/shm.
#[test]
fn every_fault_ends_the_run_cleanly_on_every_layout() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("in.mcap");
    synth_ok(&log, ("mid", "3", "10"), ("96", "72"), &[]);
    let bytes = std::fs::read(&log).unwrap();
    let mut inputs: HashMap<&str, PathBuf> = HashMap::new();
    for which in ["start", "middle", "end"] {
        let p = tmp.path().join(format!("damaged_{which}.mcap"));
        std::fs::write(&p, damaged(&bytes, "/camera/color/image_raw", which)).unwrap();
        inputs.insert(which, p);
    }
    // The ground truth's own chunks (a damaged one ended the flow stage at once, and
    // the stages below it waited for ever).
    let mut gt_inputs: Vec<(&str, &[&str], PathBuf)> = Vec::new();
    for (mode, margs, topic) in [
        (
            "gt+none",
            &["--flow", "gt", "--rigidity", "none"][..],
            "/gt/optical_flow",
        ),
        ("dis+gt", &["--rigidity", "gt"][..], "/gt/rigidity"),
    ] {
        for which in ["start", "middle", "end"] {
            let p = tmp
                .path()
                .join(format!("damaged_{}_{which}.mcap", &topic[4..]));
            std::fs::write(&p, damaged(&bytes, topic, which)).unwrap();
            gt_inputs.push((mode, margs, p));
        }
    }
    // A real log has no ground truth: the built-in sample.
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/tum_fr1_160x120.mcap");
    let bad_model = tmp.path().join("model.safetensors");
    std::fs::write(&bad_model, b"this is not a model").unwrap();
    let tmpfs = tmp.path().join("small-disk");
    let mounted = mount_small_tmpfs(&tmpfs);

    let layouts = ["shm", "local", "processes"].into_iter().zip(LAYOUTS);
    let modes: [(&str, &[&str]); 5] = [
        ("dis+rtn", &[]),
        ("dis+none", &["--rigidity", "none"]),
        ("gt+none", &["--flow", "gt", "--rigidity", "none"]),
        ("gt+gt", &["--flow", "gt", "--rigidity", "gt"]),
        ("dis+gt", &["--rigidity", "gt"]),
    ];
    let mut cases = Vec::new();
    let name_of = |p: &Path| p.file_name().unwrap().to_string_lossy().into_owned();
    for (layout, largs) in layouts {
        let with = |extra: &[&str]| -> Vec<String> {
            largs.iter().chain(extra).map(|s| s.to_string()).collect()
        };
        for (mode, margs) in modes {
            for which in ["start", "middle", "end"] {
                let input = inputs[which].clone();
                cases.push(Case {
                    name: format!("{layout}/{mode}/damaged_{which}"),
                    stderr: vec![name_of(&input), "damaged".into()],
                    input,
                    args: with(margs),
                    output: Output::File,
                    exit: &[1, 3],
                });
            }
        }
        for (mode, margs, input) in &gt_inputs {
            cases.push(Case {
                name: format!(
                    "{layout}/{mode}/{}",
                    name_of(input).trim_end_matches(".mcap")
                ),
                stderr: vec![name_of(input), "damaged".into()],
                input: input.clone(),
                args: with(margs),
                output: Output::File,
                exit: &[1, 3],
            });
        }
        for (mode, margs, topic) in [
            ("gt flow", &["--flow", "gt"][..], "/gt/optical_flow"),
            ("gt rigidity", &["--rigidity", "gt"][..], "/gt/rigidity"),
        ] {
            cases.push(Case {
                name: format!("{layout}/{mode}/no_ground_truth"),
                input: real.clone(),
                args: with(margs),
                output: Output::File,
                exit: &[1],
                stderr: vec![name_of(&real), topic.into()],
            });
        }
        cases.push(Case {
            name: format!("{layout}/rtn/unreadable_model"),
            input: log.clone(),
            args: with(&["--model", bad_model.to_str().unwrap()]),
            output: Output::File,
            exit: &[1],
            stderr: vec![bad_model.to_str().unwrap().into()],
        });
        for (what, output, path) in [
            ("output_dev_full", Output::Full, "/dev/full".to_string()),
            (
                "output_unwritable_dir",
                Output::Unwritable,
                "/proc/rigidflow-faults".into(),
            ),
            (
                "output_disk_fills_up",
                Output::FillsUp,
                if mounted {
                    "No space left"
                } else {
                    "File too large"
                }
                .into(),
            ),
        ] {
            if matches!(output, Output::FillsUp) && !mounted && layout != "local" {
                continue; // the limit would refuse iceoryx2's segments first
            }
            cases.push(Case {
                name: format!("{layout}/dis+rtn/{what}"),
                input: log.clone(),
                args: with(&[]),
                output,
                exit: &[1],
                stderr: vec![path],
            });
        }
    }

    let shm_before = shm_entries();
    let work = tmp.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let mut failures = Vec::new();
    let (mut worst_s, mut hangs, mut panics) = (0.0f64, 0, 0);
    for case in &cases {
        let (wrong, line) = check(case, &work, mounted.then_some(tmpfs.as_path()));
        println!("{line}");
        worst_s = worst_s.max(
            line.split(" s ")
                .next()
                .and_then(|s| s.rsplit(' ').next()?.parse().ok())
                .unwrap_or(0.0),
        );
        hangs += wrong.iter().filter(|w| w.starts_with("HANG")).count();
        panics += wrong.iter().filter(|w| *w == "PANIC").count();
        if !wrong.is_empty() {
            failures.push(format!("{}: {}", case.name, wrong.join("; ")));
        }
    }
    if mounted {
        let _ = Command::new("umount").arg(&tmpfs).status();
    }
    println!(
        "{} cases, {} wrong, {hangs} hangs, {panics} panics, slowest {worst_s:.2} s (disk full via {})",
        cases.len(),
        failures.len(),
        if mounted { "a 64 KiB tmpfs" } else { "a file-size limit" }
    );
    let left: Vec<_> = shm_entries().difference(&shm_before).cloned().collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// SIGTERM mid-run ends `process` within 2 s on every layout, with a valid, indexed MCAP
/// of the pairs finished before it (exit 3); a second signal right after the first ends
/// it at once (exit 1) and leaves only OUT.partial, never a file that looks whole.
#[test]
fn signals_end_a_run_within_two_seconds() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("in.mcap");
    // 320×240: long enough to be mid-run when the signal comes.
    synth_ok(&log, ("mid", "4", "40"), ("320", "240"), &[]);
    let shm_before = shm_entries();
    for layout in LAYOUTS {
        for twice in [false, true] {
            let out = tmp.path().join("out.mcap");
            let partial = tmp.path().join("out.mcap.partial");
            let _ = std::fs::remove_file(&out);
            let _ = std::fs::remove_file(&partial);
            let mut child = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
                .args([
                    "process",
                    log.to_str().unwrap(),
                    "-o",
                    out.to_str().unwrap(),
                ])
                .args(layout)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            let started = Instant::now();
            // Mid-run: some pairs are in the partial output.
            while std::fs::metadata(&partial).map_or(0, |m| m.len()) < 1 << 20 {
                assert!(started.elapsed() < Duration::from_secs(60), "no pairs");
                std::thread::sleep(Duration::from_millis(10));
            }
            signal(child.id(), "TERM");
            if twice {
                std::thread::sleep(Duration::from_millis(20));
                signal(child.id(), "INT");
            }
            let (code, secs) = wait_at_most(&mut child, Duration::from_secs(30));
            assert!(
                secs <= 2.0,
                "{layout:?} twice={twice}: {secs:.2} s after the signal"
            );
            if twice {
                assert_eq!(code, Some(1), "{layout:?}: a second signal");
                assert!(!out.exists() && partial.exists(), "{layout:?}");
            } else {
                assert_eq!(code, Some(3), "{layout:?}");
                let pairs = output_pairs(&out).unwrap();
                assert!((1..39).contains(&pairs), "{layout:?}: {pairs} pairs");
                assert!(!partial.exists());
            }
            println!(
                "{layout:?} second signal {twice}: exit {code:?} {secs:.2} s after the signal"
            );
        }
    }
    // A run ended by a second signal leaves its shared memory to the next run's clean-up.
    let clean = rigidflow(&[
        "process",
        log.to_str().unwrap(),
        "-o",
        tmp.path().join("again.mcap").to_str().unwrap(),
        "--rigidity",
        "none",
        "--flow",
        "gt",
    ]);
    assert_eq!(clean.code, 0, "{}", clean.stderr);
    let left: Vec<_> = shm_entries().difference(&shm_before).cloned().collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

/// A stage process waiting for peers that never come, and `live --listen` waiting for a
/// publisher that never comes, each end within 2 s of SIGTERM.
#[test]
fn a_run_waiting_forever_ends_on_a_signal() {
    let _serial = serial();
    for args in [
        &["stage", "flow", "--run-id", "faults-never-started"][..],
        &["live", "--listen", "--run-id", "faults-no-publisher"][..],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(1500));
        assert!(
            child.try_wait().unwrap().is_none(),
            "{args:?} ended by itself"
        );
        signal(child.id(), "TERM");
        let (code, secs) = wait_at_most(&mut child, Duration::from_secs(30));
        assert!(code.is_some(), "{args:?} did not end");
        assert!(secs <= 2.0, "{args:?}: {secs:.2} s after the signal");
        println!("{args:?}: exit {code:?} {secs:.2} s after SIGTERM");
    }
}

/// The watchdog: with a stall timeout far below a pair's work, the stage busy at the
/// watcher's look is named with its pair and the run ends within 2 s, exit 3 with a valid
/// output (in-process layouts); a stage process reports it itself and the run ends. On a
/// loaded machine the log reader can be the one caught busy first: it is named the same
/// way.
#[test]
fn the_watchdog_names_a_stage_busy_past_the_stall_timeout() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("in.mcap");
    // 320×240: every stage's pair takes far longer than 5 ms.
    synth_ok(&log, ("mid", "6", "12"), ("320", "240"), &[]);
    for layout in LAYOUTS {
        let out = tmp.path().join("out.mcap");
        let _ = std::fs::remove_file(&out);
        let mut args = vec![
            "process",
            log.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--stall-timeout-s",
            "0.005",
        ];
        args.extend_from_slice(layout);
        let ended = run(&args, None);
        println!(
            "{layout:?}: exit {:?} in {:.2} s: {}",
            ended.code,
            ended.secs,
            ended
                .stderr
                .lines()
                .find(|l| l.contains("no progress"))
                .unwrap_or("")
        );
        assert!(ended.secs <= 2.0, "{layout:?}: {:.2} s", ended.secs);
        assert!(
            (ended.stderr.contains("stage made no progress for")
                || ended.stderr.contains("log reader made no progress for"))
                && ended.stderr.contains("on the pair of frame")
                && ended.stderr.contains("--stall-timeout-s"),
            "{layout:?}: {}",
            ended.stderr
        );
        assert!(!ended.stderr.contains("panicked"), "{}", ended.stderr);
        if layout.contains(&"--processes") {
            // The parent reports the stage process that ended; it keeps an output only
            // when a pair was finished.
            assert!(matches!(ended.code, Some(1 | 3)), "{:?}", ended.code);
        } else {
            assert_eq!(ended.code, Some(3), "{layout:?}: {}", ended.stderr);
            output_pairs(&out).unwrap();
        }
        assert!(!tmp.path().join("out.mcap.partial").exists());
    }
}
