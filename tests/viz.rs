//! The Rerun check (issue 8): `rigidflow view` turns a processed log into a recording that
//! the Rerun SDK of the matching version (Python `rerun-sdk==0.36.3`, installed by this
//! test into target/rerun-venv) reads back with every entity for every pair, and the
//! values it holds agree with the MCAP logs they came from (read with rigidflow's reader).

mod common;
use common::*;

use std::path::Path;
use std::process::Command;

use rigidflow::camera::Se3;
use rigidflow::log::auxiliary::{AuxMessage, AuxReader};
use rigidflow::log::rgbd::RgbdReader;
use rigidflow::log::scan::scan;
use rigidflow::log::{topics, LogReader};
use serde_json::Value;

const PAIRS: usize = 3;

fn ok(args: &[&str]) -> Run {
    let run = rigidflow(args);
    assert_eq!(run.code, 0, "rigidflow {args:?}:\n{}", run.stderr);
    run
}

fn synth(out: &Path, width: &str, height: &str) {
    synth_ok(out, ("high", "3", "4"), (width, height), &[]);
}

/// What the MCAP logs say about each pair: stamps, stats, rigid pixel counts, C1.
struct Truth {
    stamps: Vec<u64>,
    inliers: Vec<f64>,
    points_used: Vec<f64>,
    residual_px: Vec<f64>,
    rigid_pixels: Vec<u64>,
    cam1_from_cam0: Vec<Se3>,
    intrinsics: rigidflow::camera::Intrinsics,
    depth_valid: Vec<u64>,
}

fn truth(input: &Path, output: &Path) -> Truth {
    let reader = LogReader::open(input).unwrap();
    let log = scan(&reader, |_| {}).unwrap();
    let streams = log.rgbd_streams(input, &Default::default()).unwrap();
    let frames: Vec<_> = RgbdReader::new(&reader, &streams)
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    let out_reader = LogReader::open(output).unwrap();
    let mut aux = AuxReader::new(
        &out_reader,
        &[topics::STATS, topics::RIGIDITY, topics::CAMERA_MOTION],
    )
    .unwrap();
    let mut t = Truth {
        stamps: Vec::new(),
        inliers: Vec::new(),
        points_used: Vec::new(),
        residual_px: Vec::new(),
        rigid_pixels: Vec::new(),
        cam1_from_cam0: Vec::new(),
        intrinsics: frames[0].intrinsics,
        depth_valid: Vec::new(),
    };
    for f in &frames[..frames.len() - 1] {
        let s = f.stamp_ns;
        t.stamps.push(s);
        t.depth_valid
            .push(f.depth_m.data.iter().filter(|d| **d > 0.0).count() as u64);
        match aux.take(topics::STATS, s).unwrap() {
            Some(AuxMessage::Stats {
                points_used,
                inliers,
                residual_px,
                ..
            }) => {
                t.inliers.push(inliers as f64);
                t.points_used.push(points_used as f64);
                t.residual_px.push(residual_px as f64);
            }
            other => panic!("stats at {s}: {other:?}"),
        }
        match aux.take(topics::RIGIDITY, s).unwrap() {
            Some(AuxMessage::Mask(m)) => t
                .rigid_pixels
                .push(m.data.iter().filter(|&&v| v >= 128).count() as u64),
            other => panic!("rigidity at {s}: {other:?}"),
        }
        match aux.take(topics::CAMERA_MOTION, s).unwrap() {
            Some(AuxMessage::Transform(c1)) => t.cam1_from_cam0.push(c1),
            other => panic!("camera motion at {s}: {other:?}"),
        }
    }
    t
}

fn entity<'a>(rec: &'a Value, path: &str) -> &'a Value {
    rec["entities"]
        .get(path)
        .unwrap_or_else(|| panic!("the recording has no entity {path}"))
}

