//! `rigidflow bench`: the whole-tool figures of docs/benchmarks.md, measured as a user
//! runs the tool. It renders synth logs (`synth --preset high`), runs `process` on them
//! at each size and `--threads` count, and `live --from LOG --realtime` at each rate and
//! `--pairs-in-flight` count, every run its own child process, the settings interleaved run by run so that the box's
//! drift falls on all of them alike; then prints Markdown tables of the medians on
//! stdout. `--compare OLD` times another binary the same way, interleaved with this
//! one, and adds the ratios.
//!
//! The figures come from the children's own summary lines (pairs, busy time a stage,
//! live latency), the wall clock around each child and, on Linux, the CPU time
//! the kernel accounts to it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::Context;

use super::{Outcome, Refused};
use crate::cli::BenchArgs;

/// The stages of `process`'s summary line, in its order.
const STAGES: [&str; 4] = ["flow", "rigidity", "pose+compose", "write"];

/// One binary under test.
struct Binary {
    /// What the tables call it.
    label: String,
    path: PathBuf,
}

/// What one `process` run gave.
#[derive(Clone, Debug, Default)]
struct ProcessRun {
    pairs: usize,
    wall_s: f64,
    /// `None` where the platform does not account children's CPU time.
    cpu_s: Option<f64>,
    /// Busy seconds a stage, in [`STAGES`]' order (`None` where the summary lacks one).
    busy_s: [Option<f64>; 4],
}

/// A `live` setting: the log's rate and `--pairs-in-flight`.
#[derive(Clone, Copy, Debug)]
struct LiveSetting {
    fps: f64,
    in_flight: u8,
}

/// What one `live` run gave.
#[derive(Clone, Debug, Default)]
struct LiveRun {
    processed: usize,
    possible: usize,
    p50_ms: f64,
    p99_ms: f64,
}

