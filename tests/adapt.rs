//! `rigidflow adapt`: fine-tuning the RTN on unlabelled real logs. What a user relies on:
//! the model it writes is one `process --model` takes, the same run gives the same file
//! bit for bit, a run stopped and resumed gives the file of an uninterrupted one, and a
//! checkpoint folder of another run or a bad log is refused with a clear error.
//! (What adaptation does to the masks is measured in models/README.md, "Adaptation".)

mod common;
use common::*;
use std::path::{Path, PathBuf};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/tum_fr1_160x120.mcap")
}

/// A tiny run: 2 real pairs, 4 synthetic, batches of 2.
fn tiny(log: &Path, out: &Path, extra: &[&str]) -> Run {
    let mut args = vec![
        "adapt",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--max-pairs",
        "2",
        "--synth-pairs",
        "4",
        "--batch",
        "2",
        "--real-per-batch",
        "1",
        "--validation-pairs",
        "0",
        "--checkpoint-every",
        "1",
    ];
    args.extend_from_slice(extra);
    rigidflow(&args)
}

#[test]
fn adapt_writes_a_model_process_takes_and_repeats_it_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (
        dir.path().join("a.safetensors"),
        dir.path().join("b.safetensors"),
    );
    for out in [&a, &b] {
        let run = tiny(&sample(), out, &["--steps", "3"]);
        assert_eq!(run.code, 0, "{}", run.stderr);
        assert!(run.stdout.contains("3 steps on 2 real"), "{}", run.stdout);
        assert!(
            run.stderr.contains("labelled by the geometry"),
            "{}",
            run.stderr
        );
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let processed = process_run(
        &sample(),
        &dir.path().join("out.mcap"),
        &["--model", a.to_str().unwrap()],
    );
    assert_eq!(processed.code, 0, "{}", processed.stderr);
}

#[test]
fn a_resumed_run_equals_a_straight_one_and_other_runs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight.safetensors");
    let keep_all = ["--steps", "4", "--keep-checkpoints", "0"];
    assert_eq!(tiny(&sample(), &straight, &keep_all).code, 0);
    // A run stopped after its second step: the straight run's folder without the
    // checkpoints of steps 3 and 4, and without its model.
    let resumed = dir.path().join("resumed.safetensors");
    assert_eq!(tiny(&sample(), &resumed, &keep_all).code, 0);
    let ckpt = dir.path().join("resumed.ckpt");
    for step in [3, 4] {
        for ext in ["json", "safetensors"] {
            std::fs::remove_file(ckpt.join(format!("step-{step:06}.{ext}"))).unwrap();
        }
    }
    std::fs::remove_file(&resumed).unwrap();
    // The folder holds a run: a new one must not silently mix with it.
    let again = tiny(&sample(), &resumed, &keep_all);
    assert_ne!(again.code, 0);
    assert!(again.stderr.contains("--resume"), "{}", again.stderr);
    let run = tiny(&sample(), &resumed, &["--steps", "4", "--resume"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stderr.contains("resuming at step 2 of 4"),
        "{}",
        run.stderr
    );
    assert_eq!(
        std::fs::read(&straight).unwrap(),
        std::fs::read(&resumed).unwrap(),
        "a resumed run must give the uninterrupted run's model"
    );
    // Other settings than the checkpoints': refused, naming what differs.
    let other = tiny(
        &sample(),
        &resumed,
        &["--steps", "6", "--resume", "--lr", "1e-3"],
    );
    assert_ne!(other.code, 0);
    assert!(
        other.stderr.contains("other logs or settings"),
        "{}",
        other.stderr
    );
}

#[test]
fn a_log_that_is_not_mcap_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("notes.mcap");
    std::fs::write(&bad, b"not an mcap file at all").unwrap();
    let out = dir.path().join("m.safetensors");
    let run = tiny(&bad, &out, &["--steps", "1"]);
    assert_ne!(run.code, 0);
    assert!(run.stderr.contains("notes.mcap"), "{}", run.stderr);
    assert!(!out.exists(), "no model may be written");
}