/// The rows of `path` that carry `component`, with their frame indices 0..PAIRS and
/// `log_time` = the pair's frame-t stamp.
fn per_pair<'a>(rec: &'a Value, path: &str, component: &str, stamps: &[u64]) -> Vec<&'a Value> {
    let rows: Vec<&Value> = entity(rec, path)["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r.get(component).is_some())
        .collect();
    let frames: Vec<u64> = rows.iter().map(|r| r["frame"].as_u64().unwrap()).collect();
    assert_eq!(
        frames,
        (0..PAIRS as u64).collect::<Vec<_>>(),
        "{path} {component}: one row per pair"
    );
    let times: Vec<u64> = rows
        .iter()
        .map(|r| r["log_time"].as_u64().unwrap())
        .collect();
    assert_eq!(times, stamps, "{path}: log_time is frame t's stamp");
    rows.iter().map(|r| &r[component]).collect()
}

fn scalars(rec: &Value, name: &str, stamps: &[u64]) -> Vec<f64> {
    per_pair(rec, &format!("/stats/{name}"), "Scalars:scalars", stamps)
        .iter()
        .map(|v| v[0].as_f64().unwrap_or(f64::NAN)) // null = NaN (JSON has none)
        .collect()
}

fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x.is_nan() && y.is_nan()) || (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}: {a:?} vs {b:?}"
        );
    }
}

