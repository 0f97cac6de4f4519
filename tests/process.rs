//! `rigidflow process` and `eval` end to end on synthetic logs with exact ground truth:
//! the oracle modes recover the camera motion, the baselines behave as the paper says,
//! and the output is read by Foxglove's Python reader.

mod common;
use common::*;
use std::path::Path;

fn synth(out: &Path, preset: &str, seed: &str) {
    synth_ok(out, (preset, seed, "5"), ("160", "120"), &[]);
}

/// Oracle flow and rigidity: C1 within 1 mm and 0.01° of the truth on every pair, and
/// the ego-motion flow matches the ground truth to < 0.05 px (the refine check's bounds),
/// in every non-rigid bucket.
///
/// `eval` of the three logs at once pools their pairs: each log's own means are those of
/// its single-log eval, every pair comes back tagged with its log, the pooled "all" is
/// the mean over all 12 pairs, and one --gt short is a bad argument.
#[test]
fn oracle_mode_recovers_the_camera_motion() {
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    let mut single = Vec::new();
    for preset in ["low", "mid", "high"] {
        let gt = dir.path().join(format!("{preset}.mcap"));
        let out = dir.path().join(format!("{preset}-out.mcap"));
        synth(&gt, preset, "21");
        // The raw optical flow too, for the flow EPE.
        process_ok(
            &gt,
            &out,
            &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
        );
        let r = eval(&out, &gt);
        single.push(all(&r).clone());
        files.push((
            out.to_str().unwrap().to_string(),
            gt.to_str().unwrap().to_string(),
        ));
        let a = all(&r);
        assert_eq!(a["pairs"], 4);
        assert_eq!(a["failures"], 0, "{preset}");
        assert!(a["rpe_t_max_m"].as_f64().unwrap() < 1e-3, "{preset}: {a}");
        for p in r["pairs"].as_array().unwrap() {
            assert!(p["rpe_r_deg"].as_f64().unwrap() < 0.01, "{preset}: {p}");
            assert!(p["ef_epe_px"].as_f64().unwrap() < 0.05, "{preset}: {p}");
            assert!(
                p["flow_epe_px"].as_f64().unwrap() < 1e-6,
                "oracle flow is the truth"
            );
            assert!(p["rigidity_mean_iou"].as_f64().unwrap() > 0.999);
        }
    }
    let outs: Vec<&str> = files.iter().map(|(o, _)| o.as_str()).collect();
    let gts: Vec<&str> = files.iter().map(|(_, g)| g.as_str()).collect();
    let run = rigidflow(&[&["eval"], &outs[..], &["--gt"], &gts[..], &["--json"]].concat());
    assert_eq!(run.code, 0, "{}", run.stderr);
    let pooled: serde_json::Value = serde_json::from_str(&run.stdout).unwrap();
    let logs = pooled["logs"].as_array().unwrap();
    assert_eq!(logs.len(), 3);
    for (i, (log, alone)) in logs.iter().zip(&single).enumerate() {
        assert_eq!(log["output"], outs[i]);
        assert_eq!(&log["all"], alone, "log {i}");
    }
    let pairs = pooled["pairs"].as_array().unwrap();
    let tags: Vec<u64> = pairs.iter().map(|p| p["log"].as_u64().unwrap()).collect();
    assert_eq!(tags, [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]);
    let ef: f64 = pairs
        .iter()
        .map(|p| p["ef_epe_px"].as_f64().unwrap())
        .sum::<f64>()
        / 12.0;
    let pooled_all = all(&pooled);
    assert_eq!(pooled_all["pairs"], 12);
    assert!((pooled_all["ef_epe_px"].as_f64().unwrap() - ef).abs() < 1e-12);
    let run = rigidflow(&[&["eval"], &outs[..], &["--gt"], &gts[..2]].concat());
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("one ground truth per output"),
        "{}",
        run.stderr
    );
}

/// With exact flow, "refine only" (no rigidity) is clearly worse than oracle rigidity on a scene where
/// more than 40 % of the pixels move, as the paper's table 2 shows; RANSAC runs and is
/// deterministic for a seed.
#[test]
fn baselines_behave_as_in_the_paper() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("high.mcap");
    synth(&gt, "high", "8");
    let (oracle, refine_only) = (dir.path().join("o.mcap"), dir.path().join("r.mcap"));
    process_ok(&gt, &oracle, &["--flow", "gt", "--rigidity", "gt"]);
    process_ok(&gt, &refine_only, &["--flow", "gt", "--rigidity", "none"]);
    let (o, r) = (eval(&oracle, &gt), eval(&refine_only, &gt));
    let (ot, rt) = (
        all(&o)["rpe_t_m"].as_f64().unwrap(),
        all(&r)["rpe_t_m"].as_f64().unwrap(),
    );
    assert!(
        rt > 10.0 * ot.max(1e-5),
        "refine-only {rt} m vs oracle {ot} m"
    );
    assert!(
        all(&r)["rigidity_mean_iou"].as_f64().unwrap() < 0.8,
        "refine-only marks everything rigid"
    );

    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    process_ok(
        &gt,
        &a,
        &["--flow", "gt", "--pose", "ransac", "--rigidity", "none"],
    );
    process_ok(
        &gt,
        &b,
        &["--flow", "gt", "--pose", "ransac", "--rigidity", "none"],
    );
    assert!(
        std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
        "RANSAC output is deterministic"
    );
    assert!(all(&eval(&a, &gt))["rpe_t_m"].as_f64().unwrap().is_finite());
}

