//! Many logs on a Ray cluster (issue 27): the rigidflow-ray package's pytest suite
//! (python/tests) against this build's binary. It starts a real two-node Ray cluster on
//! this machine (`ray start`, one CPU per node) and a moto S3 server, and checks byte
//! identity with `rigidflow process`, resume by provenance, a damaged log, a killed
//! raylet and s3:// paths; see docs/many-logs.md.
//!
//! pytest ends its Ray processes itself (python/tests/raycluster.py). In case pytest
//! hangs or dies, this test is a backstop: it interrupts pytest after `LIMIT` (SIGINT,
//! which runs the fixtures' teardown), kills it a minute later, and, being the child
//! subreaper of everything started under it, kills by PID whatever is left.
#![cfg(all(target_os = "linux", target_env = "gnu"))]

mod common;
use common::*;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The whole pytest run; it takes about 2-3 minutes on the 2-core box.
const LIMIT: Duration = Duration::from_secs(900);

#[test]
fn rigidflow_ray_passes_its_python_tests_on_a_local_cluster() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = ray_python();
    become_subreaper();
    let logs = tempfile::tempdir().expect("temp dir");
    let stdout_path = logs.path().join("stdout");
    let stderr_path = logs.path().join("stderr");
    let mut child = Command::new(python)
        .args(["-m", "pytest", "-q", "-rA", "python/tests"])
        .current_dir(root)
        .env("RIGIDFLOW_BIN", env!("CARGO_BIN_EXE_rigidflow"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&stdout_path).expect("stdout file"))
        .stderr(std::fs::File::create(&stderr_path).expect("stderr file"))
        .spawn()
        .expect("run pytest");
    let started = Instant::now();
    let mut interrupted = false;
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for pytest") {
            break Some(status);
        }
        let waited = started.elapsed();
        if waited > LIMIT && !interrupted {
            send(child.id(), libc::SIGINT);
            interrupted = true;
        }
        if waited > LIMIT + Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let left = kill_descendants();
    let stdout = std::fs::read_to_string(&stdout_path).unwrap_or_default();
    let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    println!("{stdout}");
    assert!(
        !interrupted,
        "pytest python/tests ran past {LIMIT:?} and was interrupted:\n{stdout}\n{stderr}"
    );
    let status = status.expect("pytest finished");
    assert!(
        status.success(),
        "pytest python/tests failed ({status}):\n{stdout}\n{stderr}"
    );
    assert!(
        left.is_empty(),
        "pytest left processes running (killed now): {left:?}"
    );
}

/// Makes this test process the reaper of its orphaned descendants, so Ray's detached
/// processes stay findable under it.
fn become_subreaper() {
    // SAFETY: prctl(PR_SET_CHILD_SUBREAPER, 1) takes no pointers and changes only this
    // process's own attribute.
    let rc = unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) };
    assert_eq!(rc, 0, "prctl(PR_SET_CHILD_SUBREAPER)");
}

/// Kills (SIGKILL, by PID) every live descendant of this process and reaps them; their
/// command lines.
fn kill_descendants() -> Vec<String> {
    let me = std::process::id();
    let mut killed = Vec::new();
    for _ in 0..5 {
        let pids = descendants(me);
        if pids.is_empty() {
            break;
        }
        for (pid, cmd) in pids {
            send(pid, libc::SIGKILL);
            killed.push(format!("{pid} {cmd}"));
        }
        std::thread::sleep(Duration::from_millis(200));
        reap();
    }
    reap();
    killed
}

/// Sends `sig` to `pid` (one that may have just exited: errors are ignored).
fn send(pid: u32, sig: libc::c_int) {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return;
    };
    // SAFETY: kill(2) takes no pointers.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// Collects the exit status of every finished child, adopted orphans included.
fn reap() {
    loop {
        let mut status = 0;
        // SAFETY: waitpid with a valid pointer to a local int; WNOHANG never blocks.
        let pid = unsafe { libc::waitpid(-1, &mut status, libc::WNOHANG) };
        if pid <= 0 {
            return;
        }
    }
}

/// The live (not zombie) descendants of `root`, with their command lines, from /proc.
fn descendants(root: u32) -> Vec<(u32, String)> {
    let mut parent_of = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // "PID (COMM) STATE PPID ...": COMM may hold spaces and parentheses.
        let Some((_, rest)) = stat.rsplit_once(") ") else {
            continue;
        };
        let mut fields = rest.split_whitespace();
        let state = fields.next().unwrap_or("");
        let Some(ppid) = fields.next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        parent_of.push((pid, ppid, state == "Z"));
    }
    let mut out = Vec::new();
    let mut todo = vec![root];
    while let Some(p) = todo.pop() {
        for &(pid, ppid, zombie) in &parent_of {
            if ppid == p {
                todo.push(pid);
                if !zombie {
                    let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
                    let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
                    out.push((pid, cmd.trim().to_string()));
                }
            }
        }
    }
    out
}
