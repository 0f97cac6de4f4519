//! Tests of the refinement and its baselines on analytic scenes (see `test_scene`).

use nalgebra::Vector3;

use super::test_scene::{add_flow_noise, pose_error, Frame, Scene};
use super::*;
use crate::frame::FlowField;

/// Panel half extents giving about 40 % moving pixels in `Scene::room`.
const PANEL: (f64, f64) = (0.75, 0.65);

fn moving_fraction(frame: &Frame) -> f64 {
    let moving = frame.rigidity.data.iter().filter(|&&r| r == 0).count();
    moving as f64 / frame.rigidity.len() as f64
}

fn relative_errors(estimate: &Se3, truth: &Se3) -> (f64, f64) {
    let (t, r) = pose_error(estimate, truth);
    (
        t / truth.translation.vector.norm(),
        r / truth.rotation.angle(),
    )
}

fn input<'a>(scene: &Scene, f0: &'a Frame, f1: &'a Frame) -> RefineInput<'a> {
    let mut input = RefineInput::new(scene.intrinsics, &f0.depth, &f0.flow, &f1.flow);
    input.depth1_m = Some(&f1.depth);
    input
}

#[test]
fn recovers_the_camera_motion_exactly_from_exact_flow_with_rigidity() {
    // Proves the whole chain (consistency, masks, sampling, Gauss-Newton) recovers C1 to
    // 1e-6 relative from identity when the flow is exact and the moving panel (40 % of
    // the image, moving 12 cm) is masked by the rigidity of both frames.
    let scene = Scene::room(
        160,
        120,
        PANEL,
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    let (f0, f1) = (scene.render(0), scene.render(1));
    assert!((0.35..0.45).contains(&moving_fraction(&f0)));
    let mut inp = input(&scene, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    inp.rigidity1 = Some(&f1.rigidity);
    let r = refine_camera_motion(&RefineConfig::default(), &inp, &Se3::identity()).unwrap();
    let (t_rel, r_rel) = relative_errors(&r.cam1_from_cam0, &scene.cam1_from_cam0);
    assert!(t_rel < 1e-6 && r_rel < 1e-6, "{t_rel:e} {r_rel:e}");
    assert_eq!(r.inliers, r.points_used);
    assert!(r.points_used > 200 && r.points_used == r.candidates);
    assert!(r.residual_px < 1e-4, "{}", r.residual_px);
    assert!(r.iterations >= 2);
    // Occlusions around the panel are detected in frame t.
    assert!(r.occlusion.data.contains(&255));
}

#[test]
fn noisy_flow_gives_millimetre_translation_and_hundredth_degree_rotation() {
    // Proves accuracy under seeded, spatially smooth flow noise of 0.3 px RMS per
    // component on both flows (320×240, three seeds): translation within 3 mm and
    // rotation within 0.05° every time, and a residual that reflects the noise.
    let scene = Scene::room(
        320,
        240,
        PANEL,
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    for seed in [1, 3, 5] {
        let (mut f0, mut f1) = (scene.render(0), scene.render(1));
        add_flow_noise(&mut f0.flow, 0.3, 8, seed);
        add_flow_noise(&mut f1.flow, 0.3, 8, seed + 1);
        let mut inp = input(&scene, &f0, &f1);
        inp.rigidity0 = Some(&f0.rigidity);
        inp.rigidity1 = Some(&f1.rigidity);
        let r = refine_camera_motion(&RefineConfig::default(), &inp, &Se3::identity()).unwrap();
        let (t, rot) = pose_error(&r.cam1_from_cam0, &scene.cam1_from_cam0);
        assert!(
            t < 3e-3 && rot.to_degrees() < 0.05,
            "seed {seed}: {t} m, {}°",
            rot.to_degrees()
        );
        // ~0.3 px per component → ~0.42 px RMS length before the fit absorbs some.
        assert!((0.2..0.6).contains(&r.residual_px), "{}", r.residual_px);
        assert!(r.points_used > 150, "{}", r.points_used);
    }
}

#[test]
fn rigidity_beats_refine_only_when_40_percent_of_the_scene_moves_slowly() {
    // Proves the point of section 4.2: with a panel covering 40 % of the image moving
    // 3 cm (≈2 px, inside the Huber/gate range, so not rejected as an outlier), refine
    // with rigidity stays exact while "refine only" (no rigidity, identity start) is
    // pulled off by at least 2 mm and 20 times the rigidity-aware error.
    let scene = Scene::room(
        160,
        120,
        PANEL,
        Se3::new(Vector3::new(0.03, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0)),
    );
    let (f0, f1) = (scene.render(0), scene.render(1));
    let cfg = RefineConfig::default();
    let only = refine_camera_motion(&cfg, &input(&scene, &f0, &f1), &Se3::identity()).unwrap();
    let mut inp = input(&scene, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    inp.rigidity1 = Some(&f1.rigidity);
    let with = refine_camera_motion(&cfg, &inp, &Se3::identity()).unwrap();
    let (t_only, r_only) = pose_error(&only.cam1_from_cam0, &scene.cam1_from_cam0);
    let (t_with, r_with) = pose_error(&with.cam1_from_cam0, &scene.cam1_from_cam0);
    assert!(t_with < 1e-6 && r_with < 1e-6, "{t_with} {r_with}");
    assert!(
        t_only > 2e-3 && t_only > 20.0 * t_with,
        "{t_only} vs {t_with}"
    );
    assert!(only.residual_px > 10.0 * with.residual_px);
    assert!(r_only > 10.0 * r_with.max(1e-7), "{r_only} vs {r_with}");
}

#[test]
fn ransac_recovers_the_motion_with_the_moving_region_unmasked() {
    // Proves the RANSAC baseline: no rigidity, a panel moving 12 cm over ~20 % of the
    // image (a quarter or more of the sampled correspondences, since the static
    // region loses more to the image border and occlusions), and the camera motion is
    // still found (to 1e-6 relative after the Gauss-Newton polish), with the panel's
    // correspondences left out of the inliers.
    let scene = Scene::room(
        160,
        120,
        (0.5, 0.45),
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    let (f0, f1) = (scene.render(0), scene.render(1));
    assert!((0.15..0.25).contains(&moving_fraction(&f0)));
    let inp = input(&scene, &f0, &f1);
    let cfg = RefineConfig::default();
    let r = ransac_camera_motion(&cfg, &RansacConfig::default(), &inp).unwrap();
    let (t_rel, r_rel) = relative_errors(&r.cam1_from_cam0, &scene.cam1_from_cam0);
    assert!(t_rel < 1e-6 && r_rel < 1e-6, "{t_rel:e} {r_rel:e}");
    assert!(
        r.inliers < r.candidates * 3 / 4,
        "{} of {}",
        r.inliers,
        r.candidates
    );
    assert!(r.inliers > r.candidates / 3);
}

#[test]
fn same_input_gives_bit_identical_results_with_one_or_many_threads() {
    // Proves determinism: refine and RANSAC agree bit for bit across repeated runs and
    // a single-threaded rayon pool.
    let scene = Scene::room(
        160,
        120,
        PANEL,
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    let (mut f0, mut f1) = (scene.render(0), scene.render(1));
    add_flow_noise(&mut f0.flow, 0.3, 16, 3);
    add_flow_noise(&mut f1.flow, 0.3, 16, 4);
    let cfg = RefineConfig::default();
    let run = || {
        let inp = input(&scene, &f0, &f1);
        (
            refine_camera_motion(&cfg, &inp, &Se3::identity()).unwrap(),
            ransac_camera_motion(&cfg, &RansacConfig::default(), &inp).unwrap(),
        )
    };
    let first = run();
    assert_eq!(first, run());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    assert_eq!(first, pool.install(run));
}

#[test]
fn a_nearby_initial_pose_converges_to_the_same_motion() {
    // Proves initialisation from an RTN-like pose (off by 2 cm and 1°) reaches the
    // same exact solution as from identity.
    let scene = Scene::room(
        160,
        120,
        PANEL,
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    let (f0, f1) = (scene.render(0), scene.render(1));
    let mut inp = input(&scene, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    let init = Se3::new(
        Vector3::new(0.02, 0.0, -0.01),
        Vector3::new(0.0, 0.0175, 0.0),
    ) * scene.cam1_from_cam0;
    let r = refine_camera_motion(&RefineConfig::default(), &inp, &init).unwrap();
    let (t_rel, r_rel) = relative_errors(&r.cam1_from_cam0, &scene.cam1_from_cam0);
    assert!(t_rel < 1e-6 && r_rel < 1e-6, "{t_rel:e} {r_rel:e}");
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    // Proves the error paths: size mismatch, invalid intrinsics, a scene with nothing
    // rigid (too few points, with the count), RANSAC without depth of t+1, bad config.
    let scene = Scene::room(64, 48, PANEL, Se3::identity());
    let (f0, f1) = (scene.render(0), scene.render(1));
    let cfg = RefineConfig::default();
    let small = FlowField::filled(10, 10, [0.0, 0.0]);
    let mut inp = input(&scene, &f0, &f1);
    inp.backward_flow = &small;
    assert!(matches!(
        refine_camera_motion(&cfg, &inp, &Se3::identity()),
        Err(RefineError::SizeMismatch {
            what: "backward flow",
            ..
        })
    ));
    let mut inp = input(&scene, &f0, &f1);
    inp.intrinsics.fx = 0.0;
    assert!(matches!(
        refine_camera_motion(&cfg, &inp, &Se3::identity()),
        Err(RefineError::InvalidIntrinsics(_))
    ));
    let all_moving = Mask::filled(64, 48, 0);
    let mut inp = input(&scene, &f0, &f1);
    inp.rigidity0 = Some(&all_moving);
    let err = refine_camera_motion(&cfg, &inp, &Se3::identity()).unwrap_err();
    assert_eq!(
        err,
        RefineError::TooFewPoints {
            stage: "correspondences",
            found: 0,
            required: 10
        }
    );
    assert!(err.to_string().contains("0 (at least 10"));
    let mut inp = input(&scene, &f0, &f1);
    inp.depth1_m = None;
    assert_eq!(
        ransac_camera_motion(&cfg, &RansacConfig::default(), &inp),
        Err(RefineError::MissingDepth1)
    );
    let bad = RefineConfig { stride: 0, ..cfg };
    assert!(matches!(
        refine_camera_motion(&bad, &input(&scene, &f0, &f1), &Se3::identity()),
        Err(RefineError::InvalidConfig(_))
    ));
}

#[test]
#[ignore = "timing at 640×480; run with --release -- --ignored --nocapture"]
fn time_refine_at_vga() {
    // Measures one refine_camera_motion call at 640×480 (and checks it is still exact).
    let scene = Scene::room(
        640,
        480,
        PANEL,
        Se3::new(
            Vector3::new(0.12, -0.05, 0.08),
            Vector3::new(0.0, 0.05, 0.0),
        ),
    );
    let (f0, f1) = (scene.render(0), scene.render(1));
    let mut inp = input(&scene, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    inp.rigidity1 = Some(&f1.rigidity);
    let cfg = RefineConfig::default();
    let mut times = Vec::new();
    let mut result = None;
    for _ in 0..5 {
        let start = std::time::Instant::now();
        result = Some(refine_camera_motion(&cfg, &inp, &Se3::identity()).unwrap());
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let start = std::time::Instant::now();
    let ransac =
        ransac_camera_motion(&cfg, &RansacConfig::default(), &input(&scene, &f0, &f1)).unwrap();
    let ransac_ms = start.elapsed().as_secs_f64() * 1e3;
    let r = result.unwrap();
    eprintln!(
        "refine 640x480: {times:.2?} ms; points {} of {} candidates, {} iterations; \
         ransac {ransac_ms:.2} ms ({} inliers)",
        r.points_used, r.candidates, r.iterations, ransac.inliers
    );
    let (t_rel, r_rel) = relative_errors(&r.cam1_from_cam0, &scene.cam1_from_cam0);
    assert!(t_rel < 1e-6 && r_rel < 1e-6);
}