/// Runs `bench`.
pub fn run(args: &BenchArgs) -> anyhow::Result<Outcome> {
    if !args
        .live_fps
        .iter()
        .all(|f| f.is_finite() && *f > 0.0 && *f <= 1000.0)
    {
        return Err(Refused("--live-fps takes rates above 0 and at most 1000".into()).into());
    }
    let this = std::env::current_exe().context("finding this binary")?;
    let mut binaries = vec![Binary {
        label: "this".into(),
        path: this.clone(),
    }];
    if let Some(old) = &args.compare {
        if !old.is_file() {
            return Err(Refused(format!(
                "{}: no such file (--compare takes another rigidflow executable)",
                old.display()
            ))
            .into());
        }
        binaries.push(Binary {
            label: "compared".into(),
            path: old.clone(),
        });
    }
    let temp;
    let work_dir = match &args.work_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            dir.clone()
        }
        None => {
            temp = tempfile_dir()?;
            temp.path().to_path_buf()
        }
    };

    // The logs, rendered once by this binary.
    let (live_w, live_h) = args.live_size;
    let mut logs = Vec::new();
    for &(w, h) in &args.sizes {
        logs.push(((w, h), synth_log(&this, args, &work_dir, (w, h), 30.0)?));
    }
    // Each rate's log, then each rate with each count of pairs in flight.
    let mut live_logs = Vec::new();
    let rates: &[f64] = if args.no_live { &[] } else { &args.live_fps };
    for &fps in rates {
        let log = synth_log(&this, args, &work_dir, (live_w, live_h), fps)?;
        for &in_flight in &args.live_pairs_in_flight {
            live_logs.push((LiveSetting { fps, in_flight }, log.clone()));
        }
    }

    let settings: Vec<((usize, usize), u16)> = args
        .sizes
        .iter()
        .flat_map(|&size| args.threads.iter().map(move |&t| (size, t)))
        .collect();
    let total = args.runs as usize * binaries.len() * (settings.len() + live_logs.len());
    let bar = super::progress_bar(total as u64, "bench");
    let mut offline = vec![vec![Vec::<ProcessRun>::new(); settings.len()]; binaries.len()];
    let mut live = vec![vec![Vec::<LiveRun>::new(); live_logs.len()]; binaries.len()];
    let out = work_dir.join("bench-out.mcap");
    for _ in 0..args.runs {
        for (s, ((w, h), threads)) in settings.iter().enumerate() {
            let log = logs
                .iter()
                .find(|(size, _)| *size == (*w, *h))
                .map(|(_, log)| log)
                .context("a size without its log")?;
            for (b, binary) in binaries.iter().enumerate() {
                bar.set_message(format!(
                    "{} process {w}×{h} --threads {threads}",
                    binary.label
                ));
                offline[b][s].push(time_process(&binary.path, log, &out, *threads)?);
                bar.inc(1);
            }
        }
        for (l, (setting, log)) in live_logs.iter().enumerate() {
            for (b, binary) in binaries.iter().enumerate() {
                bar.set_message(format!(
                    "{} live {} fps, {} in flight",
                    binary.label, setting.fps, setting.in_flight
                ));
                live[b][l].push(time_live(&binary.path, log, &out, setting.in_flight)?);
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let _ = std::fs::remove_file(&out);

    println!(
        "## process (synth {} seed {}, {} pairs, default method and outputs; medians of {} interleaved runs)\n",
        args.preset_name(),
        args.seed,
        args.pairs,
        args.runs
    );
    print!("{}", offline_table(&binaries, &settings, &offline));
    if !live_logs.is_empty() {
        println!(
            "\n## live --realtime -o (synth {} seed {}, {live_w}×{live_h}, {} pairs; medians of {} runs)\n",
            args.preset_name(),
            args.seed,
            args.pairs,
            args.runs
        );
        let settings: Vec<LiveSetting> = live_logs.iter().map(|l| l.0).collect();
        print!("{}", live_table(&binaries, &settings, &live));
    }
    Ok(Outcome::Complete)
}

fn tempfile_dir() -> anyhow::Result<TempDir> {
    TempDir::new().context("creating a temporary folder for the bench's logs")
}

/// A folder removed when dropped (the bench's logs and outputs).
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> std::io::Result<Self> {
        let base = std::env::temp_dir();
        for attempt in 0..100u32 {
            let dir = base.join(format!("rigidflow-bench-{}-{attempt}", std::process::id()));
            match std::fs::create_dir(&dir) {
                Ok(()) => return Ok(Self(dir)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(e),
            }
        }
        Err(std::io::Error::other("no free temporary folder name"))
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Renders the bench's log at `size` and `fps` (once; an existing file of the same name
/// in `--work-dir` is reused).
fn synth_log(
    this: &Path,
    args: &BenchArgs,
    dir: &Path,
    (w, h): (usize, usize),
    fps: f64,
) -> anyhow::Result<PathBuf> {
    let path = dir.join(format!(
        "synth-{}-{}-{w}x{h}-{}p-{fps}fps.mcap",
        args.preset_name(),
        args.seed,
        args.pairs
    ));
    if path.is_file() {
        return Ok(path);
    }
    eprintln!("rigidflow bench: rendering {}", path.display());
    let mut cmd = Command::new(this);
    cmd.args(["synth", "--preset", args.preset_name()])
        .args(["--seed", &args.seed.to_string()])
        .args(["--frames", &(args.pairs + 1).to_string()])
        .args(["--width", &w.to_string(), "--height", &h.to_string()])
        .args(["--fps", &fps.to_string()])
        .arg("-o")
        .arg(&path);
    run_child(&mut cmd, "synth")?;
    Ok(path)
}

/// Runs a child to its end; what it printed (stdout, then stderr), or an error that
/// quotes the end of its stderr.
fn run_child(cmd: &mut Command, what: &str) -> anyhow::Result<String> {
    let output = cmd
        .stdin(std::process::Stdio::null())
        .output()
        .with_context(|| format!("starting {what}"))?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        let tail: Vec<&str> = stderr.lines().rev().take(5).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        anyhow::bail!("{what} failed ({}):\n{}", output.status, tail.join("\n"));
    }
    Ok(format!(
        "{}\n{stderr}",
        String::from_utf8_lossy(&output.stdout)
    ))
}

/// One `process LOG -o OUT --threads N` as a user runs it.
fn time_process(binary: &Path, log: &Path, out: &Path, threads: u16) -> anyhow::Result<ProcessRun> {
    let mut cmd = Command::new(binary);
    cmd.arg("process")
        .arg(log)
        .arg("-o")
        .arg(out)
        .args(["--threads", &threads.to_string()]);
    let what = format!("{} process {}", binary.display(), log.display());
    let cpu_before = children_cpu_s();
    let start = Instant::now();
    let printed = run_child(&mut cmd, &what)?;
    let wall_s = start.elapsed().as_secs_f64();
    let cpu_s = match (cpu_before, children_cpu_s()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let mut run = parse_process_summary(&printed)
        .with_context(|| format!("{what}: it printed no summary line"))?;
    run.wall_s = wall_s;
    run.cpu_s = cpu_s;
    Ok(run)
}

/// One `live --from LOG --realtime -o OUT --pairs-in-flight N`.
fn time_live(binary: &Path, log: &Path, out: &Path, in_flight: u8) -> anyhow::Result<LiveRun> {
    let mut cmd = Command::new(binary);
    cmd.args(["live", "--realtime", "--from"])
        .arg(log)
        .arg("-o")
        .arg(out)
        .args(["--pairs-in-flight", &in_flight.to_string()]);
    let what = format!("{} live --from {}", binary.display(), log.display());
    let printed = run_child(&mut cmd, &what)?;
    parse_live_summary(&printed).with_context(|| format!("{what}: it printed no summary line"))
}

/// The user and system CPU seconds of the waited-for children so far.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn children_cpu_s() -> Option<f64> {
    // SAFETY: getrusage writes one `rusage` into the zeroed struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: a valid pointer to a live `rusage`.
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) } != 0 {
        return None;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    Some(s(usage.ru_utime) + s(usage.ru_stime))
}

/// Children's CPU time is only read on Linux (glibc).
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn children_cpu_s() -> Option<f64> {
    None
}

/// The number before `marker` in `line` (`"30 pairs in"` → 30).
fn number_before(line: &str, marker: &str) -> Option<f64> {
    let head = &line[..line.find(marker)?];
    head.split_whitespace().last()?.parse().ok()
}

/// The number after `marker` in `line` (`"p50 61.2 ms"` → 61.2).
fn number_after(line: &str, marker: &str) -> Option<f64> {
    let tail = &line[line.find(marker)? + marker.len()..];
    let token = tail.split_whitespace().next()?;
    token.trim_end_matches([',', ';', 's']).parse().ok()
}

/// `process`'s last line on stderr: `rigidflow: N pairs in …; busy time per stage: flow
/// X s, rigidity X s, pose+compose X s, write X s`.
fn parse_process_summary(stderr: &str) -> Option<ProcessRun> {
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.starts_with("rigidflow:") && l.contains(" pairs in "))?;
    let pairs = number_before(line, " pairs in ")? as usize;
    let busy = line
        .find("busy time per stage:")
        .map(|i| &line[i..])
        .unwrap_or("");
    let busy_s = STAGES.map(|stage| number_after(busy, &format!(" {stage} ")));
    Some(ProcessRun {
        pairs,
        busy_s,
        ..ProcessRun::default()
    })
}

/// `live`'s summary: `live: N of M pairs in …; latency p50 X ms, p99 Y ms`.
fn parse_live_summary(stderr: &str) -> Option<LiveRun> {
    let line = stderr.lines().rev().find(|l| l.starts_with("live: "))?;
    Some(LiveRun {
        processed: number_after(line, "live: ")? as usize,
        possible: number_after(line, " of ")? as usize,
        p50_ms: number_after(line, " p50 ")?,
        p99_ms: number_after(line, " p99 ")?,
    })
}

fn median(mut values: Vec<f64>) -> Option<f64> {
    values.retain(|v| v.is_finite());
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    })
}

