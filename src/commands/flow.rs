//! `rigidflow flow IMG0 IMG1 -o OUT.flo`: DIS optical flow between two images, written as
//! Middlebury `.flo` (and optionally the backward flow and a colour-wheel PNG); `--bench N`
//! times the computation alone and prints `median_ms=<ms>`.

use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::cli::FlowArgs;
use crate::flow::{self, OpticalFlow};
use crate::frame::FlowField;

fn write_flo(path: &std::path::Path, flow_field: &FlowField) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    flow::write_flo(std::io::BufWriter::new(file), flow_field)
        .with_context(|| format!("writing {}", path.display()))
}

/// Runs `flow`.
pub fn run(args: &FlowArgs) -> anyhow::Result<Outcome> {
    let img0 = crate::import::load_color(&args.image0)?;
    let img1 = crate::import::load_color(&args.image1)?;
    anyhow::ensure!(
        (img0.width, img0.height) == (img1.width, img1.height),
        "{} is {}×{} but {} is {}×{}",
        args.image0.display(),
        img0.width,
        img0.height,
        args.image1.display(),
        img1.width,
        img1.height
    );
    let dis = args
        .dis
        .dis(crate::cli::DisPresetArg::Medium)
        .context("DIS parameters")?;
    if let Some(n) = args.bench {
        anyhow::ensure!(n > 0, "--bench needs at least 1 run");
        let mut ms = Vec::with_capacity(n);
        for _ in 0..n {
            let t = Instant::now();
            std::hint::black_box(dis.compute(&img0, &img1)?);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        println!("median_ms={:.3}", ms[ms.len() / 2]);
    }
    let (forward, backward) = match &args.backward {
        Some(_) => {
            let (f, b) = flow::forward_backward(&dis, &img0, &img1)?;
            (f, Some(b))
        }
        None => (dis.compute(&img0, &img1)?, None),
    };
    write_flo(&args.output, &forward)?;
    if let (Some(path), Some(b)) = (&args.backward, &backward) {
        write_flo(path, b)?;
    }
    if let Some(path) = &args.png {
        super::synth::write_png(path, &flow::flow_to_color(&forward, None))?;
    }
    let p = dis.params_for(img0.width, img0.height);
    eprintln!(
        "rigidflow: {}×{} flow written to {} (DIS patch {} stride {} finest scale {} iterations {} variational {})",
        img0.width,
        img0.height,
        args.output.display(),
        p.patch_size,
        p.patch_stride,
        p.finest_scale,
        p.gradient_descent_iterations,
        p.variational.fixed_point_iterations
    );
    Ok(Outcome::Complete)
}
