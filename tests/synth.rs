//! `rigidflow synth` end to end: the log is read back (with rigidflow's own reader and
//! with an independent Python/numpy check) and its ground truth must be exact.

mod common;
use common::*;
use std::path::Path;

use rigidflow::camera::Se3;
use rigidflow::log::auxiliary::{AuxMessage, AuxReader};
use rigidflow::log::rgbd::RgbdReader;
use rigidflow::log::scan::scan;
use rigidflow::log::{topics, LogReader, RgbdOptions};

fn synth(out: &Path, preset: &str, seed: &str, frames: &str, extra: &[&str]) {
    synth_ok(out, (preset, seed, frames), ("160", "120"), extra);
}

/// Static visible pixels: the ground-truth flow equals the reprojection of frame t's
/// depth through /gt/camera_motion, median < 0.01 px (the exactness bound),
/// recomputed here from what the log holds with rigidflow's reader; moving pixels differ.
#[test]
fn static_flow_is_the_reprojection_of_depth_through_c1() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("s.mcap");
    synth(&log, "mid", "11", "6", &[]);
    let reader = LogReader::open(&log).unwrap();
    let s = scan(&reader, |_| {}).unwrap();
    let streams = s.rgbd_streams(&log, &RgbdOptions::default()).unwrap();
    let mut aux = AuxReader::new(
        &reader,
        &[
            topics::GT_OPTICAL_FLOW,
            topics::GT_RIGIDITY,
            topics::GT_OCCLUSION,
            topics::GT_CAMERA_MOTION,
        ],
    )
    .unwrap();
    let (mut static_err, mut moving_err) = (Vec::new(), Vec::new());
    let frames: Vec<_> = RgbdReader::new(&reader, &streams)
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(frames.len(), 6);
    for f0 in &frames[..5] {
        let t = f0.stamp_ns;
        let Some(AuxMessage::Flow(flow)) = aux.take(topics::GT_OPTICAL_FLOW, t).unwrap() else {
            panic!("flow")
        };
        let Some(AuxMessage::Mask(rig)) = aux.take(topics::GT_RIGIDITY, t).unwrap() else {
            panic!("rigidity")
        };
        let Some(AuxMessage::Mask(occ)) = aux.take(topics::GT_OCCLUSION, t).unwrap() else {
            panic!("occlusion")
        };
        let Some(AuxMessage::Transform(c1)) = aux.take(topics::GT_CAMERA_MOTION, t).unwrap() else {
            panic!("c1")
        };
        let c1: Se3 = c1;
        let k = f0.intrinsics;
        for y in 0..f0.depth_m.height {
            for x in 0..f0.depth_m.width {
                let d = *f0.depth_m.at(x, y) as f64;
                if d <= 0.0 {
                    continue;
                }
                let p1 = c1 * k.unproject(x as f64, y as f64, d);
                let Some(uv) = k.project(&p1) else { continue };
                let [du, dv] = *flow.at(x, y);
                let e = ((uv.x - x as f64 - du as f64).powi(2)
                    + (uv.y - y as f64 - dv as f64).powi(2))
                .sqrt();
                if *rig.at(x, y) == 255 && *occ.at(x, y) == 0 {
                    static_err.push(e);
                } else if *rig.at(x, y) == 0 {
                    moving_err.push(e);
                }
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (ns, nm) = (static_err.len(), moving_err.len());
    assert!(ns > 10_000 && nm > 1_000, "{ns} static, {nm} moving pixels");
    let ms = median(&mut static_err);
    // Depth is stored as f32 metres, so the reprojection agrees to float precision.
    assert!(ms < 0.01, "static median {ms} px");
    let mm = median(&mut moving_err);
    assert!(
        mm > 0.1,
        "moving pixels must not follow the camera: median {mm} px"
    );
}

/// The Python/numpy check (independent reader, independent maths) agrees: exact static
/// flow, moving pixels differ, and `high` is above 40 % non-rigid.
#[test]
fn python_check_confirms_exactness_and_the_high_bucket() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("h.mcap");
    synth(&log, "high", "5", "6", &[]);
    let v = script_json(python(), "check_synth.py", &[log.as_os_str()]);
    assert!(v["static_median_px"].as_f64().unwrap() < 0.01, "{v}");
    assert!(v["moving_median_px"].as_f64().unwrap() > 0.1, "{v}");
    assert!(v["non_rigid_mean"].as_f64().unwrap() > 0.40, "{v}");
}

/// Same seed ⇒ byte-identical logs; another seed ⇒ another scene.
#[test]
fn synth_is_deterministic_per_seed() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    synth(&a, "low", "3", "3", &[]);
    synth(&b, "low", "3", "3", &[]);
    synth(&c, "low", "4", "3", &[]);
    let (a, b, c) = (
        std::fs::read(a).unwrap(),
        std::fs::read(b).unwrap(),
        std::fs::read(c).unwrap(),
    );
    assert!(a == b, "same seed, different bytes");
    assert!(a != c, "different seeds, same bytes");
}

/// The preview is a PNG a person can look at; bad settings are clear errors.
#[test]
fn preview_and_bad_settings() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("p.mcap");
    let png = dir.path().join("p.png");
    synth(
        &log,
        "mid",
        "1",
        "2",
        &["--preview", png.to_str().unwrap(), "--depth-noise"],
    );
    let img = image::open(&png).unwrap();
    assert!(
        img.width() >= 160 * 3 && img.height() >= 120 * 2,
        "{}×{}",
        img.width(),
        img.height()
    );
    let run = rigidflow(&["synth", "--frames", "0", "-o", log.to_str().unwrap()]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    let run = rigidflow(&["synth", "--width", "3", "-o", log.to_str().unwrap()]);
    assert_eq!(run.code, 1, "{}", run.stderr);
}

/// Training-set mode writes one two-frame log per example, each with its pair's truth.
#[test]
fn training_set_writes_independent_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("set");
    let run = rigidflow(&[
        "synth",
        "--training-set",
        set.to_str().unwrap(),
        "--count",
        "3",
        "--width",
        "64",
        "--height",
        "48",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    for i in 0..3 {
        let p = set.join(format!("pair_{i:06}.mcap"));
        let reader = LogReader::open(&p).unwrap();
        let s = scan(&reader, |_| {}).unwrap();
        let count = |t: &str| {
            s.topics
                .iter()
                .find(|x| x.topic == t)
                .map_or(0, |x| x.message_count)
        };
        assert_eq!(count("/camera/color/image_raw"), 2);
        assert_eq!(count(topics::GT_OPTICAL_FLOW), 1);
    }
    let a = std::fs::read(set.join("pair_000000.mcap")).unwrap();
    let b = std::fs::read(set.join("pair_000001.mcap")).unwrap();
    assert!(a != b, "examples are different scenes");
}
