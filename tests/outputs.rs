//! The output log as users meet it (issue 25): `--outputs` chooses what is written; the
//! default is lean and made of standard messages that Foxglove's Python reader decodes
//! and Rerun's own MCAP loader (`rerun mcap convert`, read back with the Rerun SDK) turns
//! into transforms, points and images for every pair; every output carries a provenance
//! record whose input hash Python's hashlib confirms; `eval` refuses an output that was
//! not made from its --gt log, and `--skip-existing` skips a run already done.

mod common;
use common::*;

use std::path::Path;
use std::process::Command;

use serde_json::Value;

const FRAMES: &str = "4";
const PAIRS: u64 = 3;

/// The default topics, one message per pair each except `/tf` (one pose per frame).
const DEFAULT_TOPICS: [&str; 7] = [
    "/rigidflow/camera_info",
    "/rigidflow/camera_motion",
    "/rigidflow/points",
    "/rigidflow/rigidity",
    "/rigidflow/rigidity_overlay/compressed",
    "/rigidflow/stats",
    "/tf",
];

/// scripts/check_outputs.py's view of `out` (and of `input`'s hash).
fn check(out: &Path, input: &Path) -> Value {
    script_json(
        python(),
        "check_outputs.py",
        &[out.as_os_str(), input.as_os_str()],
    )
}

fn topic_names(v: &Value) -> Vec<String> {
    v["topics"].as_object().unwrap().keys().cloned().collect()
}

fn assert_all_decode(v: &Value) {
    for (topic, t) in v["topics"].as_object().unwrap() {
        assert_eq!(t["decode_errors"], 0, "{topic}: {t}");
    }
}

/// A scene with movers (`mid`, 320×240) and its default output.
fn processed(dir: &Path, name: &str, seed: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let input = dir.join(format!("{name}.mcap"));
    if !input.exists() {
        synth_ok(&input, ("mid", seed, FRAMES), ("320", "240"), &[]);
    }
    let out = dir.join(format!("{name}.out.mcap"));
    process_ok(&input, &out, &["--flow", "gt", "--rigidity", "gt"]);
    (input, out)
}

