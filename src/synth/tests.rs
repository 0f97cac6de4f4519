//! Whole-generator tests: determinism, exactness of the ground truth against an
//! independent reprojection, occlusion against the flows and against exact ray casts,
//! the preset buckets, static-camera pairs, sensor noise, training mode and preview.

use super::*;
use crate::camera::Intrinsics;
use crate::flow::consistency::{occlusion_mask, sample_flow_bilinear};
use crate::frame::{ColorImage, FlowField};
use nalgebra::Point3;

fn small(preset: SynthPreset, seed: u64, frames: usize, w: usize, h: usize) -> SynthConfig {
    SynthConfig::new(preset, seed, frames).with_size(w, h)
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Flow of pixel (x, y) predicted from its depth and C1 alone (equation 4, the
/// ego-motion flow), through `Intrinsics::unproject/project` only.
fn reprojection(
    k: &Intrinsics,
    c1: &crate::camera::Se3,
    x: usize,
    y: usize,
    depth: f32,
) -> Option<[f64; 2]> {
    let p = k.unproject(x as f64, y as f64, f64::from(depth));
    let q = c1 * Point3::from(p.coords);
    let uv = k.project(&q)?;
    Some([uv.x - x as f64, uv.y - y as f64])
}

fn flow_error(flow: [f32; 2], predicted: [f64; 2]) -> f64 {
    ((f64::from(flow[0]) - predicted[0]).powi(2) + (f64::from(flow[1]) - predicted[1]).powi(2))
        .sqrt()
}

#[test]
fn same_seed_gives_identical_output_and_other_seeds_differ() {
    // Proves determinism (bit-identical planes and poses for equal configurations) and
    // that the seed changes the scene.
    let c = small(SynthPreset::Mid, 3, 3, 80, 60);
    let a: Vec<SynthStep> = SynthSequence::new(&c).unwrap().iter().collect();
    let b: Vec<SynthStep> = SynthSequence::new(&c).unwrap().iter().collect();
    assert_eq!(a.len(), 3);
    assert_eq!(a, b);
    let other: Vec<SynthStep> = SynthSequence::new(&SynthConfig { seed: 4, ..c })
        .unwrap()
        .iter()
        .collect();
    assert_ne!(a[0].frame.color, other[0].frame.color);
    assert_ne!(a[0].frame.depth_m, other[0].frame.depth_m);
    assert_eq!(a[2].pair, None);
}

#[test]
fn static_flow_equals_reprojection_through_depth_and_c1() {
    // Proves the paper's requirement on static pixels: GT flow = reprojection of the
    // frame's depth through C1 (median < 0.01 px, and no static visible pixel off by
    // more than 0.01 px), computed here independently with Intrinsics and Se3.
    for (preset, seed) in [
        (SynthPreset::Mid, 1),
        (SynthPreset::High, 2),
        (SynthPreset::Low, 5),
    ] {
        let seq = SynthSequence::new(&small(preset, seed, 3, 160, 120)).unwrap();
        for step in seq.iter().take(2) {
            let gt = step.pair.unwrap();
            let k = step.frame.intrinsics;
            let mut errors = Vec::new();
            for y in 0..120 {
                for x in 0..160 {
                    if *gt.rigidity.at(x, y) != 255 || *gt.occlusion.at(x, y) != 0 {
                        continue;
                    }
                    let z = *step.frame.depth_exact_m.at(x, y);
                    let pred = reprojection(&k, &gt.cam1_from_cam0, x, y, z).unwrap();
                    errors.push(flow_error(*gt.optical_flow.at(x, y), pred));
                }
            }
            assert!(
                errors.len() > 160 * 120 / 4,
                "{preset}: only {} static pixels",
                errors.len()
            );
            let worst = errors.iter().cloned().fold(0.0, f64::max);
            let med = median(errors);
            assert!(med < 0.01, "{preset}: median {med}");
            assert!(worst < 0.01, "{preset}: worst {worst}");
        }
    }
}

#[test]
fn moving_pixels_do_not_follow_the_camera_motion() {
    // Proves the flow of moving objects follows their own motion: most pixels marked
    // non-rigid have a flow that differs from the ego-motion reprojection.
    let seq = SynthSequence::new(&small(SynthPreset::High, 7, 2, 160, 120)).unwrap();
    let step = seq.iter().next().unwrap();
    let gt = step.pair.unwrap();
    let k = step.frame.intrinsics;
    let mut errors = Vec::new();
    for y in 0..120 {
        for x in 0..160 {
            if *gt.rigidity.at(x, y) == 0 {
                let z = *step.frame.depth_exact_m.at(x, y);
                if let Some(pred) = reprojection(&k, &gt.cam1_from_cam0, x, y, z) {
                    errors.push(flow_error(*gt.optical_flow.at(x, y), pred));
                }
            }
        }
    }
    assert!(
        errors.len() > 160 * 120 / 4,
        "only {} moving pixels",
        errors.len()
    );
    // Parts of a figure acting in place (its legs, say) may move slowly.
    let differ = errors.iter().filter(|&&e| e > 0.05).count() as f64 / errors.len() as f64;
    assert!(
        differ > 0.75,
        "only {differ} of moving pixels differ from ego-motion"
    );
    assert!(median(errors) > 0.3);
}

#[test]
fn occlusion_agrees_with_forward_backward_consistency() {
    // Proves occlusion, forward and backward flow fit together: visible pixels come
    // back to themselves through the backward flow, and the standard 0.75 px
    // consistency check reproduces the GT occlusion almost everywhere (it differs
    // only at sub-pixel edges where bilinear sampling mixes surfaces).
    for (preset, seed) in [(SynthPreset::High, 11), (SynthPreset::Mid, 12)] {
        let seq = SynthSequence::new(&small(preset, seed, 2, 160, 120)).unwrap();
        let gt = seq.iter().next().unwrap().pair.unwrap();
        let mut visible = 0;
        let mut round_trip_ok = 0;
        let mut round_trip_loose = 0;
        for y in 0..120 {
            for x in 0..160 {
                if *gt.occlusion.at(x, y) != 0 {
                    continue;
                }
                visible += 1;
                let [du, dv] = *gt.optical_flow.at(x, y);
                let back =
                    sample_flow_bilinear(&gt.optical_flow_backward, x as f32 + du, y as f32 + dv)
                        .unwrap();
                let e = ((du + back[0]).powi(2) + (dv + back[1]).powi(2)).sqrt();
                if e < 0.1 {
                    round_trip_ok += 1;
                }
                if e < 0.75 {
                    round_trip_loose += 1;
                }
            }
        }
        assert!(visible > 160 * 120 / 2);
        let exact = round_trip_ok as f64 / visible as f64;
        let loose = round_trip_loose as f64 / visible as f64;
        assert!(
            exact > 0.9,
            "{preset}: round trip within 0.1 px for {exact}"
        );
        assert!(
            loose > 0.975,
            "{preset}: round trip within 0.75 px for {loose}"
        );
        let check = occlusion_mask(&gt.optical_flow, &gt.optical_flow_backward, 0.75);
        let agree = check
            .data
            .iter()
            .zip(&gt.occlusion.data)
            .filter(|(a, b)| a == b)
            .count() as f64
            / check.len() as f64;
        assert!(
            agree > 0.97,
            "{preset}: consistency check agrees on {agree}"
        );
        let occluded = gt.occlusion.data.iter().filter(|&&o| o != 0).count();
        assert!(occluded > 0, "{preset}: nothing occluded");
    }
}

#[test]
fn shortcut_visibility_matches_exact_ray_casts() {
    // Proves the fast visibility test (neighbour ids, clear occluders) agrees with
    // casting the destination ray for every pixel (differences only at sub-pixel
    // slivers).
    let seq = SynthSequence::new(&small(SynthPreset::High, 21, 2, 120, 90)).unwrap();
    let v0 = seq.render(0).unwrap();
    let v1 = seq.render(1).unwrap();
    let gt = seq.pair_ground_truth(&v0, &v1).unwrap();
    let agree = sequence::exact_visibility_agreement(&v0, &v1, &gt.optical_flow, &gt.occlusion);
    assert!(agree > 0.998, "agreement {agree}");
}

#[test]
fn presets_fall_in_their_non_rigid_buckets() {
    // Proves the preset buckets of the paper: the mean non-rigid fraction of each
    // sequence lies in [0, 10 %), [10 %, 40 %), [40 %, 100 %].
    for preset in SynthPreset::ALL {
        let (lo, hi) = preset.non_rigid_bucket();
        for seed in 0..3 {
            let seq = SynthSequence::new(&small(preset, 100 + seed, 8, 80, 60)).unwrap();
            let ratios: Vec<f64> = seq
                .iter()
                .map(|s| non_rigid_ratio(&s.frame.rigidity))
                .collect();
            let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
            assert!(mean >= lo && mean < hi, "{preset} seed {seed}: mean {mean}");
            if preset != SynthPreset::Low {
                assert!(mean > 0.0);
            }
        }
    }
}

#[test]
fn static_camera_pairs_have_identity_motion_and_pure_object_flow() {
    // Proves the paper's identical-pose pairs: with fraction 1 every pair has C1 =
    // identity and zero flow on static pixels; with 0.2 about a fifth of the pairs do.
    let mut c = small(SynthPreset::Mid, 9, 3, 80, 60);
    c.static_camera_fraction = 1.0;
    let seq = SynthSequence::new(&c).unwrap();
    for step in seq.iter().take(2) {
        let gt = step.pair.unwrap();
        assert!(gt.static_camera);
        assert_eq!(gt.cam1_from_cam0, crate::camera::Se3::identity());
        for (f, r) in gt.optical_flow.data.iter().zip(&gt.rigidity.data) {
            if *r == 255 {
                assert!(f[0].abs() < 1e-9 && f[1].abs() < 1e-9);
            }
        }
    }
    let mut c = small(SynthPreset::Low, 9, 400, 16, 12);
    c.static_camera_fraction = 0.2;
    let seq = SynthSequence::new(&c).unwrap();
    let n = (0..399).filter(|&t| seq.is_static_camera_pair(t)).count() as f64 / 399.0;
    assert!((0.14..0.26).contains(&n), "static fraction {n}");
    c.static_camera_fraction = 0.0;
    let seq = SynthSequence::new(&c).unwrap();
    assert!((0..399).all(|t| !seq.is_static_camera_pair(t)));
}

#[test]
fn depth_noise_makes_holes_and_noise_but_keeps_exact_depth() {
    // Proves the sensor option: holes and perturbed values in depth_m, exact depth
    // unchanged, deterministic per seed and frame.
    let mut c = small(SynthPreset::Mid, 5, 2, 160, 120);
    let exact = SynthSequence::new(&c).unwrap().frame(0).unwrap();
    c.depth_noise = true;
    let seq = SynthSequence::new(&c).unwrap();
    let noisy = seq.frame(0).unwrap();
    assert_eq!(noisy.depth_exact_m, exact.depth_exact_m);
    assert_eq!(exact.depth_m, exact.depth_exact_m);
    let holes = noisy.depth_m.data.iter().filter(|&&z| z == 0.0).count() as f64
        / noisy.depth_m.len() as f64;
    assert!(holes > 0.005 && holes < 0.4, "hole fraction {holes}");
    let changed = noisy
        .depth_m
        .data
        .iter()
        .zip(&exact.depth_m.data)
        .filter(|(n, e)| **n > 0.0 && n != e)
        .count();
    assert!(changed > noisy.depth_m.len() / 2);
    assert_eq!(seq.frame(0).unwrap(), noisy);
    assert_ne!(seq.frame(1).unwrap().depth_m, noisy.depth_m);
}

#[test]
fn training_pairs_are_deterministic_per_index_in_parallel() {
    // Proves the training-set mode: the parallel iterator yields exactly what the
    // per-index function gives, and indices give different scenes.
    use rayon::prelude::*;
    let base = small(SynthPreset::High, 77, 2, 48, 36);
    let pairs: Vec<SynthTrainingPair> = training_pairs(&base, 4).collect::<Result<_, _>>().unwrap();
    assert_eq!(pairs.len(), 4);
    for (i, p) in pairs.iter().enumerate() {
        assert_eq!(p.index, i);
        assert_eq!(*p, training_pair(&base, i).unwrap());
    }
    assert_ne!(pairs[0].frame0.color, pairs[1].frame0.color);
}

#[test]
fn contact_sheet_tiles_the_planes_and_checks_sizes() {
    // Proves the preview layout (colour top-left, flow colouring bottom-left) and that
    // a flow colouring of the wrong size is an error, not a panic.
    fn grey(f: &FlowField) -> ColorImage {
        ColorImage::filled(f.width, f.height, [7, 7, 7])
    }
    fn wrong(_: &FlowField) -> ColorImage {
        ColorImage::filled(3, 3, [0, 0, 0])
    }
    let seq = SynthSequence::new(&small(SynthPreset::Mid, 2, 2, 40, 30)).unwrap();
    let step = seq.iter().next().unwrap();
    let gt = step.pair.as_ref().unwrap();
    let sheet = contact_sheet(&step.frame, Some(gt), grey).unwrap();
    assert_eq!((sheet.width, sheet.height), (120, 60));
    assert_eq!(*sheet.at(5, 5), *step.frame.color.at(5, 5));
    assert_eq!(*sheet.at(5, 35), [7, 7, 7]);
    assert!(matches!(
        contact_sheet(&step.frame, Some(gt), wrong),
        Err(SynthError::PlaneSizeMismatch { .. })
    ));
    assert_eq!(
        *contact_sheet(&step.frame, None, wrong).unwrap().at(5, 35),
        [0, 0, 0]
    );
}

#[test]
fn stamps_poses_and_errors() {
    // Proves stamps follow the frame rate from the fixed epoch, C1 maps frame-t camera
    // coordinates to frame t+1, and bad indices and non-pairs are errors.
    let seq = SynthSequence::new(&small(SynthPreset::Low, 1, 4, 32, 24)).unwrap();
    assert_eq!(seq.stamp_ns(0), EPOCH_NS);
    assert_eq!(seq.stamp_ns(3), EPOCH_NS + 100_000_000);
    let w0 = seq.world_from_camera(0).unwrap();
    let w1 = seq.world_from_camera(1).unwrap();
    let v0 = seq.render(0).unwrap();
    let v1 = seq.render(1).unwrap();
    let gt = seq.pair_ground_truth(&v0, &v1).unwrap();
    let p_world = Point3::new(0.3, 1.0, 0.8);
    let via_c1 = gt.cam1_from_cam0 * (w0.inverse() * p_world);
    assert!((via_c1 - w1.inverse() * p_world).norm() < 1e-12);
    assert!(matches!(
        seq.render(4),
        Err(SynthError::FrameOutOfRange {
            index: 4,
            frames: 4
        })
    ));
    assert!(matches!(
        seq.pair_ground_truth(&v1, &v0),
        Err(SynthError::NotAPair { .. })
    ));
    assert!(SynthSequence::new(&small(SynthPreset::Low, 1, 0, 32, 24)).is_err());
}

#[test]
fn realism_brings_static_structure_near_and_leaves_the_rest_of_the_seed_alone() {
    // Proves each trait of `Realism` does what it says and only that: near structure
    // brings the static scene's median depth down by at least a fifth over 8 seeds
    // (real rooms are seen at about 1.3 m), without changing the camera path; the
    // hand-held turns change the path; sensor colour changes the colour, not the depth
    // or the ground truth.
    let (mut plain, mut near) = (Vec::new(), Vec::new());
    for seed in 0..8 {
        let c = small(SynthPreset::Mid, seed, 2, 64, 48);
        let n = SynthConfig {
            realism: Realism {
                near_structure: true,
                ..Realism::default()
            },
            ..c.clone()
        };
        let (a, b) = (
            SynthSequence::new(&c).unwrap(),
            SynthSequence::new(&n).unwrap(),
        );
        assert_eq!(
            a.world_from_camera(1).unwrap(),
            b.world_from_camera(1).unwrap()
        );
        for (seq, out) in [(&a, &mut plain), (&b, &mut near)] {
            let f = seq.frame(0).unwrap();
            out.extend(
                f.depth_exact_m
                    .data
                    .iter()
                    .zip(&f.rigidity.data)
                    .filter(|(d, r)| **d > 0.0 && **r == 255)
                    .map(|(d, _)| f64::from(*d)),
            );
        }
        let turns = SynthConfig {
            realism: Realism {
                handheld_turns: true,
                ..Realism::default()
            },
            ..c.clone()
        };
        let t = SynthSequence::new(&turns).unwrap();
        assert_ne!(
            a.world_from_camera(1).unwrap(),
            t.world_from_camera(1).unwrap()
        );
        let colour = SynthConfig {
            realism: Realism {
                sensor_colour: true,
                ..Realism::default()
            },
            ..c
        };
        let (fa, fc) = (
            a.frame(0).unwrap(),
            SynthSequence::new(&colour).unwrap().frame(0).unwrap(),
        );
        assert_ne!(fa.color, fc.color);
        assert_eq!((&fa.depth_m, &fa.rigidity), (&fc.depth_m, &fc.rigidity));
    }
    let (p, n) = (median(plain), median(near));
    assert!(n < 0.8 * p, "static median depth {p:.2} m → {n:.2} m");
}
