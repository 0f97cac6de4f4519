//! Records the git commit the binary is built from (when built from a checkout) as
//! `RIGIDFLOW_GIT_COMMIT`, for the provenance record of every output. A build from a
//! tree with uncommitted changes to what goes into the binary is `COMMIT-dirty.HASH`,
//! HASH a digest of those changes, so two different modified builds never look alike.

use std::process::Command;

/// What the binary is built from.
const INPUTS: &[&str] = &[
    "src",
    "Cargo.toml",
    "Cargo.lock",
    "build.rs",
    "models",
    "schemas",
];

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    (out.status.success() && !text.trim().is_empty()).then(|| text.trim().to_string())
}

/// 64-bit FNV-1a of `text`, as hex (a digest, not a security measure).
fn fnv1a(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let Some(commit) = git(&["rev-parse", "HEAD"]) else {
        println!("cargo:rustc-env=RIGIDFLOW_GIT_COMMIT=");
        return;
    };
    // Rerun when HEAD moves (a checkout or a commit) and when a built file changes.
    for path in ["HEAD", "packed-refs"] {
        if let Some(p) = git(&["rev-parse", "--git-path", path]) {
            if std::path::Path::new(&p).exists() {
                println!("cargo:rerun-if-changed={p}");
            }
        }
    }
    if let Some(name) = git(&["symbolic-ref", "-q", "HEAD"]) {
        if let Some(p) = git(&["rev-parse", "--git-path", &name]) {
            if std::path::Path::new(&p).exists() {
                println!("cargo:rerun-if-changed={p}");
            }
        }
    }
    for input in INPUTS {
        println!("cargo:rerun-if-changed={input}");
    }
    let mut diff_args = vec!["diff", "HEAD", "--"];
    diff_args.extend_from_slice(INPUTS);
    let stamp = match git(&diff_args) {
        Some(diff) => format!("{commit}-dirty.{}", &fnv1a(&diff)[..8]),
        None => commit,
    };
    println!("cargo:rustc-env=RIGIDFLOW_GIT_COMMIT={stamp}");
}