fn fmt_opt(value: Option<f64>, decimals: usize) -> String {
    value.map_or("n/a".into(), |v| format!("{v:.decimals$}"))
}

/// The offline table: per binary and setting the medians, CPU a pair and a megapixel
/// (which stays flat where the cost grows with the pixels), the stages' busy time a
/// pair, and the ratio of the compared binary's wall time to this one's.
fn offline_table(
    binaries: &[Binary],
    settings: &[((usize, usize), u16)],
    runs: &[Vec<Vec<ProcessRun>>],
) -> String {
    let mut s = String::from(
        "| binary | size | --threads | pairs/s | wall s | CPU ms a pair | CPU ms a pair and Mpx | busy ms a pair: flow / rigidity / pose+compose / write | wall vs this |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for (b, binary) in binaries.iter().enumerate() {
        for (i, ((w, h), threads)) in settings.iter().enumerate() {
            let r = &runs[b][i];
            let pairs = r.first().map_or(0, |r| r.pairs).max(1) as f64;
            let wall = median(r.iter().map(|r| r.wall_s).collect());
            let cpu = median(r.iter().filter_map(|r| r.cpu_s).collect());
            let cpu_ms = cpu.map(|c| c * 1e3 / pairs);
            let mpx = (*w * *h) as f64 / 1e6;
            let busy: Vec<String> = (0..STAGES.len())
                .map(|k| {
                    let v = median(r.iter().filter_map(|r| r.busy_s[k]).collect());
                    fmt_opt(v.map(|v| v * 1e3 / pairs), 0)
                })
                .collect();
            let this_wall = median(runs[0][i].iter().map(|r| r.wall_s).collect());
            let ratio = match (wall, this_wall) {
                (Some(a), Some(b)) if b > 0.0 => format!("{:.3}", a / b),
                _ => "n/a".into(),
            };
            s.push_str(&format!(
                "| {} | {w}×{h} | {threads} | {} | {} | {} | {} | {} | {ratio} |\n",
                binary.label,
                fmt_opt(wall.map(|w| pairs / w), 1),
                fmt_opt(wall, 2),
                fmt_opt(cpu_ms, 0),
                fmt_opt(cpu_ms.map(|c| c / mpx), 0),
                busy.join(" / "),
            ));
        }
    }
    s
}