/// `view OUT.mcap --input IN.mcap --rrd R.rrd`: every entity of issue 8 for every pair,
/// with values equal to the MCAPs'.
#[test]
fn view_writes_every_entity_for_every_pair() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("x.mcap");
    let output = dir.path().join("out.mcap");
    let rrd = dir.path().join("r.rrd");
    synth(&input, "64", "48");
    process_ok(
        &input,
        &output,
        &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
    );
    let run = ok(&[
        "view",
        output.to_str().unwrap(),
        "--input",
        input.to_str().unwrap(),
        "--rrd",
        rrd.to_str().unwrap(),
    ]);
    assert!(run.stdout.contains("3 pairs"), "{}", run.stdout);
    assert!(rrd.exists(), "the recording is at its name");
    assert!(
        !dir.path().join("r.rrd.partial").exists(),
        "the partial file was renamed"
    );
    let rec = read_rrd(&rrd);
    let t = truth(&input, &output);
    assert_eq!(rec["rerun_sdk"], "0.36.3");
    assert_eq!(rec["recordings"].as_array().unwrap().len(), 1);
    assert_eq!(rec["recordings"][0]["application_id"], "rigidflow");
    assert!(
        rec["blueprints"].as_u64().unwrap() >= 1,
        "a default blueprint is sent"
    );

    // Annotation context: the two rigidity classes, at the world root.
    let ctx = &entity(&rec, "/world")["static"];
    let ctx = ctx
        .as_array()
        .unwrap()
        .iter()
        .find_map(|r| r.get("AnnotationContext:context"))
        .expect("an annotation context at /world");
    assert_eq!(
        ctx,
        &serde_json::json!([{"id": 1, "label": "moving"}, {"id": 2, "label": "rigid"}])
    );

    // Camera trajectory = the composed C1 of the output, world = frame 0's camera.
    let translations = per_pair(&rec, "/world/camera", "Transform3D:translation", &t.stamps);
    let mut world_from_cam = Se3::identity();
    for (k, tr) in translations.iter().enumerate() {
        let want = world_from_cam.translation.vector;
        let got: Vec<f64> = tr
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        close(
            &got,
            &[want.x, want.y, want.z],
            1e-5,
            &format!("camera at pair {k}"),
        );
        world_from_cam *= t.cam1_from_cam0[k].inverse();
    }

    // The pinhole of the input's intrinsics (Rerun's pixel centres at +0.5), RDF.
    let pinhole = &entity(&rec, "/world/camera/image")["rows"][0];
    let k = &t.intrinsics;
    let m: Vec<f64> = pinhole["Pinhole:image_from_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    close(
        &m,
        &[k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx + 0.5, k.cy + 0.5, 1.0],
        1e-6,
        "pinhole",
    );
    assert_eq!(
        pinhole["Pinhole:resolution"],
        serde_json::json!([64.0, 48.0])
    );

    // Images: one per pair each, at full size.
    for path in [
        "/world/camera/image/color",
        "/world/camera/image/optical_flow",
        "/world/camera/image/ego_flow",
        "/world/camera/image/projected_scene_flow",
    ] {
        for f in per_pair(&rec, path, "Image:format", &t.stamps) {
            assert_eq!(
                (f["width"].as_u64(), f["height"].as_u64()),
                (Some(64), Some(48)),
                "{path}"
            );
        }
    }
    let depth = per_pair(
        &rec,
        "/world/camera/image/depth",
        "DepthImage:buffer",
        &t.stamps,
    );
    for (k, d) in depth.iter().enumerate() {
        assert_eq!(d["bytes"], 64 * 48 * 4, "f32 depth");
        assert_eq!(
            d["valid"].as_u64().unwrap(),
            t.depth_valid[k],
            "valid depth pixels"
        );
    }
    for m in per_pair(
        &rec,
        "/world/camera/image/depth",
        "DepthImage:meter",
        &t.stamps,
    ) {
        assert_eq!(m.as_f64(), Some(1.0), "depth in metres");
    }
    let seg = per_pair(
        &rec,
        "/world/camera/image/rigidity",
        "SegmentationImage:buffer",
        &t.stamps,
    );
    for (k, s) in seg.iter().enumerate() {
        let rigid = s["classes"].get("2").and_then(Value::as_u64).unwrap_or(0);
        let moving = s["classes"].get("1").and_then(Value::as_u64).unwrap_or(0);
        assert_eq!(rigid, t.rigid_pixels[k], "pair {k}: rigid pixels");
        assert_eq!(
            rigid + moving,
            64 * 48,
            "pair {k}: every pixel classed 1 or 2"
        );
        assert!(moving > 0, "preset high has moving pixels");
    }

    // 3D: points classed by rigidity, arrows for moving points.
    for p in per_pair(&rec, "/world/points", "Points3D:class_ids", &t.stamps) {
        let n = p["n"].as_u64().unwrap();
        assert!(n > 0 && n <= 16 * 12, "stride-4 subsampling of 64×48: {n}");
        assert!(p["classes"].get("1").is_some() && p["classes"].get("2").is_some());
    }
    for a in per_pair(&rec, "/world/scene_flow", "Arrows3D:vectors", &t.stamps) {
        assert!(a["n"].as_u64().unwrap() > 0, "moving points have arrows");
    }

    // Statistics equal the output's PairStats.
    close(
        &scalars(&rec, "inliers", &t.stamps),
        &t.inliers,
        0.0,
        "inliers",
    );
    close(
        &scalars(&rec, "points_used", &t.stamps),
        &t.points_used,
        0.0,
        "points_used",
    );
    close(
        &scalars(&rec, "residual_px", &t.stamps),
        &t.residual_px,
        1e-6,
        "residual_px",
    );
    let ratio: Vec<f64> = t
        .rigid_pixels
        .iter()
        .map(|&r| r as f64 / (64.0 * 48.0))
        .collect();
    close(
        &scalars(&rec, "rigid_ratio", &t.stamps),
        &ratio,
        1e-9,
        "rigid_ratio",
    );
}

