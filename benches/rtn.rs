//! RTN inference speed (issue 6: "Inference time at the default size, both directions,
//! on 2 cores: goal ≤ 40 ms"). The shipped model runs both directions of a synthetic
//! RgbdFrame pair (preset high) at 640×480 and at 320×240: encoding and resizing to the
//! network size, one batch of two through the network, and the masks resampled back to
//! the input size — what `RtnModel::infer` does for `rigidflow process`. candle and
//! rayon are limited to 2 threads. Then the same with the output pass of
//! `--rtn-output-size 256x192` (one more forward pass at that size), what it costs.
//! Run: `cargo bench --bench rtn`.

mod support;

use std::time::Instant;

use criterion::Criterion;
use rigidflow::frame::RgbdFrame;
use rigidflow::rtn::RtnModel;
use rigidflow::synth::{SynthConfig, SynthPreset, SynthSequence};

/// Threads of candle's and rayon's pools (the 2 cores).
const THREADS: &str = "2";

fn shipped_model() -> RtnModel {
    let bytes = include_bytes!("../models/rtn.safetensors");
    let tensors = candle_core::safetensors::load_buffer(bytes, &candle_core::Device::Cpu)
        .expect("shipped model parses");
    RtnModel::from_named(tensors).expect("shipped model loads")
}

fn pair(width: usize, height: usize) -> (RgbdFrame, RgbdFrame) {
    let cfg = SynthConfig::new(SynthPreset::High, 17, 2).with_size(width, height);
    let seq = SynthSequence::new(&cfg).expect("scene");
    let frame = |t: usize| {
        let f = seq.frame(t).expect("frame");
        RgbdFrame {
            stamp_ns: f.stamp_ns,
            seq: t as u64,
            color: f.color,
            depth_m: f.depth_m,
            intrinsics: f.intrinsics,
        }
    };
    (frame(0), frame(1))
}

fn bench(c: &mut Criterion, model: &RtnModel, name: &str) {
    let mut group = c.benchmark_group(name);
    group.sample_size(30);
    for (w, h) in [(640, 480), (320, 240)] {
        let (f0, f1) = pair(w, h);
        // Wall and process CPU time per call over a fixed run, printed as figures.
        model.infer(&f0, &f1).expect("warm-up");
        let n = 20;
        let (t0, c0) = (Instant::now(), support::process_cpu_s());
        for _ in 0..n {
            std::hint::black_box(model.infer(&f0, &f1).expect("infer"));
        }
        let wall_ms = t0.elapsed().as_secs_f64() * 1e3 / n as f64;
        let cpu_ms = (support::process_cpu_s() - c0) * 1e3 / n as f64;
        let c = model.config();
        let extra = model
            .output_size()
            .map_or_else(String::new, |(ow, oh)| format!(" + output pass {ow}×{oh}"));
        eprintln!(
            "{w}×{h} → network {}×{} (×{}){extra}: {wall_ms:.1} ms wall, {cpu_ms:.1} ms CPU \
             per pair (both directions, {THREADS} threads; goal ≤ 40 ms without the output \
             pass)",
            c.input_width, c.input_height, c.width_multiplier
        );
        group.bench_function(format!("{w}x{h}"), |b| {
            b.iter(|| model.infer(&f0, &f1).expect("infer"))
        });
    }
    group.finish();
}

fn main() {
    rigidflow::allocator::keep_freed_memory();
    // Before any pool exists: candle's CPU pool and rayon's read these.
    std::env::set_var("RAYON_NUM_THREADS", THREADS);
    std::env::set_var("CANDLE_NUM_THREADS", THREADS);
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c, &shipped_model(), "rtn_infer_both_directions");
    let sharp = shipped_model()
        .with_output_size(Some((256, 192)))
        .expect("output pass size");
    bench(&mut c, &sharp, "rtn_infer_with_output_pass_256x192");
    c.final_summary();
}
