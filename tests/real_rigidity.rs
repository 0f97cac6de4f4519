//! Rigidity on real recordings (`../shared/data`): static rooms come out static, people
//! and objects moving, with the default method (the shipped RTN, its check and the
//! calibrated decision of `refine::explained`). The masks are read back by an
//! independent reader (scripts/score_rigidity.py, Foxglove's MCAP reader).
//!
//! The bounds are what the method holds today with a margin, not the goals
//! where those are not met yet (models/README.md, "Limitations and known failures").

mod common;
use common::*;
use std::path::Path;

/// Static real scenes: TUM fr1 (Kinect, fast handheld motion, 4 pairs), the built-in
/// sample (the same camera at 160×120) and Redwood (JPEG colour, with a grained metal
/// door post whose flow takes the wall's behind it, 5 px off its true motion) come out
/// at least 99 % rigid on every pair; the sample's run prints no note of a dropped mask.
/// Before the calibrated decision TUM fr1's first two pairs came out 90 % moving; before
/// the images' evidence (`refine::photometric`) Redwood's last pair was 96 % rigid.
#[test]
fn static_real_scenes_come_out_static() {
    let dir = tempfile::tempdir().unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/tum_fr1_160x120.mcap");
    let mut logs = vec![("sample", sample, 0.99, 0.99)];
    for (format, dataset, min, mean) in [
        ("tum", "tum-fr1-static", 0.99, 0.99),
        ("redwood", "redwood-static", 0.99, 0.99),
    ] {
        let log = dir.path().join(format!("{dataset}.mcap"));
        import_ok(format, dataset, &log, &[]);
        logs.push((dataset, log, min, mean));
    }
    for (name, log, min, mean) in logs {
        let out = dir.path().join(format!("{name}-out.mcap"));
        let run = process_ok(&log, &out, &[]);
        if name == "sample" {
            // The network calls this room moving, and the geometry refutes it: that is
            // the calibrated decision at work, not a pose computed without help.
            assert!(
                !run.stderr.contains("refined without it"),
                "the sample's run notes a dropped mask:\n{}",
                run.stderr
            );
        }
        let rigid = fractions(&score(&out, None), "rigid");
        eprintln!("{name}: rigid fraction per pair {rigid:.4?}");
        assert_eq!(rigid.len(), 4, "{name}");
        let avg = rigid.iter().sum::<f64>() / rigid.len() as f64;
        assert!(
            rigid.iter().all(|&r| r >= min) && avg >= mean,
            "{name}: {rigid:?}"
        );
    }
}

/// TUM fr1/rpy (59 pairs of a static office, handheld at 2-3° a frame, motion capture):
/// the default output is at least 98 % rigid on average and 95 % on its worst pair
/// (0.47 and 0.08 before), and its camera motion is no worse than refine-only's: RPE(t)
/// and RPE(r) a pair within 1 % (it was 3× worse: the network's mask dragged the pose;
/// then 3 % worse, from the four pairs whose mask the all-pixel motion now outweighs).
#[test]
fn a_handheld_static_office_is_static_and_the_pose_is_not_dragged() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("rpy.mcap");
    import_ok("tum", "tum-fr1-rpy", &gt, &[]);
    let (default, none) = (
        dir.path().join("default.mcap"),
        dir.path().join("none.mcap"),
    );
    process_ok(&gt, &default, &[]);
    process_ok(&gt, &none, &["--rigidity", "none"]);
    let (d, n) = (eval(&default, &gt), eval(&none, &gt));
    let (d, n) = (all(&d), all(&n));
    let num = |g: &serde_json::Value, k: &str| g[k].as_f64().unwrap();
    eprintln!(
        "fr1/rpy default: rigid {:.4} mean, {:.4} worst; RPE(t) {:.2} mm, RPE(r) {:.3}° a pair \
         (refine-only {:.2} mm, {:.3}°)",
        num(d, "rigid_fraction"),
        num(d, "rigid_fraction_min"),
        num(d, "rpe_t_m") * 1e3,
        num(d, "rpe_r_deg"),
        num(n, "rpe_t_m") * 1e3,
        num(n, "rpe_r_deg"),
    );
    assert!(num(d, "rigid_fraction") >= 0.98, "{d}");
    assert!(num(d, "rigid_fraction_min") >= 0.95, "{d}");
    assert!(num(d, "rpe_t_m") <= 1.01 * num(n, "rpe_t_m"), "{d} vs {n}");
    assert!(
        num(d, "rpe_r_deg") <= 1.01 * num(n, "rpe_r_deg"),
        "{d} vs {n}"
    );
    // The independent reader sees the same masks as eval.
    let rigid = fractions(&score(&default, None), "rigid");
    let avg = rigid.iter().sum::<f64>() / rigid.len() as f64;
    assert!((avg - num(d, "rigid_fraction")).abs() < 1e-6);
}

/// Real dynamic pairs (Kinect-class, people, a door, a robot) scored by their coarse
/// boxes: the static scene around the movers at least 97 % rigid (61 %, 97 % and 99 %
/// before: halos on the desk, floor and door frame), the movers at least 70 % moving
/// (the network's own reach today; the goal is 90 %).
#[test]
fn people_move_and_the_room_around_them_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let regions = shared_data("jvosf-dynamic/regions.json");
    for scene in ["two_people_moving", "opening_door", "robot"] {
        let log = dir.path().join(format!("{scene}.mcap"));
        let intrinsics = [
            "--fx", "527.4", "--fy", "527.4", "--cx", "319.5", "--cy", "239.5",
        ];
        import_ok("tum", &format!("jvosf-dynamic/{scene}"), &log, &intrinsics);
        let out = dir.path().join(format!("{scene}-out.mcap"));
        process_ok(&log, &out, &[]);
        let s = score(&out, Some((&regions, scene)));
        let (moving, fixed) = (
            fractions(&s, "moving_box")[0],
            fractions(&s, "static_box")[0],
        );
        eprintln!("{scene}: moving boxes {moving:.3} moving, static boxes {fixed:.3} rigid");
        assert!(fixed >= 0.97, "{scene}: static boxes {fixed}");
        assert!(moving >= 0.70, "{scene}: moving boxes {moving}");
    }
}
