//! `rigidflow train` and `process --rigidity rtn --model` end to end, at a toy size so
//! the test is fast: a model is trained, saved, loaded back and used for a log.

mod common;
use common::*;
use std::path::Path;

/// `process LOG EXTRA` into `DIR/NAME.mcap`, then `eval --json` of it against the log.
fn process_and_eval(dir: &Path, log: &Path, extra: &[&str], name: &str) -> serde_json::Value {
    let out = dir.join(format!("{name}.mcap"));
    process_ok(log, &out, extra);
    eval(&out, log)
}

/// `process LOG EXTRA` must stop as a bad argument (exit 2) saying `why`, and write no
/// output.
fn refused_as_bad_arguments(log: &Path, extra: &[&str], why: &str) {
    let out = log.with_file_name("refused.mcap");
    let run = process_run(log, &out, extra);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains(why), "{}", run.stderr);
    assert!(!out.exists());
}

/// The mean over pairs of the rigidity mask's mean IoU, from an `eval --json` report.
fn mean_iou(report: &serde_json::Value) -> f64 {
    all(report)["rigidity_mean_iou"].as_f64().unwrap()
}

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
    // `train --validate` scores the written model on the run's own validation set (the
    // network's size from the model): the same figures as the run's final validation.
    let last = |text: &str| -> String {
        let line = text.lines().rfind(|l| l.contains("validation of")).unwrap();
        line.split_once("validation of").unwrap().1.to_string()
    };
    let at_the_end = last(&run.stderr);
    let validated = rigidflow(&[
        "train",
        "--validate",
        model.to_str().unwrap(),
        "--pairs",
        "4",
    ]);
    assert_eq!(validated.code, 0, "{}", validated.stderr);
    assert_eq!(last(&validated.stdout), at_the_end);
    assert!(at_the_end.contains("pooled over pixels"), "{at_the_end}");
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
    let run = process_ok(
        &log,
        &out,
        &[
            "--flow",
            "gt",
            "--rigidity",
            "rtn",
            "--model",
            model.to_str().unwrap(),
        ],
    );
    assert!(run.stdout.contains(": 2 pairs"), "{}", run.stdout);
    // The shipped model (built into the binary) loads and runs too.
    process_ok(&log, &out, &["--flow", "gt", "--rigidity", "rtn"]);
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a model").unwrap();
    let run = process_run(
        &log,
        &out,
        &["--rigidity", "rtn", "--model", bad.to_str().unwrap()],
    );
    assert_eq!(run.code, 1);
    assert!(run.stderr.contains("bad.safetensors"), "{}", run.stderr);
}

/// The shipped model (built into the binary, the default `--rigidity rtn`) beats the
/// trivial "all rigid" mask on a synthetic `high` sequence it was not trained on: its raw
/// mask (no geometric check) has a clearly higher mean IoU against the ground truth. A
/// model that learned nothing scores like "all rigid" (about half of the mean IoU, since
/// the moving class is missed entirely), so this fails for a broken or untrained model.
#[test]
fn shipped_model_beats_all_rigid_on_synth_high() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    let run = rigidflow(&[
        "synth",
        "--preset",
        "high",
        "--seed",
        "424242",
        "--frames",
        "6",
        "--width",
        "160",
        "--height",
        "120",
        "-o",
        log.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let iou = |extra: &[&str], name: &str| -> f64 {
        mean_iou(&process_and_eval(dir.path(), &log, extra, name))
    };
    let all_rigid = iou(&["--rigidity", "none"], "all_rigid");
    let shipped = iou(&["--no-rigidity-check"], "shipped");
    assert!(
        shipped > all_rigid + 0.2 && shipped > 0.5,
        "shipped RTN mean IoU {shipped:.3} vs all rigid {all_rigid:.3}"
    );
}

/// Two ways to a sharper output mask, on a held-out `high` log (seed 202 of the model
/// card's table, 6 frames at 320 × 240), each against the plain network mask
/// (`--no-depth-guide`):
/// - the default depth-guided filter (0.757 → 0.886 when written);
/// - `--rtn-output-size`, a larger-input RTN pass (0.757 → 0.813 when written, before
///   the filter was the default).
///
/// The output pass leaves every pair's camera motion bit-identical: it only draws the
/// output mask. The depth guide also sharpens the mask the geometric check starts from,
/// so it moves the camera motion, and must not make it worse: its mean EF EPE may be at
/// most 0.02 px above the unguided run's (0.681 → 0.641 px when written). A conflicting
/// flag is refused as a bad argument.
#[test]
fn sharper_masks_and_the_pose() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    synth_ok(&log, ("high", "202", "6"), ("320", "240"), &[]);
    let unguided = process_and_eval(dir.path(), &log, &["--no-depth-guide"], "unguided");
    let guided = process_and_eval(dir.path(), &log, &[], "guided");
    let sharp = process_and_eval(
        dir.path(),
        &log,
        &["--no-depth-guide", "--rtn-output-size", "256x192"],
        "sharp",
    );
    let pairs = |r: &serde_json::Value| r["pairs"].as_array().unwrap().clone();
    assert_eq!(pairs(&unguided).len(), 5);
    for (a, b) in pairs(&unguided).iter().zip(&pairs(&sharp)) {
        for key in ["rpe_t_m", "rpe_r_deg", "ef_epe_px"] {
            assert_eq!(a[key], b[key], "pair {}: {key}", a["pair"]);
        }
    }
    let mean_ef = |r: &serde_json::Value| {
        let p = pairs(r);
        p.iter()
            .map(|p| p["ef_epe_px"].as_f64().unwrap())
            .sum::<f64>()
            / p.len() as f64
    };
    let (ef_unguided, ef_guided) = (mean_ef(&unguided), mean_ef(&guided));
    assert!(
        ef_guided <= ef_unguided + 0.02,
        "mean EF EPE {ef_unguided:.3} → {ef_guided:.3} px with the depth guide"
    );
    assert!(
        pairs(&unguided)
            .iter()
            .zip(&pairs(&guided))
            .any(|(a, b)| a["ef_epe_px"] != b["ef_epe_px"]),
        "the depth guide did not reach the geometric check"
    );
    let base = mean_iou(&unguided);
    let (with_guide, with_pass) = (mean_iou(&guided), mean_iou(&sharp));
    assert!(
        with_guide > base + 0.05,
        "mean IoU {base:.3} → {with_guide:.3} (depth guide)"
    );
    assert!(
        with_pass > base + 0.02,
        "mean IoU {base:.3} → {with_pass:.3} (output pass)"
    );
    refused_as_bad_arguments(
        &log,
        &["--rigidity", "none", "--rtn-output-size", "256x192"],
        "--rtn-output-size needs --rigidity rtn",
    );
}