/// The default output holds exactly the default topics, each decodable by Foxglove's
/// reader; the cloud has the documented fields, finite points in front of the camera and
/// both classes; the overlay is a JPEG of the input's size; `/tf` gives one pose per
/// frame from `world` to the input's optical frame, starting at the identity; the
/// provenance names the input by the hash Python computes, and says the run completed.
#[test]
fn the_default_output_is_standard_messages_with_provenance() {
    let dir = tempfile::tempdir().unwrap();
    let (input, out) = processed(dir.path(), "mid", "5");
    let v = check(&out, &input);
    assert_eq!(topic_names(&v), DEFAULT_TOPICS);
    assert_all_decode(&v);
    for topic in DEFAULT_TOPICS {
        let want = if topic == "/tf" { PAIRS + 1 } else { PAIRS };
        assert_eq!(v["topics"][topic]["messages"], want, "{topic}");
    }
    let points = v["points"].as_array().unwrap();
    assert_eq!(points.len() as u64, PAIRS);
    for p in points {
        assert_eq!(
            p["fields"],
            serde_json::json!([
                "x",
                "y",
                "z",
                "scene_flow_x",
                "scene_flow_y",
                "scene_flow_z",
                "rigid"
            ])
        );
        assert_eq!(p["frame_id"], "camera_color_optical_frame");
        assert!(p["n"].as_u64().unwrap() > 1000, "{p}");
        assert!(p["finite_xyz"].as_bool().unwrap() && p["min_z"].as_f64().unwrap() > 0.0);
        // Ground-truth rigidity of a scene with movers: both classes, nothing else.
        let classes: Vec<&String> = p["rigid"].as_object().unwrap().keys().collect();
        assert_eq!(classes, ["0", "1"], "{p}");
        assert!(p["flow_known"].as_u64().unwrap() > 0);
    }
    for img in v["images"].as_array().unwrap() {
        assert_eq!(img["format"], "jpeg");
        assert_eq!(img["size"], serde_json::json!([320, 240]));
    }
    let tf = v["tf"].as_array().unwrap();
    assert_eq!(tf.len() as u64, PAIRS + 1);
    assert_eq!(tf[0]["t"], serde_json::json!([0.0, 0.0, 0.0]));
    let stamps: Vec<u64> = tf.iter().map(|t| t["stamp_ns"].as_u64().unwrap()).collect();
    assert!(stamps.windows(2).all(|w| w[0] < w[1]), "{stamps:?}");
    for t in tf {
        assert_eq!(
            (t["parent"].as_str(), t["child"].as_str()),
            (Some("world"), Some("camera_color_optical_frame"))
        );
        assert!((t["q_norm"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    }
    let prov = &v["provenance"];
    assert_eq!(prov["input_sha256"], v["input_sha256"], "{prov}");
    assert_eq!(prov["input"], "mid.mcap");
    assert_eq!(prov["status"], "complete");
    assert_eq!(prov["command"], "process");
    assert_eq!(prov["model"], "none", "--rigidity gt uses no model");
    assert!(
        prov["config"].as_str().unwrap().contains("--flow gt"),
        "{prov}"
    );
    assert_eq!(prov["version"], env!("CARGO_PKG_VERSION"));

    // `inspect` prints the record.
    let run = rigidflow(&["inspect", out.to_str().unwrap()]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stdout
            .contains("provenance: metadata record \"rigidflow\""),
        "{}",
        run.stdout
    );
    assert!(
        run.stdout.contains(v["input_sha256"].as_str().unwrap()),
        "{}",
        run.stdout
    );
}

/// Rerun's own MCAP loader converts the default output without a decode error, and the
/// recording has, for every pair, a transform on `/tf` (one per frame), a point cloud,
/// the overlay image and the pinhole that places the images in 3D (without it Rerun's
/// 3D view of the output draws nothing: the images' frame has no path to `world`).
#[test]
fn rerun_loads_the_default_output_as_transforms_points_and_images() {
    let dir = tempfile::tempdir().unwrap();
    let (_, out) = processed(dir.path(), "mid", "6");
    let rrd = dir.path().join("out.rrd");
    let rerun = rerun_python().with_file_name("rerun");
    let run = Command::new(&rerun)
        .args(["mcap", "convert"])
        .arg(&out)
        .arg("-o")
        .arg(&rrd)
        .output()
        .expect("run rerun mcap convert");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "rerun mcap convert: {stderr}");
    for bad in ["ERROR", "Failed", "Unsupported", "error"] {
        assert!(
            !stderr.contains(bad),
            "rerun mcap convert said {bad}:\n{stderr}"
        );
    }
    let rec = read_rrd(&rrd);
    let rows_with = |entity: &str, component: &str| -> u64 {
        rec["entities"][entity]["rows"]
            .as_array()
            .map_or(0, |rows| {
                rows.iter().filter(|r| r.get(component).is_some()).count() as u64
            })
    };
    assert_eq!(
        rows_with("/tf", "Transform3D:translation"),
        PAIRS + 1,
        "{}",
        rec["entities"]["/tf"]
    );
    assert_eq!(rows_with("/tf", "Transform3D:child_frame"), PAIRS + 1);
    assert_eq!(rows_with("/rigidflow/points", "Points3D:positions"), PAIRS);
    assert_eq!(
        rows_with("/rigidflow/camera_info", "Pinhole:image_from_camera"),
        PAIRS
    );
    assert_eq!(
        rows_with(
            "/rigidflow/rigidity_overlay/compressed",
            "EncodedImage:blob"
        ),
        PAIRS
    );
}

/// `--outputs all` writes every topic, all decodable, the renderings as JPEGs; a typo
/// is refused (exit 2) with the choices; `-NAME` takes an output out.
#[test]
fn outputs_are_selectable() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    synth_ok(&input, ("mid", "7", FRAMES), ("320", "240"), &[]);
    let out = dir.path().join("all.mcap");
    process_ok(
        &input,
        &out,
        &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
    );
    let v = check(&out, &input);
    assert_all_decode(&v);
    assert_eq!(
        v["topics"].as_object().unwrap().len(),
        14,
        "{:?}",
        topic_names(&v)
    );
    for topic in [
        "/rigidflow/optical_flow",
        "/rigidflow/ego_flow",
        "/rigidflow/projected_scene_flow",
        "/rigidflow/scene_flow",
    ] {
        assert_eq!(v["topics"][topic]["schema"], "sensor_msgs/msg/Image");
        assert_eq!(v["topics"][topic]["messages"], PAIRS);
    }
    assert_eq!(v["images"].as_array().unwrap().len() as u64, 4 * PAIRS);

    let out = dir.path().join("some.mcap");
    process_ok(
        &input,
        &out,
        &[
            "--flow",
            "gt",
            "--rigidity",
            "gt",
            "--outputs",
            "default,-points,scene_flow",
        ],
    );
    let v = check(&out, &input);
    let topics = topic_names(&v);
    assert!(
        !topics.iter().any(|t| t == "/rigidflow/points"),
        "{topics:?}"
    );
    assert!(
        topics.iter().any(|t| t == "/rigidflow/scene_flow"),
        "{topics:?}"
    );

    let run = process_run(
        &input,
        &dir.path().join("bad.mcap"),
        &["--outputs", "default,sceneflow"],
    );
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("sceneflow") && run.stderr.contains("scene_flow"),
        "{}",
        run.stderr
    );
}

