//! `rigidflow synth`: a synthetic dynamic RGB-D sequence with exact ground truth, written
//! in the input contract plus the ground-truth topics of ARCHITECTURE.md, or a training
//! set.

use std::path::Path;

use anyhow::Context;
use rayon::prelude::*;

use super::Outcome;
use crate::cli::{PresetArg, SynthArgs};
use crate::import::{
    DepthEncoding, CAMERA_FRAME, CAMERA_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, TF_TOPIC, WORLD_FRAME,
};
use crate::log::topics;
use crate::log::{LogWriter, OutputCompression};
use crate::synth::{
    contact_sheet, SynthConfig, SynthFrame, SynthPairGt, SynthPreset, SynthSequence,
};

fn config(args: &SynthArgs) -> anyhow::Result<SynthConfig> {
    let preset = match args.preset {
        PresetArg::Low => SynthPreset::Low,
        PresetArg::Mid => SynthPreset::Mid,
        PresetArg::High => SynthPreset::High,
    };
    let mut cfg =
        SynthConfig::new(preset, args.seed, args.frames).with_size(args.width, args.height);
    if let Some(k) = args.intrinsics.get() {
        cfg.intrinsics = k;
    }
    cfg.fps = args.fps;
    cfg.depth_noise = args.depth_noise;
    cfg.static_camera_fraction = args.static_camera_fraction;
    cfg.realism = crate::cli::realism_of(&args.realism);
    cfg.validate().context("invalid synth settings")?;
    Ok(cfg)
}

/// Writes frame t (input contract + `/gt/rigidity`) and, when given, its pair's ground
/// truth. The input contract and the ground truth go in chunks of their own, so a run
/// that reads only the RGB-D stream never decompresses the ground truth (5.5 of the
/// 7.7 MB of a 640×480 step, before compression).
pub fn write_step(
    writer: &mut LogWriter,
    frame: &SynthFrame,
    pair: Option<&SynthPairGt>,
    depth_encoding: DepthEncoding,
) -> Result<(), crate::log::LogError> {
    let t = frame.stamp_ns;
    writer.write_rgb8(COLOR_TOPIC, t, CAMERA_FRAME, &frame.color)?;
    match depth_encoding {
        DepthEncoding::U16Mm => {
            writer.write_depth_16uc1(DEPTH_TOPIC, t, CAMERA_FRAME, &frame.depth_m)?
        }
        DepthEncoding::F32M => {
            writer.write_depth_32fc1(DEPTH_TOPIC, t, CAMERA_FRAME, &frame.depth_m)?
        }
    }
    let size = (frame.color.width, frame.color.height);
    writer.write_camera_info(CAMERA_INFO_TOPIC, t, CAMERA_FRAME, size, &frame.intrinsics)?;
    writer.write_tf(
        TF_TOPIC,
        t,
        WORLD_FRAME,
        CAMERA_FRAME,
        &frame.world_from_camera,
    )?;
    writer.end_chunk()?;
    writer.write_mono8(topics::GT_RIGIDITY, t, CAMERA_FRAME, &frame.rigidity)?;
    if let Some(gt) = pair {
        writer.write_f32(topics::GT_OPTICAL_FLOW, t, CAMERA_FRAME, &gt.optical_flow)?;
        writer.write_f32(
            topics::GT_OPTICAL_FLOW_BACKWARD,
            t,
            CAMERA_FRAME,
            &gt.optical_flow_backward,
        )?;
        writer.write_mono8(topics::GT_OCCLUSION, t, CAMERA_FRAME, &gt.occlusion)?;
        writer.write_transform_stamped(
            topics::GT_CAMERA_MOTION,
            t,
            topics::CAMERA_T1_FRAME,
            topics::CAMERA_T0_FRAME,
            &gt.cam1_from_cam0,
        )?;
    }
    writer.end_chunk()
}