/// With the project's own DIS flow on a `high` scene, the dense RGB-D alignment after the
/// flow refinement is kept on every pair and cuts the ego-motion-flow EPE and the pose
/// error of the flow-only pose at least by a third, with the RTN and without rigidity
/// (measured: about ×0.2-0.4 on this log); with oracle flow it stays off.
#[test]
fn dense_alignment_improves_the_flow_pose_and_is_off_with_oracle_flow() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("high.mcap");
    synth(&gt, "high", "21");
    for rigidity in ["rtn", "none"] {
        let (with, without) = (dir.path().join("w.mcap"), dir.path().join("wo.mcap"));
        let run = process_ok(&gt, &with, &["--rigidity", rigidity]);
        assert!(
            run.stderr.contains("dense alignment kept 4,"),
            "{}",
            run.stderr
        );
        let run = process_ok(
            &gt,
            &without,
            &["--rigidity", rigidity, "--no-dense-alignment"],
        );
        assert!(run.stderr.contains("dense alignment kept 0,"));
        let (w, wo) = (eval(&with, &gt), eval(&without, &gt));
        for metric in ["ef_epe_px", "rpe_t_m"] {
            let (a, b) = (
                all(&w)[metric].as_f64().unwrap(),
                all(&wo)[metric].as_f64().unwrap(),
            );
            assert!(a < 0.67 * b, "{rigidity} {metric}: {a} with vs {b} without");
        }
    }
    let oracle = dir.path().join("o.mcap");
    let run = process_ok(&gt, &oracle, &["--flow", "gt", "--rigidity", "gt"]);
    assert!(run.stderr.contains("dense alignment kept 0,"));
}

/// With `--outputs all` the output holds every /rigidflow/* topic of ARCHITECTURE.md, one
/// message per pair, stamped with frame t's stamp, decodable by Foxglove's Python reader
/// (PairStats included).
#[test]
fn output_topics_are_read_by_the_python_reader() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("m.mcap");
    let out = dir.path().join("out.mcap");
    synth(&gt, "mid", "2");
    process_ok(&gt, &out, &["--outputs", "all"]);
    let py = dir.path().join("py");
    let summary = read_with_python(&out, &py);
    let expected = [
        ("/rigidflow/rigidity", "mono8"),
        ("/rigidflow/optical_flow", "32FC2"),
        ("/rigidflow/ego_flow", "32FC2"),
        ("/rigidflow/projected_scene_flow", "32FC2"),
        ("/rigidflow/scene_flow", "32FC3"),
    ];
    let gt_summary = read_with_python(&gt, &dir.path().join("pygt"));
    let color_stamps: Vec<&serde_json::Value> = py_messages(&gt_summary, "/camera/color/image_raw")
        .iter()
        .map(|m| &m["fields"]["header"]["stamp"])
        .collect();
    for (topic, enc) in expected {
        let msgs = py_messages(&summary, topic);
        assert_eq!(msgs.len(), 4, "{topic}");
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m["fields"]["encoding"], enc);
            assert_eq!(
                &m["fields"]["header"]["stamp"], color_stamps[i],
                "{topic} pair {i} has frame t's stamp"
            );
        }
    }
    assert_eq!(py_messages(&summary, "/rigidflow/camera_motion").len(), 4);
    let stats = py_messages(&summary, "/rigidflow/stats");
    assert_eq!(stats.len(), 4);
    assert_eq!(
        summary["topics"]["/rigidflow/stats"]["schema"],
        "rigidflow_msgs/msg/PairStats"
    );
    assert_eq!(stats[3]["fields"]["pair_index"], 3);
    assert!(stats[0]["fields"]["inliers"].as_u64().unwrap() > 100);
    assert_eq!(stats[0]["fields"]["refined"], true);
}

/// A log without ground truth in an oracle mode is a clear error naming the topic; no
/// output file is left behind.
#[test]
fn oracle_mode_without_ground_truth_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap");
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/tum_fr1_160x120.mcap");
    let run = process_run(&sample, &out, &["--flow", "gt"]);
    assert_eq!(run.code, 1);
    assert!(
        run.stderr.contains("no ground truth on /gt/optical_flow"),
        "{}",
        run.stderr
    );
    assert!(!out.exists());
}