/// `eval` refuses (exit 2) an output given in the place of its ground truth and an output
/// of another input, naming both; `--no-provenance-check` scores it anyway. On the lean
/// default output it still scores EF EPE, RPE and IoU (the ego flow recomputed from the
/// camera motion) and says the flow EPE needs the raw flow.
#[test]
fn eval_checks_where_an_output_came_from() {
    let dir = tempfile::tempdir().unwrap();
    let (input, out) = processed(dir.path(), "a", "8");
    let (other, _) = processed(dir.path(), "b", "9");
    let p = |p: &Path| p.to_str().unwrap().to_string();

    let ok = rigidflow(&["eval", &p(&out), "--gt", &p(&input), "--json"]);
    assert_eq!(ok.code, 0, "{}", ok.stderr);
    let report: Value = serde_json::from_str(&ok.stdout).unwrap();
    let all = common::all(&report);
    assert!(
        all["ef_epe_px"].as_f64().is_some() && all["rpe_t_m"].as_f64().is_some(),
        "{all}"
    );
    assert!(
        all["flow_epe_px"].is_null(),
        "no raw flow in the default output: {all}"
    );
    assert!(
        ok.stderr.contains("--outputs default,optical_flow"),
        "{}",
        ok.stderr
    );

    let swapped = rigidflow(&["eval", &p(&input), "--gt", &p(&out)]);
    assert_eq!(swapped.code, 2, "{}", swapped.stderr);
    assert!(
        swapped.stderr.contains("no rigidflow provenance record"),
        "{}",
        swapped.stderr
    );

    let wrong = rigidflow(&["eval", &p(&out), "--gt", &p(&other)]);
    assert_eq!(wrong.code, 2, "{}", wrong.stderr);
    assert!(
        wrong.stderr.contains("was made from a.mcap") && wrong.stderr.contains("b.mcap"),
        "{}",
        wrong.stderr
    );
    let forced = rigidflow(&[
        "eval",
        &p(&out),
        "--gt",
        &p(&other),
        "--no-provenance-check",
    ]);
    assert_eq!(forced.code, 0, "{}", forced.stderr);
}

/// `--skip-existing` leaves an output of the same input and settings as it is, and
/// processes again when a setting that changes the output differs.
#[test]
fn skip_existing_skips_only_a_run_already_done() {
    const SKIPPED: &str = "skipped (--skip-existing)";
    let dir = tempfile::tempdir().unwrap();
    let (input, out) = processed(dir.path(), "s", "10");
    let before = std::fs::read(&out).unwrap();
    let modified = std::fs::metadata(&out).unwrap().modified().unwrap();
    let gt = ["--flow", "gt", "--rigidity", "gt", "--skip-existing"];
    let run = process_ok(&input, &out, &gt);
    assert!(run.stderr.contains(SKIPPED), "{}", run.stderr);
    assert_eq!(
        std::fs::metadata(&out).unwrap().modified().unwrap(),
        modified
    );
    // Threads do not change the output: still skipped.
    let run = process_ok(&input, &out, &[&gt[..], &["--threads", "1"]].concat());
    assert!(run.stderr.contains(SKIPPED), "{}", run.stderr);
    // Another point density does.
    let run = process_ok(&input, &out, &[&gt[..], &["--point-stride", "3"]].concat());
    assert!(!run.stderr.contains(SKIPPED), "{}", run.stderr);
    assert_ne!(std::fs::read(&out).unwrap(), before);
}
