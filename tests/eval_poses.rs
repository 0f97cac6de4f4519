//! `rigidflow eval` on a real recording whose ground truth is camera poses only: TUM
//! RGB-D fr1/rpy (60 frames, motion capture on /tf at ~100 Hz) imported, processed
//! refine-only, and scored against the poses interpolated at the image stamps.

mod common;
use common::*;

/// The ground truths below are other logs than the output's input (trimmed poses, other
/// kinds): scored anyway, as the provenance check allows.
const NOT_ITS_INPUT: &str = "--no-provenance-check";

/// TUM fr1/rpy refine-only (`--rigidity none`): every one of the 59 pairs is scored
/// against the interpolated motion capture, the true motion is the sequence's (about
/// 3 mm and 2° a pair: TUM's convention read right), the estimate is within 2 cm and 2°
/// a pair on average, the 1 s windows exist, and the mask is all rigid. Two outputs
/// pool their pairs; poses that stop early skip the later pairs (counted) and poses
/// before every image are refused; a pose-only and a synth ground truth together, or a
/// ground truth without poses, are refused naming the file.

#[test]
fn tum_rpy_camera_motion_is_scored_against_the_motion_capture() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("rpy.mcap");
    let out = dir.path().join("rpy-out.mcap");
    import_ok("tum", "tum-fr1-rpy", &gt, &[]);
    process_ok(&gt, &out, &["--rigidity", "none"]);

    let r = eval(&out, &gt);
    assert_eq!(r["kind"], "poses");
    assert_eq!(r["logs"][0]["pose_parent"], "world");
    assert_eq!(r["logs"][0]["pose_child"], "camera_color_optical_frame");
    let a = all(&r);
    let num = |k: &str| {
        a[k].as_f64()
            .unwrap_or_else(|| panic!("{k} is not a number: {a}"))
    };
    eprintln!(
        "TUM fr1/rpy refine-only: RPE(t) {:.2} mm (median {:.2}, max {:.2}), RPE(r) {:.3}° \
         (median {:.3}, max {:.3}) a pair, true motion {:.2} mm {:.3}°; 1 s windows: {} of \
         them, RPE(t) {:.2} mm mean, {:.2} mm RMSE, RPE(r) {:.3}°",
        num("rpe_t_m") * 1e3,
        num("rpe_t_median_m") * 1e3,
        num("rpe_t_max_m") * 1e3,
        num("rpe_r_deg"),
        num("rpe_r_median_deg"),
        num("rpe_r_max_deg"),
        num("true_t_m") * 1e3,
        num("true_r_deg"),
        num("windows"),
        num("window_rpe_t_m") * 1e3,
        num("window_rpe_t_rmse_m") * 1e3,
        num("window_rpe_r_deg"),
    );
    assert_eq!((num("pairs"), num("scored")), (59.0, 59.0));
    assert_eq!((num("skipped"), num("failures")), (0.0, 0.0));
    assert_eq!(r["missing_pairs"], 0);
    assert_eq!(r["pairs"].as_array().unwrap().len(), 59);
    assert!(
        (0.002..0.005).contains(&num("true_t_m")) && (1.5..3.0).contains(&num("true_r_deg")),
        "the true motion is not fr1/rpy's ~3 mm and ~2° a pair: {a}"
    );
    assert!(num("rpe_t_m") < 0.02 && num("rpe_r_deg") < 2.0, "{a}");
    assert!(num("rpe_t_median_m") <= num("rpe_t_max_m"));
    // 60 frames over 1.96 s: each of the first ~30 frames has one ≥ 1 s later.
    assert!((20.0..=35.0).contains(&num("windows")), "{a}");
    assert!(num("window_rpe_t_rmse_m") >= num("window_rpe_t_m"));
    assert!(
        num("window_rpe_t_m") < 0.2 && num("window_rpe_r_deg") < 10.0,
        "{a}"
    );
    assert_eq!(
        (num("rigid_fraction"), num("rigid_fraction_min")),
        (1.0, 1.0)
    );
    // The pairs are TUM's frames: the first is rgb.txt's first two stamps.
    let p0 = &r["pairs"][0];
    assert_eq!(p0["stamp_ns"], 1_305_031_229_528_748_000u64);
    assert_eq!(p0["stamp_next_ns"], 1_305_031_229_564_425_000u64);

    // The human table, and a shorter window giving more windows.
    let run = rigidflow(&[
        "eval",
        out.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--rpe-window-s",
        "0.5",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stdout.contains("RPE over 0.5 s windows"),
        "{}",
        run.stdout
    );
    assert!(run.stdout.contains("1305031229.528748"), "{}", run.stdout);

    // Two outputs pool their pairs and keep each log's figures.
    let (o, g) = (out.to_str().unwrap(), gt.to_str().unwrap());
    let run = rigidflow(&["eval", o, o, "--gt", g, g, "--json"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let two: serde_json::Value = serde_json::from_str(&run.stdout).unwrap();
    assert_eq!(all(&two)["scored"], 118);
    assert_eq!(all(&two)["windows"].as_f64(), Some(2.0 * num("windows")));
    assert_eq!(two["logs"][1]["all"]["rpe_t_m"], a["rpe_t_m"]);
    assert_eq!(two["pairs"][59]["log"], 1);

    // Poses that end after ~1 s skip the later pairs, and say so; poses that end before
    // the first image are refused.
    let trimmed = |name: &str, last_s: f64| {
        let tum = shared_data("tum-fr1-rpy");
        let folder = dir.path().join(name);
        std::fs::create_dir(&folder).unwrap();
        for f in ["rgb", "depth", "rgb.txt", "depth.txt"] {
            std::os::unix::fs::symlink(tum.join(f), folder.join(f)).unwrap();
        }
        let text = std::fs::read_to_string(tum.join("groundtruth.txt")).unwrap();
        let kept: String = text
            .lines()
            .filter(|l| {
                l.starts_with('#') || l.split(' ').next().unwrap().parse::<f64>().unwrap() < last_s
            })
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(folder.join("groundtruth.txt"), kept).unwrap();
        let log = dir.path().join(format!("{name}.mcap"));
        let run = rigidflow(&[
            "import",
            "tum",
            folder.to_str().unwrap(),
            "-o",
            log.to_str().unwrap(),
        ]);
        assert_eq!(run.code, 0, "{}", run.stderr);
        log
    };
    let short = trimmed("short", 1_305_031_230.5);
    let run = rigidflow(&[
        "eval",
        o,
        "--gt",
        short.to_str().unwrap(),
        "--json",
        NOT_ITS_INPUT,
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let cut: serde_json::Value = serde_json::from_str(&run.stdout).unwrap();
    let (scored, skipped) = (
        all(&cut)["scored"].as_u64().unwrap(),
        cut["skipped_pairs"].as_u64().unwrap(),
    );
    assert!(
        (25..35).contains(&scored) && scored + skipped == 59,
        "{scored} scored, {skipped} skipped"
    );
    assert!(
        cut["logs"][0]["skipped"][0]
            .as_str()
            .unwrap()
            .contains("outside the poses' span"),
        "{cut}"
    );
    let run = rigidflow(&["eval", o, "--gt", short.to_str().unwrap(), NOT_ITS_INPUT]);
    assert!(
        run.stderr
            .contains(&format!("{skipped} pairs of {o} skipped")),
        "{}",
        run.stderr
    );
    let early = trimmed("early", 1_305_031_229.48);
    let run = rigidflow(&["eval", o, "--gt", early.to_str().unwrap(), NOT_ITS_INPUT]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("none of the 59 pairs"),
        "{}",
        run.stderr
    );

    // A synth ground truth after a pose-only one is refused, naming both.
    let synth = dir.path().join("synth.mcap");
    synth_ok(&synth, ("low", "3", "3"), ("160", "120"), &[]);
    let run = rigidflow(&[
        "eval",
        o,
        o,
        "--gt",
        g,
        synth.to_str().unwrap(),
        NOT_ITS_INPUT,
    ]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr.contains("separate runs") && run.stderr.contains("synth.mcap"),
        "{}",
        run.stderr
    );

    // A ground truth with neither synth ground truth nor poses (TUM without
    // groundtruth.txt) is an error naming the file.
    let static_gt = dir.path().join("static-no-poses.mcap");
    import_ok("tum", "tum-fr1-static", &static_gt, &[]);
    let run = rigidflow(&[
        "eval",
        o,
        "--gt",
        static_gt.to_str().unwrap(),
        NOT_ITS_INPUT,
    ]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(
        run.stderr
            .contains("static-no-poses.mcap: no ground truth on /gt/optical_flow")
            && run.stderr.contains("camera poses on /tf"),
        "{}",
        run.stderr
    );
}
