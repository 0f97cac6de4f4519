//! `rigidflow adapt`: fine-tuning the RTN on unlabelled real logs. What a user relies on:
//! the model it writes is one `process --model` takes, the same run gives the same file
//! bit for bit, a run stopped and resumed gives the file of an uninterrupted one, and a
//! checkpoint folder of another run or a bad log is refused with a clear error; and the
//! teacher works: adapting on a static room the network calls moving makes its own
//! mask there static while it still finds movers. (The figures on held-out real pairs
//! are in models/README.md, "Adaptation to your camera".)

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

/// The network's own mask (no check, no depth guide, its 0.5 threshold) of `model`.
fn raw(input: &Path, out: &Path, model: Option<&Path>) {
    let mut extra = vec![
        "--no-rigidity-check",
        "--no-depth-guide",
        "--rigid-probability",
        "0.5",
    ];
    if let Some(m) = model {
        extra.extend(["--model", m.to_str().unwrap()]);
    }
    process_ok(input, out, &extra);
}

/// Mean rigid fraction of an output's masks, read by scripts/score_rigidity.py.
fn rigid_mean(out: &Path) -> f64 {
    let rigid = fractions(&score(out, None), "rigid");
    rigid.iter().sum::<f64>() / rigid.len() as f64
}

#[test]
fn adapting_on_a_static_room_makes_the_networks_own_mask_static_and_keeps_movers() {
    // The built-in sample is a static room the shipped network calls about 96 % moving.
    // 40 steps on its 4 pairs (lr 1e-3, 16 synthetic pairs): the network's own mask there
    // must come out at least 80 % rigid (the geometry's targets were learnt), and on a
    // synthetic scene with movers (about half the pixels) its mask must still find them:
    // mean IoU at least 0.4, where a mask that calls everything rigid scores about 0.25
    // (0.55 measured; the shipped network 0.69).
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("adapted.safetensors");
    let run = rigidflow(&[
        "adapt",
        sample().to_str().unwrap(),
        "-o",
        model.to_str().unwrap(),
        "--steps",
        "40",
        "--lr",
        "1e-3",
        "--synth-pairs",
        "16",
        "--validation-pairs",
        "0",
        "--checkpoint-every",
        "0",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let (before, after) = (
        dir.path().join("before.mcap"),
        dir.path().join("after.mcap"),
    );
    raw(&sample(), &before, None);
    raw(&sample(), &after, Some(&model));
    let (b, a) = (rigid_mean(&before), rigid_mean(&after));
    assert!(
        b < 0.3,
        "the shipped network's own mask of the sample: {b:.3} rigid"
    );
    assert!(
        a >= 0.8,
        "after adapting on it: {a:.3} rigid (before {b:.3})"
    );
    let scene = dir.path().join("high.mcap");
    synth_ok(&scene, ("high", "201", "6"), ("320", "240"), &[]);
    let movers = dir.path().join("movers.mcap");
    raw(&scene, &movers, Some(&model));
    let iou = all(&eval(&movers, &scene))["rigidity_mean_iou"]
        .as_f64()
        .unwrap();
    assert!(
        iou >= 0.4,
        "mean IoU {iou:.3} on a scene with movers after adapting"
    );
}