/// The live table: pairs processed of those possible, and the latency's medians.
fn live_table(binaries: &[Binary], settings: &[LiveSetting], runs: &[Vec<Vec<LiveRun>>]) -> String {
    let mut s = String::from(
        "| binary | fps | pairs in flight | pairs processed (each run) | latency p50 ms | latency p99 ms |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for (b, binary) in binaries.iter().enumerate() {
        for (i, LiveSetting { fps, in_flight }) in settings.iter().enumerate() {
            let r = &runs[b][i];
            let counts: Vec<String> = r
                .iter()
                .map(|r| format!("{}/{}", r.processed, r.possible))
                .collect();
            s.push_str(&format!(
                "| {} | {fps} | {in_flight} | {} | {} | {} |\n",
                binary.label,
                counts.join(", "),
                fmt_opt(median(r.iter().map(|r| r.p50_ms).collect()), 1),
                fmt_opt(median(r.iter().map(|r| r.p99_ms).collect()), 1),
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_process_summary_line_parses() {
        let stderr = "noise\nrigidflow: 30 pairs in 3.95 s (7.6 pairs/s), dropped 0; pose failures 0, refined without rigidity 0, dense alignment kept 30, frames skipped 0; busy time per stage: flow 0.91 s, rigidity 1.14 s, pose+compose 3.57 s, write 0.66 s\nwrote x.mcap: 30 pairs\n";
        let run = parse_process_summary(stderr).unwrap();
        assert_eq!(run.pairs, 30);
        assert_eq!(run.busy_s, [Some(0.91), Some(1.14), Some(3.57), Some(0.66)]);
    }

    #[test]
    fn the_live_summary_line_parses() {
        let stderr = "live: 28 of 30 pairs in 1.2 s (23.3 pairs/s); 2 pairs not formed while the pipeline was busy (2 frames dropped at the door), 0 samples lost between stages, 0 pairs skipped; latency p50 61.5 ms, p99 80.2 ms; 0 publishers lost\n";
        let run = parse_live_summary(stderr).unwrap();
        assert_eq!((run.processed, run.possible), (28, 30));
        assert_eq!((run.p50_ms, run.p99_ms), (61.5, 80.2));
    }

    #[test]
    fn a_summary_without_its_line_is_none() {
        assert!(parse_process_summary("rigidflow: error\n").is_none());
        assert!(parse_live_summary("nothing\n").is_none());
    }

    #[test]
    fn medians_skip_unknowns() {
        assert_eq!(median(vec![3.0, f64::NAN, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
    }
}