/// Writes an RGB8 image as PNG.
pub fn write_png(path: &Path, img: &crate::frame::ColorImage) -> anyhow::Result<()> {
    let bytes: Vec<u8> = img.data.iter().flatten().copied().collect();
    image::RgbImage::from_raw(img.width as u32, img.height as u32, bytes)
        .context("preview size")?
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn flow_colors(flow: &crate::frame::FlowField) -> crate::frame::ColorImage {
    crate::flow::color_wheel::flow_to_color(flow, None)
}

/// Runs `synth`.
pub fn run(args: &SynthArgs) -> anyhow::Result<Outcome> {
    let cfg = config(args)?;
    if let Some(dir) = &args.training_set {
        return training_set(&cfg, dir, args);
    }
    let Some(out) = &args.output else {
        anyhow::bail!("give -o OUT.mcap (or --training-set DIR)");
    };
    let sequence = SynthSequence::new(&cfg).context("building the scene")?;
    let mut recorder = crate::viz::Recorder::open(&args.viz.options(), "rigidflow")?;
    let mut writer = LogWriter::create(out, args.compression.into())?;
    let bar = super::progress_bar(cfg.frames as u64, "rendering");
    let mut non_rigid = Vec::with_capacity(cfg.frames);
    let mut preview_done = false;
    let result = (|| -> anyhow::Result<()> {
        for step in sequence.iter() {
            non_rigid.push(crate::synth::non_rigid_ratio(&step.frame.rigidity));
            write_step(
                &mut writer,
                &step.frame,
                step.pair.as_ref(),
                args.depth_encoding.into(),
            )?;
            if let Some(rec) = recorder.as_mut() {
                let f = &step.frame;
                let frame = f.to_rgbd();
                let gt = crate::viz::GroundTruthView {
                    world_from_camera: &f.world_from_camera,
                    rigidity: &f.rigidity,
                    optical_flow: step.pair.as_ref().map(|p| &p.optical_flow),
                    occlusion: step.pair.as_ref().map(|p| &p.occlusion),
                };
                rec.log_frame(f.index as u64, &frame, Some(&gt))?;
            }
            if let (Some(path), false) = (&args.preview, preview_done) {
                let sheet = contact_sheet(&step.frame, step.pair.as_ref(), flow_colors)?;
                write_png(path, &sheet)?;
                preview_done = true;
            }
            bar.inc(1);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    if let Err(e) = result {
        writer.abandon();
        if let Some(rec) = recorder {
            rec.abandon();
        }
        return Err(e);
    }
    let messages = writer.message_count();
    writer.finish()?;
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    let mean = non_rigid.iter().sum::<f64>() / non_rigid.len().max(1) as f64;
    println!(
        "wrote {}: {} frames {}×{} ({} pairs), preset {}, seed {}, {messages} messages, non-rigid {:.1} % of pixels on average",
        out.display(),
        cfg.frames,
        cfg.width,
        cfg.height,
        cfg.frames.saturating_sub(1),
        cfg.preset.name(),
        cfg.seed,
        mean * 100.0
    );
    if let Some(p) = &args.preview {
        println!("preview: {}", p.display());
    }
    Ok(Outcome::Complete)
}

fn training_set(cfg: &SynthConfig, dir: &Path, args: &SynthArgs) -> anyhow::Result<Outcome> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let bar = super::progress_bar(args.count as u64, "training pairs");
    let compression = args.compression.into();
    let results: Vec<anyhow::Result<()>> = (0..args.count)
        .into_par_iter()
        .map(|i| {
            let pair = crate::synth::training_pair(cfg, i)?;
            let path = dir.join(format!("pair_{i:06}.mcap"));
            let mut w = LogWriter::create(&path, compression)?;
            let depth_encoding = args.depth_encoding.into();
            write_step(&mut w, &pair.frame0, Some(&pair.gt), depth_encoding)?;
            write_step(&mut w, &pair.frame1, None, depth_encoding)?;
            w.finish()?;
            bar.inc(1);
            Ok(())
        })
        .collect();
    bar.finish_and_clear();
    for r in results {
        r?;
    }
    println!("wrote {} training pairs to {}", args.count, dir.display());
    Ok(Outcome::Complete)
}

/// Compression used when other commands synthesise logs for themselves.
pub const DEFAULT_COMPRESSION: OutputCompression = OutputCompression::Zstd;