/// Without --input and without a sink flag: OUT.rrd beside OUT.mcap, images at half size
/// and JPEG, no colour, depth or 3D points (nothing to back-project).
#[test]
fn view_defaults_to_an_rrd_beside_the_log_and_honours_scale_and_jpeg() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("x.mcap");
    let output = dir.path().join("out.mcap");
    synth(&input, "64", "48");
    process_ok(
        &input,
        &output,
        &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
    );
    ok(&[
        "view",
        output.to_str().unwrap(),
        "--viz-scale",
        "2",
        "--viz-jpeg",
        "80",
    ]);
    let rrd = dir.path().join("out.rrd");
    assert!(rrd.exists(), "default output OUT.rrd");
    let rec = read_rrd(&rrd);
    let stamps = truth(&input, &output).stamps;
    for f in per_pair(
        &rec,
        "/world/camera/image/optical_flow",
        "EncodedImage:blob",
        &stamps,
    ) {
        assert_eq!(f["jpeg"], true, "flow pictures as JPEG");
    }
    for f in per_pair(
        &rec,
        "/world/camera/image/rigidity",
        "SegmentationImage:format",
        &stamps,
    ) {
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(32), Some(24))
        );
    }
    per_pair(&rec, "/world/camera", "Transform3D:translation", &stamps);
    per_pair(&rec, "/stats/inliers", "Scalars:scalars", &stamps);
    for absent in [
        "/world/camera/image/color",
        "/world/camera/image/depth",
        "/world/points",
    ] {
        assert!(
            rec["entities"].get(absent).is_none(),
            "{absent} needs the input log"
        );
    }
}