/// `--pose rtn`, the paper's "Our RTN Pose" row, on a held-out `high` log: every pair's
/// written camera motion is the shipped network's pose for that pair, computed here from
/// the log's frames through the library (to float rounding of the message); eval counts
/// none of its pairs as failures (the unrefined pose is that method's estimate); the
/// stats name the method; and it is refused without the network.
#[test]
fn the_network_pose_alone() {
    use rigidflow::log::auxiliary::{AuxMessage, AuxReader};
    use rigidflow::log::discovery::RgbdOptions;
    use rigidflow::log::rgbd::RgbdReader;
    use rigidflow::log::scan::scan;
    use rigidflow::log::{topics, LogReader};
    use rigidflow::rtn::RtnModel;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("high.mcap");
    synth_ok(&log, ("high", "424243", "6"), ("160", "120"), &[]);
    let report = process_and_eval(dir.path(), &log, &["--pose", "rtn"], "alone");
    let group = all(&report);
    assert_eq!(group["pairs"], 5);
    assert_eq!(group["failures"], 0, "{group}");
    let out = dir.path().join("alone.mcap");
    let model =
        RtnModel::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/rtn.safetensors"))
            .unwrap();
    let reader = LogReader::open(&log).unwrap();
    let streams = scan(&reader, |_| {})
        .unwrap()
        .rgbd_streams(&log, &RgbdOptions::default())
        .unwrap();
    let frames: Vec<_> = RgbdReader::new(&reader, &streams)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let out_reader = LogReader::open(&out).unwrap();
    let mut written = AuxReader::new(&out_reader, &[topics::CAMERA_MOTION]).unwrap();
    for pair in frames.windows(2) {
        let network = model.infer(&pair[0], &pair[1]).unwrap().cam1_from_cam0;
        let Some(AuxMessage::Transform(c1)) = written
            .take(topics::CAMERA_MOTION, pair[0].stamp_ns)
            .unwrap()
        else {
            panic!("no camera motion at {}", pair[0].stamp_ns)
        };
        let dt_m = (c1.translation.vector - network.translation.vector).norm();
        let dr_rad = c1.rotation.angle_to(&network.rotation);
        assert!(dt_m < 1e-9 && dr_rad < 1e-6, "{c1} vs {network}");
    }
    let summary = read_with_python(&out, dir.path());
    for stats in py_messages(&summary, "/rigidflow/stats") {
        assert_eq!(stats["fields"]["pose_source"], "rtn", "{stats}");
    }
    refused_as_bad_arguments(
        &log,
        &["--rigidity", "gt", "--pose", "rtn"],
        "--pose rtn needs --rigidity rtn",
    );
}
