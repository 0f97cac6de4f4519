//! `rigidflow process IN.mcap -o OUT.mcap`: every consecutive frame pair through flow,
//! rigidity, pose and composition, written as the `/rigidflow/*` topics of DESIGN.md, one
//! message per pair stamped with frame t's header stamp.

use std::time::Instant;

use anyhow::Context;

use super::Outcome;
use crate::camera::Se3;
use crate::cli::{FlowArg, ProcessArgs, RigidityArg};
use crate::flow::PairFlow;
use crate::frame::{FlowField, Mask, RgbdFrame};
use crate::log::aux::{AuxMessage, AuxReader, GroundTruthFlow};
use crate::log::rgbd::{scan, RgbdReader};
use crate::log::{ros, schema, topics, LogError, LogReader, LogWriter};
use crate::pipeline::pair::{estimate_pair, rigid_ratio, PairInputs, PairResult, PoseConfig};
use crate::rtn::RtnModel;

/// Runs `process`.
pub fn run(args: &ProcessArgs) -> anyhow::Result<Outcome> {
    let input = &args.input;
    let reader = LogReader::open(input)?;
    let bar = super::progress_bar(reader.message_count_hint().unwrap_or(0), "scanning");
    let log = scan(&reader, |n| bar.set_position(n))?;
    bar.finish_and_clear();
    if log.messages_read == 0 {
        if let Some(e) = log.damage {
            return Err(e).context("no message could be read");
        }
    }
    let streams = log.rgbd_streams(input, &args.stream.options(args.intrinsics.get()))?;
    let mut needed = Vec::new();
    if args.flow == FlowArg::Gt {
        needed.extend([topics::GT_OPTICAL_FLOW, topics::GT_OPTICAL_FLOW_BACKWARD]);
    }
    if args.rigidity == RigidityArg::Gt {
        needed.push(topics::GT_RIGIDITY);
    }
    for topic in &needed {
        if !log.topics.iter().any(|t| &t.topic == topic) {
            anyhow::bail!(
                "{}: the log has no ground truth on {topic} (needed by {}); logs made by `rigidflow synth` have it",
                input.display(),
                if topic.contains("flow") { "--flow gt" } else { "--rigidity gt" }
            );
        }
    }
    let mut aux = AuxReader::new(&reader, &[topics::GT_RIGIDITY])?;
    let mut pose = PoseConfig {
        method: args.pose,
        ..PoseConfig::default()
    };
    pose.ransac.seed = args.ransac_seed;
    let flow_source = match args.flow {
        FlowArg::Dis => "dis",
        FlowArg::Gt => "gt",
    };
    let mut flow: Box<dyn PairFlow> = match args.flow {
        FlowArg::Dis => Box::new(
            crate::flow::DisOpticalFlow::with_params(args.dis.params())
                .context("DIS parameters")?,
        ),
        FlowArg::Gt => Box::new(GroundTruthFlow::new(&reader)?),
    };
    let rigidity_source = match args.rigidity {
        RigidityArg::Rtn => "rtn",
        RigidityArg::Gt => "gt",
        RigidityArg::None => "none",
    };
    let model = match args.rigidity {
        RigidityArg::Rtn => Some(load_model(args.model.as_deref())?),
        _ => None,
    };

    let mut writer = LogWriter::create(&args.output, args.compression)?;
    let pairs_total = streams.pairs.len().saturating_sub(1) as u64;
    let bar = super::progress_bar(pairs_total, "pairs");
    let started = Instant::now();
    let mut summary = Summary::default();
    let mut prev: Option<RgbdFrame> = None;
    let mut data_loss = log.damage.as_ref().map(|e| e.to_string());
    let result = (|| -> anyhow::Result<()> {
        for item in RgbdReader::new(&reader, &streams)? {
            let frame = match item {
                Ok(f) => f,
                Err(e @ LogError::Damaged { .. }) => {
                    data_loss = Some(e.to_string());
                    break;
                }
                Err(e) => {
                    // A frame that cannot be decoded breaks the chain of pairs; go on.
                    bar.suspend(|| eprintln!("rigidflow: skipping a frame: {e}"));
                    summary.skipped_frames += 1;
                    prev = None;
                    continue;
                }
            };
            if let Some(f0) = prev.take() {
                let t0 = Instant::now();
                let (fwd, bwd) = flow.pair_flow(&f0, &frame).with_context(|| {
                    format!("optical flow of the pair at stamp {}", f0.stamp_ns)
                })?;
                let (r0, r1, init) = match (args.rigidity, &model) {
                    (RigidityArg::Gt, _) => (
                        Some(
                            take_mask(&mut aux, topics::GT_RIGIDITY, &f0)?
                                .ok_or_else(|| missing(topics::GT_RIGIDITY, &f0))?,
                        ),
                        // Frame t+1's mask refines the test at the flow target; a log
                        // with masks only for pair starts still works without it.
                        take_mask(&mut aux, topics::GT_RIGIDITY, &frame)?,
                        Se3::identity(),
                    ),
                    (RigidityArg::Rtn, Some(model)) => {
                        let out = model
                            .infer(&f0, &frame)
                            .with_context(|| format!("RTN on the pair at stamp {}", f0.stamp_ns))?;
                        (Some(out.rigidity0), Some(out.rigidity1), out.cam1_from_cam0)
                    }
                    _ => (None, None, Se3::identity()),
                };
                aux.forget_before(f0.stamp_ns);
                summary.flow_s += t0.elapsed().as_secs_f64();
                let t1 = Instant::now();
                let inputs = PairInputs {
                    frame0: &f0,
                    frame1: &frame,
                    forward_flow: &fwd,
                    backward_flow: &bwd,
                    rigidity0: r0.as_ref(),
                    rigidity1: r1.as_ref(),
                    init,
                };
                let pair = estimate_pair(&pose, &inputs)
                    .with_context(|| format!("pair at stamp {}", f0.stamp_ns))?;
                summary.pose_s += t1.elapsed().as_secs_f64();
                if let Some(why) = &pair.failure {
                    let what = if pair.refined {
                        summary.rigidity_dropped += 1;
                        "note"
                    } else {
                        summary.failures += 1;
                        "camera motion kept at its initial value (RTN pose or identity)"
                    };
                    bar.suspend(|| eprintln!("rigidflow: pair {}: {what}: {why}", summary.pairs));
                }
                let t2 = Instant::now();
                let names = Sources {
                    flow: flow_source,
                    rigidity: rigidity_source,
                    pose: args.pose.name(),
                };
                write_pair(
                    &mut writer,
                    summary.pairs as u64,
                    &f0,
                    &frame,
                    &fwd,
                    &pair,
                    &names,
                )?;
                summary.write_s += t2.elapsed().as_secs_f64();
                summary.pairs += 1;
                bar.inc(1);
            }
            prev = Some(frame);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    if let Err(e) = result {
        writer.abandon();
        return Err(e);
    }
    writer.finish()?;
    let elapsed = started.elapsed().as_secs_f64();
    eprintln!(
        "rigidflow: {} pairs in {elapsed:.2} s ({:.1} pairs/s); pose failures {}, refined without rigidity {}, frames skipped {}; time: flow+rigidity {:.2} s, pose+compose {:.2} s, write {:.2} s",
        summary.pairs,
        summary.pairs as f64 / elapsed.max(1e-9),
        summary.failures,
        summary.rigidity_dropped,
        summary.skipped_frames,
        summary.flow_s,
        summary.pose_s,
        summary.write_s
    );
    println!("wrote {}: {} pairs", args.output.display(), summary.pairs);
    if let Some(why) = data_loss {
        eprintln!("rigidflow: data loss: {why}; the output holds every pair before the damage");
        return Ok(Outcome::DataLoss);
    }
    if summary.skipped_frames > 0 {
        return Ok(Outcome::DataLoss);
    }
    Ok(Outcome::Complete)
}

/// The shipped RTN model (models/rtn.safetensors; see models/README.md).
pub const SHIPPED_MODEL: &[u8] = include_bytes!("../../models/rtn.safetensors");

/// The RTN model at `path`, or the shipped one.
pub fn load_model(path: Option<&std::path::Path>) -> anyhow::Result<RtnModel> {
    match path {
        Some(p) => {
            RtnModel::load(p).with_context(|| format!("loading the RTN model {}", p.display()))
        }
        None => {
            let tensors =
                candle_core::safetensors::load_buffer(SHIPPED_MODEL, &candle_core::Device::Cpu)
                    .context("reading the shipped RTN model")?;
            RtnModel::from_named(tensors).context("the shipped RTN model")
        }
    }
}

#[derive(Default)]
struct Summary {
    pairs: usize,
    failures: usize,
    rigidity_dropped: usize,
    skipped_frames: usize,
    flow_s: f64,
    pose_s: f64,
    write_s: f64,
}

/// The sources named in `PairStats`.
pub struct Sources<'a> {
    /// Flow source.
    pub flow: &'a str,
    /// Rigidity source.
    pub rigidity: &'a str,
    /// Pose method.
    pub pose: &'a str,
}

fn missing(topic: &str, frame: &RgbdFrame) -> anyhow::Error {
    anyhow::anyhow!(
        "{topic} has no message stamped {} (frame {})",
        frame.stamp_ns,
        frame.seq
    )
}

fn check_size<T>(
    topic: &str,
    plane: &crate::frame::Plane<T>,
    frame: &RgbdFrame,
) -> anyhow::Result<()> {
    if (plane.width, plane.height) != (frame.color.width, frame.color.height) {
        anyhow::bail!(
            "{topic} at stamp {} is {}×{}, the frame is {}×{}",
            frame.stamp_ns,
            plane.width,
            plane.height,
            frame.color.width,
            frame.color.height
        );
    }
    Ok(())
}

/// The mask of `topic` at the frame's stamp; `Ok(None)` when the topic has none there.
fn take_mask(aux: &mut AuxReader, topic: &str, frame: &RgbdFrame) -> anyhow::Result<Option<Mask>> {
    match aux.take(topic, frame.stamp_ns)? {
        Some(AuxMessage::Mask(m)) => {
            check_size(topic, &m, frame)?;
            Ok(Some(m))
        }
        Some(_) => anyhow::bail!("{topic} is not a mono8 image"),
        None => Ok(None),
    }
}

/// Writes one pair's `/rigidflow/*` messages at frame t's stamp.
pub fn write_pair(
    writer: &mut LogWriter,
    pair_index: u64,
    f0: &RgbdFrame,
    f1: &RgbdFrame,
    optical_flow: &FlowField,
    pair: &PairResult,
    sources: &Sources,
) -> Result<(), LogError> {
    let t = f0.stamp_ns;
    let frame_id = crate::import::CAMERA_FRAME;
    writer.write_mono8(topics::RIGIDITY, t, frame_id, &pair.rigidity)?;
    writer.write_f32(topics::OPTICAL_FLOW, t, frame_id, optical_flow)?;
    writer.write_f32(topics::EGO_FLOW, t, frame_id, &pair.motion.ego_motion_flow)?;
    writer.write_f32(
        topics::PROJECTED_SCENE_FLOW,
        t,
        frame_id,
        &pair.motion.projected_scene_flow,
    )?;
    writer.write_f32(topics::SCENE_FLOW, t, frame_id, &pair.motion.scene_flow_m)?;
    writer.write_transform_stamped(
        topics::CAMERA_MOTION,
        t,
        topics::CAMERA_T1_FRAME,
        topics::CAMERA_T0_FRAME,
        &pair.cam1_from_cam0,
    )?;
    let stats = ros::PairStats {
        header: crate::log::writer::header(t, frame_id),
        stamp_next: ros::Time::from_ns(f1.stamp_ns),
        pair_index,
        points_used: pair.points_used as u32,
        inliers: pair.inliers as u32,
        rigid_ratio: rigid_ratio(&pair.rigidity) as f32,
        residual_px: pair.residual_px as f32,
        iterations: pair.iterations as u32,
        refined: pair.refined,
        flow_source: sources.flow.into(),
        rigidity_source: sources.rigidity.into(),
        pose_source: sources.pose.into(),
    };
    writer.write(topics::STATS, schema::PAIR_STATS, t, &stats)
}
