//! `rigidflow train` and `process --rigidity rtn --model` end to end, at a toy size so
//! the test is fast: a model is trained, saved, loaded back and used for a log.

mod common;
use common::*;

/// A two-step training run writes a loadable model; process uses it (RTN rigidity and
/// pose initialisation) and writes every pair.
#[test]
fn train_then_process_with_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("tiny.safetensors");
    let run = rigidflow(&[
        "train",
        "-o",
        model.to_str().unwrap(),
        "--steps",
        "2",
        "--batch",
        "2",
        "--pairs",
        "4",
        "--width-multiplier",
        "0.125",
        "--input-width",
        "64",
        "--input-height",
        "64",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(model.metadata().unwrap().len() > 1000);
    let log = dir.path().join("s.mcap");
    let run = rigidflow(&[
        "synth",
        "--preset",
        "mid",
        "--frames",
        "3",
        "--width",
        "96",
        "--height",
        "64",
        "-o",
        log.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let out = dir.path().join("o.mcap");
    let run = rigidflow(&[
        "process",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--flow",
        "gt",
        "--rigidity",
        "rtn",
        "--model",
        model.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains(": 2 pairs"), "{}", run.stdout);
    // The shipped model (built into the binary) loads and runs too.
    let run = rigidflow(&[
        "process",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--flow",
        "gt",
        "--rigidity",
        "rtn",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a model").unwrap();
    let run = rigidflow(&[
        "process",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--rigidity",
        "rtn",
        "--model",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1);
    assert!(run.stderr.contains("bad.safetensors"), "{}", run.stderr);
}