/// Third-party data: on the static Redwood scene (Open3D's test data: JPEG colour, 16-bit
/// depth), DIS flow + refinement recovers the camera motion that trajectory.log gives
/// (camera-to-world poses, imported to /tf) on every pair within 5 mm / 0.2°, and the
/// dense alignment after it within 1 mm / 0.03° and at least twice as close on average
/// (measured: 1.35-1.65 mm flow-only, 0.21-0.45 mm with the alignment).
#[test]
fn redwood_camera_motion_matches_the_trajectory() {
    use rigidflow::log::auxiliary::{AuxMessage, AuxReader};
    use rigidflow::log::{scan::scan, topics, LogReader};
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("rw.mcap");
    import_ok("redwood", "redwood-static", &log, &[]);
    let reader = LogReader::open(&log).unwrap();
    let poses = scan(&reader, |_| {}).unwrap().transforms;
    assert_eq!(poses.len(), 5);
    // Per configuration: (extra flags, bound in mm, bound in degrees) → mean error, mm.
    let mut mean_mm = Vec::new();
    for (extra, max_mm, max_deg) in [
        (&["--no-dense-alignment"][..], 5.0, 0.2),
        (&[][..], 1.0, 0.03),
    ] {
        let out = dir.path().join("rw-out.mcap");
        let args = [&["--flow", "dis", "--rigidity", "none"][..], extra].concat();
        process_ok(&log, &out, &args);
        let out_reader = LogReader::open(&out).unwrap();
        let mut aux = AuxReader::new(&out_reader, &[topics::CAMERA_MOTION]).unwrap();
        let mut sum_mm = 0.0;
        for w in poses.windows(2) {
            let truth = w[1].parent_from_child.inverse() * w[0].parent_from_child;
            let Some(AuxMessage::Transform(est)) =
                aux.take(topics::CAMERA_MOTION, w[0].stamp_ns).unwrap()
            else {
                panic!("no camera motion at {}", w[0].stamp_ns)
            };
            let err = truth.inverse() * est;
            let (t_mm, r_deg) = (
                err.translation.vector.norm() * 1e3,
                err.rotation.angle().to_degrees(),
            );
            eprintln!(
                "{extra:?} pair at {}: true motion {:.1} mm {:.3}°, error {t_mm:.2} mm {r_deg:.4}°",
                w[0].stamp_ns,
                truth.translation.vector.norm() * 1e3,
                truth.rotation.angle().to_degrees()
            );
            assert!(
                t_mm < max_mm && r_deg < max_deg,
                "{extra:?}: error {t_mm} mm {r_deg}°"
            );
            sum_mm += t_mm;
        }
        mean_mm.push(sum_mm / 4.0);
    }
    assert!(
        mean_mm[1] < 0.5 * mean_mm[0],
        "alignment {} mm vs flow-only {} mm",
        mean_mm[1],
        mean_mm[0]
    );
}

/// Oracle mode: on static, visible pixels the ego-motion flow that process writes equals
/// the ground-truth optical flow to < 0.01 px (a static pixel moves only with the camera).
#[test]
fn oracle_ego_motion_flow_equals_the_true_flow_on_static_pixels() {
    use rigidflow::log::auxiliary::{AuxMessage, AuxReader};
    use rigidflow::log::{scan::scan, topics, LogReader};
    let dir = tempfile::tempdir().unwrap();
    let (gt, out) = (dir.path().join("m.mcap"), dir.path().join("o.mcap"));
    synth(&gt, "mid", "31");
    process_ok(
        &gt,
        &out,
        &["--flow", "gt", "--rigidity", "gt", "--outputs", "all"],
    );
    let gt_reader = LogReader::open(&gt).unwrap();
    let stamps: Vec<u64> = {
        let s = scan(&gt_reader, |_| {}).unwrap();
        s.transforms.iter().map(|t| t.stamp_ns).collect()
    };
    let mut g = AuxReader::new(
        &gt_reader,
        &[
            topics::GT_OPTICAL_FLOW,
            topics::GT_RIGIDITY,
            topics::GT_OCCLUSION,
        ],
    )
    .unwrap();
    let out_reader = LogReader::open(&out).unwrap();
    let mut o = AuxReader::new(&out_reader, &[topics::EGO_FLOW]).unwrap();
    let (mut sum, mut n, mut worst) = (0.0f64, 0usize, 0.0f64);
    for &s in &stamps[..stamps.len() - 1] {
        let Some(AuxMessage::Flow(flow)) = g.take(topics::GT_OPTICAL_FLOW, s).unwrap() else {
            panic!()
        };
        let Some(AuxMessage::Mask(rig)) = g.take(topics::GT_RIGIDITY, s).unwrap() else {
            panic!()
        };
        let Some(AuxMessage::Mask(occ)) = g.take(topics::GT_OCCLUSION, s).unwrap() else {
            panic!()
        };
        let Some(AuxMessage::Flow(ef)) = o.take(topics::EGO_FLOW, s).unwrap() else {
            panic!()
        };
        for i in 0..flow.len() {
            if rig.data[i] == 255 && occ.data[i] == 0 && ef.data[i][0].is_finite() {
                let e = f64::from(
                    (ef.data[i][0] - flow.data[i][0]).hypot(ef.data[i][1] - flow.data[i][1]),
                );
                sum += e;
                worst = worst.max(e);
                n += 1;
            }
        }
    }
    assert!(n > 20_000, "{n} static pixels");
    let mean = sum / n as f64;
    assert!(
        mean < 0.01,
        "mean |EF - flow| {mean} px on static pixels (worst {worst})"
    );
}
