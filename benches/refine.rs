//! Pose refinement speed (issue: geometry/refine, "Refinement of 10 000 points: < 2 ms on
//! one core"). A 640×480 synthetic pair with exact flow and rigidity (rigidflow synth,
//! preset low) gives ~10 000 sampled points; the refinement runs in a one-thread rayon
//! pool. Run: `cargo bench --bench refine`.

mod support;

use criterion::{criterion_group, criterion_main, Criterion};
use rigidflow::camera::Se3;
use rigidflow::motion::compose;
use rigidflow::refine::depth_guide::{depth_guided_rigidity, DepthGuide, DepthGuideConfig};
use rigidflow::refine::direct::{align, DirectConfig, DirectInput};
use rigidflow::refine::gauss_newton::{solve_gated, Observation, SolverSettings};
use rigidflow::refine::pair::{estimate_pair, PairInputs, PoseConfig, VerifyConfig};
use rigidflow::refine::sampling::sample_correspondences;
use rigidflow::refine::{refine_camera_motion, RefineConfig, RefineInput};
use rigidflow::synth::{SynthConfig, SynthPreset, SynthSequence};

fn bench(c: &mut Criterion) {
    rigidflow::allocator::keep_freed_memory();
    let cfg = SynthConfig::new(SynthPreset::Low, 4, 2).with_size(640, 480);
    let seq = SynthSequence::new(&cfg).expect("scene");
    let v0 = seq.render(0).expect("frame 0");
    let v1 = seq.render(1).expect("frame 1");
    let gt = seq.pair_ground_truth(&v0, &v1).expect("gt");
    let (f0, f1) = (&v0.frame, &v1.frame);
    let mut input = RefineInput::new(
        f0.intrinsics,
        &f0.depth_m,
        &gt.optical_flow,
        &gt.optical_flow_backward,
    );
    input.rigidity0 = Some(&gt.rigidity);
    input.rigidity1 = Some(&gt.rigidity_backward);
    input.depth1_m = Some(&f1.depth_m);
    let refine = RefineConfig::default();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let r = pool
        .install(|| refine_camera_motion(&refine, &input, &Se3::identity()))
        .expect("refine");
    eprintln!(
        "640×480 pair: {} points used, {} inliers, {} iterations, residual {:.2e} px",
        r.points_used, r.inliers, r.iterations, r.residual_px
    );
    c.bench_function("refine_camera_motion 640x480 (one core)", |b| {
        b.iter(|| pool.install(|| refine_camera_motion(&refine, &input, &Se3::identity())))
    });
    // The whole pose stage of `process` (issue 7's "time per stage"): refinement, the
    // geometric rigidity check with its second refinement, the dense alignment and the
    // motion fields.
    let (r0, r1) = (f0.to_rgbd(), f1.to_rgbd());
    let pair = PairInputs {
        frame0: &r0,
        frame1: &r1,
        forward_flow: &gt.optical_flow,
        backward_flow: &gt.optical_flow_backward,
        rigidity0: Some(&gt.rigidity),
        rigidity1: Some(&gt.rigidity_backward),
        output_rigidity0: None,
        init: Se3::identity(),
    };
    // As `process` runs it with the RTN: the check and the depth-guided output mask on.
    let pose_cfg = PoseConfig {
        verify: Some(VerifyConfig::default()),
        depth_guide: Some(DepthGuideConfig::default()),
        ..PoseConfig::default()
    };
    let runs = 20;
    let c0 = support::process_cpu_s();
    for _ in 0..runs {
        std::hint::black_box(
            pool.install(|| estimate_pair(&pose_cfg, &pair))
                .expect("pair"),
        );
    }
    eprintln!(
        "pose stage 640×480 (refine, check, refine, align, compose, depth-guided mask): {:.1} ms CPU per pair (one core)",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3
    );
    let c0 = support::process_cpu_s();
    for _ in 0..runs {
        std::hint::black_box(pool.install(|| {
            compose(
                &f0.intrinsics,
                &f0.depth_m,
                &f1.depth_m,
                &gt.optical_flow,
                &Se3::identity(),
            )
            .expect("fields")
        }));
    }
    eprintln!(
        "  of which the motion fields (eqs. 3-5): {:.1} ms CPU per pair (one core)",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3
    );
    // The dense alignment alone (refine::direct), from the truth moved by 1 cm and 0.5°.
    let direct_input = DirectInput {
        intrinsics: f0.intrinsics,
        color0: &f0.color,
        color1: &f1.color,
        depth0_m: &f0.depth_m,
        depth1_m: &f1.depth_m,
        rigidity0: Some(&gt.rigidity),
        occlusion: None,
    };
    let start = Se3::new(
        nalgebra::Vector3::new(0.006, -0.005, 0.006),
        nalgebra::Vector3::new(0.005, -0.006, 0.003),
    ) * gt.cam1_from_cam0;
    let direct = DirectConfig::default();
    let c0 = support::process_cpu_s();
    let mut last = None;
    for _ in 0..runs {
        last = Some(std::hint::black_box(
            pool.install(|| align(&direct, &direct_input, &start))
                .expect("align"),
        ));
    }
    let last = last.expect("runs > 0");
    eprintln!(
        "  of which the dense alignment: {:.1} ms CPU per pair (one core; {} pixels, {} steps, kept {})",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3,
        last.pixels_used,
        last.iterations,
        last.accepted
    );
    // The depth-guided output mask alone (refine::depth_guide).
    let guide = DepthGuideConfig::default();
    let c0 = support::process_cpu_s();
    for _ in 0..runs {
        std::hint::black_box(
            depth_guided_rigidity(&gt.rigidity, &f0.depth_m, &guide).expect("same size"),
        );
    }
    eprintln!(
        "  of which the depth-guided output mask: {:.1} ms CPU per pair (one core)",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3
    );
    // The check's start mask, snapped at the filter's working resolution with the same
    // guide (DepthGuide::coarse_rigidity).
    let mut shared = DepthGuide::new(&f0.depth_m, &guide);
    let c0 = support::process_cpu_s();
    for _ in 0..runs {
        std::hint::black_box(shared.coarse_rigidity(&gt.rigidity).expect("same size"));
    }
    eprintln!(
        "  of which the depth-guided start of the check: {:.1} ms CPU per pair (one core, guide shared)",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3
    );
    c.bench_function("pose stage 640x480 (one core)", |b| {
        b.iter(|| pool.install(|| estimate_pair(&pose_cfg, &pair)))
    });
    // The solver alone on 10 000 sampled points (what "refinement of 10 000 points"
    // measures): Huber Gauss-Newton with the outlier gate, from identity, with the
    // correspondences' flow perturbed so it has real work to do.
    let samples = sample_correspondences(&refine, &input, false);
    let obs: Vec<Observation> = samples
        .correspondences
        .iter()
        .take(10_000)
        .enumerate()
        .map(|(i, c)| Observation {
            p0: c.p0,
            u1: [
                c.u1.x + 0.3 * ((i as f64) * 0.37).sin(),
                c.u1.y + 0.3 * ((i as f64) * 0.91).cos(),
            ],
        })
        .collect();
    assert_eq!(obs.len(), 10_000, "the pair must give 10 000 points");
    let settings = SolverSettings {
        huber_k_px: refine.huber_k_px,
        max_iterations: refine.max_iterations,
        relative_decrease: refine.relative_decrease,
    };
    let k = f0.intrinsics;
    let sol = pool
        .install(|| {
            solve_gated(
                &k,
                &obs,
                &Se3::identity(),
                &settings,
                refine.outlier_gate_px,
                refine.min_points,
            )
        })
        .expect("solve");
    eprintln!("10 000 points: {} iterations", sol.iterations);
    // CPU time of the whole process per solve: what one unshared core would take.
    let runs = 200;
    let c0 = support::process_cpu_s();
    for _ in 0..runs {
        std::hint::black_box(pool.install(|| {
            solve_gated(
                &k,
                &obs,
                &Se3::identity(),
                &settings,
                refine.outlier_gate_px,
                refine.min_points,
            )
            .ok()
        }));
    }
    eprintln!(
        "gauss-newton 10000 points: {:.3} ms CPU time per solve (one core)",
        (support::process_cpu_s() - c0) / runs as f64 * 1e3
    );
    c.bench_function("gauss-newton 10000 points (one core)", |b| {
        b.iter(|| {
            pool.install(|| {
                solve_gated(
                    &k,
                    &obs,
                    &Se3::identity(),
                    &settings,
                    refine.outlier_gate_px,
                    refine.min_points,
                )
            })
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