/// Bad input is named: a log that is not a rigidflow output, an input of another size,
/// and --spawn without a viewer on PATH. No recording is left behind.
#[test]
fn view_names_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("x.mcap");
    let small = dir.path().join("small.mcap");
    let output = dir.path().join("out.mcap");
    synth(&input, "64", "48");
    synth(&small, "32", "24");
    process_ok(
        &input,
        &output,
        &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
    );

    let rrd = dir.path().join("a.rrd");
    let run = rigidflow(&[
        "view",
        input.to_str().unwrap(),
        "--rrd",
        rrd.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("x.mcap") && run.stderr.contains("/rigidflow/"),
        "{}",
        run.stderr
    );
    assert!(!rrd.exists() && !dir.path().join("a.rrd.partial").exists());

    let run = rigidflow(&[
        "view",
        output.to_str().unwrap(),
        "--input",
        small.to_str().unwrap(),
        "--rrd",
        rrd.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("pair 0") && run.stderr.contains("32×24"),
        "{}",
        run.stderr
    );
    assert!(!rrd.exists() && !dir.path().join("a.rrd.partial").exists());

    let out = Command::new(env!("CARGO_BIN_EXE_rigidflow"))
        .args(["view", output.to_str().unwrap(), "--spawn"])
        .env("PATH", dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("--spawn") && stderr.contains("rerun-sdk==0.36.3"),
        "{stderr}"
    );
}

/// `process --rrd` at the default recording settings, opened as a new user would (issue
/// 25): the default 3D view does not back-project the depth (it would bury the rigidity
/// colours) and shows the colour image in the frustum; the recording opens paused on the
/// first pair; the camera's trajectory grows by one position a pair; the stage-ms tab
/// has every stage's time for every pair; and no drawn scene-flow arrow is a streak
/// across a depth edge or onto an occluded point. Exact flows on a `high` scene at
/// 320×240, whose objects move at most ~0.25 m a frame: before the unknown-motion rule,
/// arrows up to 4 m were drawn on this scene.
#[test]
fn process_rrd_shows_the_truth_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("x.mcap");
    let output = dir.path().join("out.mcap");
    let rrd = dir.path().join("r.rrd");
    synth_ok(&input, ("high", "3", "7"), ("320", "240"), &[]);
    process_ok(
        &input,
        &output,
        &[
            "--flow",
            "gt",
            "--rigidity",
            "gt",
            "--rrd",
            rrd.to_str().unwrap(),
        ],
    );
    let rec = read_rrd(&rrd);
    let pairs = 6;

    // The 3D view: everything under /world but the images other than colour.
    let bp = &rec["blueprint"];
    let views = bp["views"].as_array().unwrap();
    let world = views
        .iter()
        .find(|v| v["class"][0] == "3D")
        .expect("a 3D view");
    assert_eq!(world["origin"][0], "/world");
    let contents: Vec<&str> = world["contents"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q.as_str().unwrap())
        .collect();
    assert!(contents.contains(&"+ $origin/**"), "{contents:?}");
    for hidden in [
        "depth",
        "rigidity",
        "optical_flow",
        "ego_flow",
        "projected_scene_flow",
    ] {
        let q = format!("- world/camera/image/{hidden}");
        assert!(contents.contains(&q.as_str()), "{q} not in {contents:?}");
    }
    assert!(
        !contents.iter().any(|q| q.contains("image/color")),
        "the colour image stays in the frustum: {contents:?}"
    );
    // The eye starts behind (z < 0) and above (y < 0, the camera's y points down) the
    // first camera, looking ahead of it (z > 0), the camera's up its own: the frustum
    // stands in the foreground, not at the view's edge.
    let eye = &world["eye"];
    let xyz = |key: &str| -> Vec<f64> {
        let v = &eye[key];
        let v = if v[0].is_array() { &v[0] } else { v };
        v.as_array()
            .unwrap_or_else(|| panic!("eye {key}: {eye}"))
            .iter()
            .map(|c| c.as_f64().unwrap())
            .collect()
    };
    let (position, target, up) = (xyz("position"), xyz("look_target"), xyz("eye_up"));
    assert!(
        position[2] < 0.0 && position[1] < 0.0,
        "eye at {position:?}"
    );
    assert!(
        target[2] > 0.0 && target[0].abs() < 1e-6,
        "looking at {target:?}"
    );
    assert_eq!(up, vec![0.0, -1.0, 0.0]);
    // Still viewable in 2D.
    assert!(views
        .iter()
        .any(|v| v["class"][0] == "2D" && v["origin"][0] == "/world/camera/image/depth"));
    // Paused (PlayState::Paused = 1) on the frame timeline: opens on the first pair.
    assert_eq!(bp["time_panel"]["TimePanelBlueprint:play_state"][0], 1);
    assert_eq!(bp["time_panel"]["TimePanelBlueprint:timeline"][0], "frame");

    // The trajectory: one strip, one more camera position each pair.
    let traj = entity(&rec, "/world/trajectory")["rows"]
        .as_array()
        .unwrap();
    assert_eq!(traj.len(), pairs);
    for (k, row) in traj.iter().enumerate() {
        assert_eq!(row["frame"], k as u64);
        let strips = &row["LineStrips3D:strips"];
        assert_eq!(strips["n"], 1);
        assert_eq!(strips["points"][0], k as u64 + 1, "pair {k}");
    }

    // Per-stage milliseconds, every pair, finite and positive.
    for stage in [
        "flow",
        "rigidity",
        "pose_compose",
        "write",
        "pair_interval",
        "rrd",
    ] {
        let rows = entity(&rec, &format!("/stats/ms/{stage}"))["rows"]
            .as_array()
            .unwrap();
        assert_eq!(rows.len(), pairs, "stats/ms/{stage}");
        for r in rows {
            let ms = r["Scalars:scalars"][0].as_f64();
            assert!(ms.is_some_and(|v| v >= 0.0), "stats/ms/{stage}: {r}");
        }
    }
    let flow_ms: f64 = entity(&rec, "/stats/ms/flow")["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["Scalars:scalars"][0].as_f64().unwrap())
        .sum();
    assert!(flow_ms > 0.0, "the flow stage took some time");

    // Arrows: drawn on every pair, none a streak.
    let arrows = entity(&rec, "/world/scene_flow")["rows"]
        .as_array()
        .unwrap();
    assert_eq!(arrows.len(), pairs);
    for (k, a) in arrows.iter().enumerate() {
        let v = &a["Arrows3D:vectors"];
        assert!(
            v["n"].as_u64().unwrap() > 0,
            "pair {k}: moving points have arrows"
        );
        let max_m = v["max_m"].as_f64().unwrap();
        assert!(max_m < 0.5, "pair {k}: an arrow of {max_m} m");
    }
}
