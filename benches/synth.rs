//! `rigidflow synth` speed and preset statistics (issue: synth, "Measure and report"):
//! frames/s with full ground truth (colour, depth, rigidity, forward and backward flow,
//! occlusion) at 320×240 and 640×480 on one core, and the non-rigid ratio of each preset
//! over 20 seeds (mean, min, max). Frames/s are from this thread's CPU time, so a busy
//! machine does not distort them; wall-clock frames/s are printed beside them.
//! Run: `cargo bench --bench synth [-- --frames 60 --seeds 20]`.

mod support;

use std::time::Instant;

use rigidflow::synth::{non_rigid_ratio, SynthConfig, SynthPreset, SynthSequence};

fn main() {
    rigidflow::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let frames = arg("--frames", 60);
    let seeds = arg("--seeds", 20) as u64;
    // One rayon thread: the renderer is measured on one core.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    pool.install(|| {
        for (w, h) in [(320, 240), (640, 480)] {
            for preset in SynthPreset::ALL {
                let (mut cpu_fps, mut wall_fps) = (Vec::new(), Vec::new());
                for seed in 0..3 {
                    let seq = SynthSequence::new(&SynthConfig::new(preset, seed, frames).with_size(w, h)).expect("scene");
                    let (c0, t0) = (support::thread_cpu_s(), Instant::now());
                    let n = seq.iter().map(std::hint::black_box).count();
                    cpu_fps.push(n as f64 / (support::thread_cpu_s() - c0));
                    wall_fps.push(n as f64 / t0.elapsed().as_secs_f64());
                }
                let med = |v: &mut Vec<f64>| {
                    v.sort_by(f64::total_cmp);
                    v[v.len() / 2]
                };
                println!(
                    "{w}x{h} {:<4} full ground truth: {:.1} frames/s (CPU time), {:.1} frames/s wall",
                    preset.name(),
                    med(&mut cpu_fps),
                    med(&mut wall_fps)
                );
            }
        }
    });
    for preset in SynthPreset::ALL {
        let ratios: Vec<f64> = (0..seeds)
            .map(|seed| {
                let seq =
                    SynthSequence::new(&SynthConfig::new(preset, seed, frames)).expect("scene");
                let sum: f64 = seq.iter().map(|s| non_rigid_ratio(&s.frame.rigidity)).sum();
                sum / frames as f64
            })
            .collect();
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        let min = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        let max = ratios.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = preset.non_rigid_bucket();
        println!(
            "{:<4} non-rigid over {seeds} seeds × {frames} frames: mean {:.3} min {:.3} max {:.3} (bucket [{lo}, {hi}))",
            preset.name(),
            mean,
            min,
            max
        );
    }
}
