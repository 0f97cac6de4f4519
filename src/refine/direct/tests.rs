//! Tests of the dense RGB-D alignment on the analytic room of `test_scene`, whose
//! colour is a texture fixed to each surface (brightness constancy holds exactly up to
//! the rendering's point sampling).

use nalgebra::Vector3;

use super::*;
use crate::refine::test_scene::{pose_error, Frame, Scene};

/// Panel half extents giving about 40 % moving pixels in `Scene::room`.
const PANEL: (f64, f64) = (0.75, 0.65);

fn scene() -> Scene {
    Scene::room(
        160,
        120,
        PANEL,
        Se3::new(
            Vector3::new(0.10, -0.04, 0.06),
            Vector3::new(0.0, 0.04, 0.0),
        ),
    )
}

fn input<'a>(scene: &Scene, f0: &'a Frame, f1: &'a Frame) -> DirectInput<'a> {
    DirectInput {
        intrinsics: scene.intrinsics,
        color0: &f0.color,
        color1: &f1.color,
        depth0_m: &f0.depth,
        depth1_m: &f1.depth,
        rigidity0: None,
        occlusion: None,
    }
}

/// The truth perturbed by 2 cm and about 0.6°: what a flow refinement on poor flow
/// leaves.
fn perturbed(truth: &Se3) -> Se3 {
    Se3::new(
        Vector3::new(0.012, -0.01, 0.012),
        Vector3::new(0.006, -0.008, 0.004),
    ) * truth
}

#[test]
fn recovers_the_camera_motion_from_a_perturbed_start_with_the_rigidity() {
    // Proves the photometric and depth terms pull a pose 2 cm / 0.6° off back to the
    // true motion (to 1 mm and 0.03°) when the moving panel is masked.
    let s = scene();
    let (f0, f1) = (s.render(0), s.render(1));
    let start = perturbed(&s.cam1_from_cam0);
    let mut inp = input(&s, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    let r = align(&DirectConfig::default(), &inp, &start).unwrap();
    let (t0, r0) = pose_error(&start, &s.cam1_from_cam0);
    let (t, rot) = pose_error(&r.cam1_from_cam0, &s.cam1_from_cam0);
    assert!(r.accepted, "{r:?}");
    assert!(t0 > 0.015 && r0.to_degrees() > 0.5, "{t0} {r0}");
    assert!(
        t < 1e-3 && rot.to_degrees() < 0.03,
        "{t:e} m {:e}°",
        rot.to_degrees()
    );
    // Static pixels that the panel covers in frame t+1 or that leave the image disagree.
    assert!(r.inlier_fraction > 0.7, "{}", r.inlier_fraction);
    assert!(r.pixels_used > 2_000 && r.iterations >= 3, "{r:?}");
}

#[test]
fn tukey_weights_let_it_through_forty_percent_moving_pixels_and_the_mask_does_better() {
    // Proves the robust weights reject a panel covering 40 % of the image that moves
    // 11 cm when no mask is given (the result is much better than the start), and that
    // the mask is used: with it the result is closer to the truth still.
    let s = scene();
    let (f0, f1) = (s.render(0), s.render(1));
    let start = perturbed(&s.cam1_from_cam0);
    let unmasked = align(&DirectConfig::default(), &input(&s, &f0, &f1), &start).unwrap();
    let mut inp = input(&s, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    let masked = align(&DirectConfig::default(), &inp, &start).unwrap();
    let (t0, _) = pose_error(&start, &s.cam1_from_cam0);
    let (t_unmasked, _) = pose_error(&unmasked.cam1_from_cam0, &s.cam1_from_cam0);
    let (t_masked, _) = pose_error(&masked.cam1_from_cam0, &s.cam1_from_cam0);
    assert!(t_unmasked < 0.25 * t0, "{t_unmasked:e} vs start {t0:e}");
    assert!(t_masked < t_unmasked, "{t_masked:e} vs {t_unmasked:e}");
}

#[test]
fn a_result_that_does_not_explain_the_images_is_not_kept() {
    // Proves the acceptance test: against an unrelated frame t+1 (its colour reversed
    // left to right, so nothing matches), the starting pose is returned as it was.
    let s = scene();
    let (f0, mut f1) = (s.render(0), s.render(1));
    for y in 0..f1.color.height {
        let w = f1.color.width;
        f1.color.data[y * w..(y + 1) * w].reverse();
        f1.depth.data[y * w..(y + 1) * w].reverse();
    }
    let start = perturbed(&s.cam1_from_cam0);
    let mut inp = input(&s, &f0, &f1);
    inp.rigidity0 = Some(&f0.rigidity);
    let r = align(&DirectConfig::default(), &inp, &start).unwrap();
    assert!(!r.accepted, "accepted against unrelated images: {r:?}");
    assert_eq!(r.cam1_from_cam0, start);
}

#[test]
fn the_result_does_not_depend_on_the_thread_count() {
    // Proves the chunked sums make the pose bit-identical on 1 and 3 threads.
    let s = scene();
    let (f0, f1) = (s.render(0), s.render(1));
    let start = perturbed(&s.cam1_from_cam0);
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| align(&DirectConfig::default(), &input(&s, &f0, &f1), &start).unwrap())
    };
    assert_eq!(run(1), run(3));
}

#[test]
fn inputs_of_the_wrong_size_and_bad_settings_are_errors() {
    let s = scene();
    let (f0, f1) = (s.render(0), s.render(1));
    let small = ColorImage::filled(80, 60, [0; 3]);
    let mut inp = input(&s, &f0, &f1);
    inp.color1 = &small;
    let start = Se3::identity();
    assert!(matches!(
        align(&DirectConfig::default(), &inp, &start),
        Err(RefineError::SizeMismatch {
            what: "frame-(t+1) colour",
            ..
        })
    ));
    let cfg = DirectConfig {
        levels: 0,
        ..DirectConfig::default()
    };
    assert!(matches!(
        align(&cfg, &input(&s, &f0, &f1), &start),
        Err(RefineError::InvalidConfig(_))
    ));
}

#[test]
fn tukey_is_flat_beyond_the_cut_off_and_smooth_at_zero() {
    let (c0, w0) = tukey(0.0, 4.0);
    assert_eq!((c0, w0), (0.0, 1.0));
    let (c_in, w_in) = tukey(2.0, 4.0);
    assert!(c_in > 0.0 && c_in < 16.0 / 6.0 && (w_in - 0.5625).abs() < 1e-12);
    assert_eq!(tukey(4.0, 4.0), (16.0 / 6.0, 0.0));
    assert_eq!(tukey(-40.0, 4.0), (16.0 / 6.0, 0.0));
}

#[test]
fn images_too_small_to_align_keep_the_starting_pose() {
    // Proves tiny and empty images neither panic nor move the pose: too few pixels.
    let start = Se3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::zeros());
    for (w, h) in [(0, 0), (0, 7), (1, 1), (3, 2), (5, 40)] {
        let color = ColorImage::filled(w, h, [90; 3]);
        let depth = DepthImage::filled(w, h, 2.0);
        let inp = DirectInput {
            intrinsics: Intrinsics::new(50.0, 50.0, 1.0, 1.0),
            color0: &color,
            color1: &color,
            depth0_m: &depth,
            depth1_m: &depth,
            rigidity0: None,
            occlusion: None,
        };
        let r = align(&DirectConfig::default(), &inp, &start).unwrap();
        assert!(!r.accepted && r.cam1_from_cam0 == start, "{w}×{h}: {r:?}");
    }
}
