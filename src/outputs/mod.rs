//! The output log of `process` and `live`: per pair, the outputs chosen with `--outputs`
//! ([`selection`]) as ROS 2 messages, then a provenance record ([`provenance`]). Besides
//! the data contract's raw fields (equations 3-5 as `32FC2`/`32FC3` images, the mask, the
//! camera motion C1, the stats) it writes standard messages that Foxglove and Rerun draw
//! as they are: the composed trajectory on `/tf` ([`trajectory`]), frame t's points with
//! rigidity and scene flow as a `PointCloud2` ([`points`]), and JPEG renderings
//! ([`renderings`]). [`read`] reads the output log back, for `view` and `eval`.

pub mod points;
pub mod provenance;
pub mod read;
pub mod renderings;
pub mod selection;
pub mod trajectory;

use std::path::PathBuf;

use crate::frame::RgbdFrame;
use crate::log::{ros, schema, topics, LogError, LogWriter};
use crate::pipeline::messages::PairMsg;
use crate::refine::pair::rigid_ratio;
use crate::viz::images::flow_scale;
pub use provenance::Provenance;
pub use selection::{OutputKind, OutputSet};
use trajectory::FramePoses;

/// The world frame of `/tf`: the first frame's camera.
pub const WORLD_FRAME: &str = "world";

/// The sources named in `PairStats`.
#[derive(Clone, Copy, Debug)]
pub struct Sources<'a> {
    /// Flow source.
    pub flow: &'a str,
    /// Rigidity source.
    pub rigidity: &'a str,
    /// Pose method.
    pub pose: &'a str,
}

/// Writes the chosen outputs of each pair, and the provenance at the end.
pub struct PairWriter {
    writer: LogWriter,
    outputs: OutputSet,
    frame_id: String,
    point_stride: Option<usize>,
    sources: Sources<'static>,
    poses: FramePoses,
    provenance: Provenance,
}

impl PairWriter {
    /// Writes `outputs` into `writer`, frame ids `frame_id` (the input's colour frame),
    /// one point per `point_stride`² pixels (`None`: [`points::auto_stride`]).
    pub fn new(
        writer: LogWriter,
        outputs: OutputSet,
        frame_id: &str,
        point_stride: Option<usize>,
        sources: Sources<'static>,
        provenance: Provenance,
    ) -> Self {
        Self {
            writer,
            outputs,
            frame_id: frame_id.to_string(),
            point_stride,
            sources,
            poses: FramePoses::default(),
            provenance,
        }
    }

    /// True when [`PairWriter::write`] needs frame t.
    pub fn needs_frames(&self) -> bool {
        self.outputs.needs_frames()
    }

    /// The provenance record to be written at the end.
    pub fn provenance_mut(&mut self) -> &mut Provenance {
        &mut self.provenance
    }

    /// Writes one pair's outputs at frame t's stamp; `frame0` is frame t (needed by the
    /// point cloud and the renderings).
    pub fn write(&mut self, msg: &PairMsg, frame0: Option<&RgbdFrame>) -> Result<(), LogError> {
        let t = msg.stamp_ns;
        let pair = &msg.result;
        let Self {
            writer: w,
            outputs,
            frame_id,
            point_stride,
            sources,
            poses,
            ..
        } = self;
        let frame_id = frame_id.as_str();
        let frame0 = match frame0 {
            Some(f) => Some(f),
            None if outputs.needs_frames() => {
                return Err(LogError::Write {
                    path: w.path().to_path_buf(),
                    detail: format!(
                    "frame t of pair {} (stamp {t}) is not at hand for its point cloud and images",
                    msg.pair_index
                ),
                })
            }
            None => None,
        };
        let m = &pair.motion;
        let flows = [
            &msg.optical_flow,
            &m.ego_motion_flow,
            &m.projected_scene_flow,
        ];
        // The flow pictures' common scale, computed once for the three (when drawn).
        let mut flow_scale_px = None;
        for &kind in outputs.kinds() {
            let topic = kind.topic();
            match kind {
                OutputKind::Rigidity => w.write_mono8(topic, t, frame_id, &pair.rigidity)?,
                OutputKind::CameraMotion => w.write_transform_stamped(
                    topic,
                    t,
                    topics::CAMERA_T1_FRAME,
                    topics::CAMERA_T0_FRAME,
                    &pair.cam1_from_cam0,
                )?,
                OutputKind::Stats => {
                    let stats = pair_stats(msg, frame_id, sources);
                    w.write(topic, schema::PAIR_STATS, t, &stats)?
                }
                OutputKind::Trajectory => {
                    for (stamp_ns, world_from_cam) in
                        poses.pair(t, msg.stamp_next_ns, &pair.cam1_from_cam0)
                    {
                        w.write_tf(topic, stamp_ns, WORLD_FRAME, frame_id, &world_from_cam)?;
                    }
                }
                OutputKind::CameraInfo => {
                    if let Some(f0) = frame0 {
                        let size = (f0.color.width, f0.color.height);
                        w.write_camera_info(topic, t, frame_id, size, &f0.intrinsics)?;
                    }
                }
                OutputKind::Points => {
                    if let Some(f0) = frame0 {
                        let stride = point_stride.unwrap_or_else(|| {
                            points::auto_stride(f0.depth_m.width, f0.depth_m.height)
                        });
                        let cloud = points::point_cloud(
                            t,
                            frame_id,
                            &f0.intrinsics,
                            &f0.depth_m,
                            &pair.rigidity,
                            &pair.motion.scene_flow_m,
                            stride,
                        )
                        .map_err(|detail| LogError::Write {
                            path: w.path().to_path_buf(),
                            detail: format!("{topic}, pair {}: {detail}", msg.pair_index),
                        })?;
                        w.write(topic, schema::POINT_CLOUD2, t, &cloud)?;
                    }
                }
                OutputKind::RigidityImage => {
                    if let Some(f0) = frame0 {
                        let img = renderings::rigidity_overlay(&f0.color, &pair.rigidity)
                            .map_err(|e| jpeg_err(w, topic, e))?;
                        let jpeg = renderings::jpeg(&img).map_err(|e| jpeg_err(w, topic, e))?;
                        w.write_compressed_image(topic, t, frame_id, "jpeg", &jpeg)?;
                    }
                }
                OutputKind::OpticalFlowImage
                | OutputKind::EgoFlowImage
                | OutputKind::ProjectedSceneFlowImage => {
                    let flow = match kind {
                        OutputKind::OpticalFlowImage => flows[0],
                        OutputKind::EgoFlowImage => flows[1],
                        _ => flows[2],
                    };
                    let scale_px = *flow_scale_px.get_or_insert_with(|| flow_scale(&flows));
                    let jpeg = renderings::jpeg(&renderings::flow_picture(flow, scale_px))
                        .map_err(|e| jpeg_err(w, topic, e))?;
                    w.write_compressed_image(topic, t, frame_id, "jpeg", &jpeg)?;
                }
                OutputKind::OpticalFlow => w.write_f32(topic, t, frame_id, &msg.optical_flow)?,
                OutputKind::EgoFlow => {
                    w.write_f32(topic, t, frame_id, &pair.motion.ego_motion_flow)?
                }
                OutputKind::ProjectedSceneFlow => {
                    w.write_f32(topic, t, frame_id, &pair.motion.projected_scene_flow)?
                }
                OutputKind::SceneFlow => {
                    w.write_f32(topic, t, frame_id, &pair.motion.scene_flow_m)?
                }
            }
        }
        Ok(())
    }

    /// Writes the last frame's pose and the provenance with `status`
    /// ([`provenance::COMPLETE`] or `incomplete: WHY`), then finishes the log. If any of
    /// it fails (a full disk), the partial file is removed: it could never be read.
    pub fn finish(mut self, status: &str) -> Result<PathBuf, LogError> {
        let last_pose = self
            .outputs
            .has(OutputKind::Trajectory)
            .then(|| self.poses.finish())
            .flatten();
        self.provenance.set(provenance::keys::STATUS, status);
        let closing = (|| {
            if let Some((stamp_ns, world_from_cam)) = last_pose {
                self.writer.write_tf(
                    topics::TF,
                    stamp_ns,
                    WORLD_FRAME,
                    &self.frame_id,
                    &world_from_cam,
                )?;
            }
            self.writer
                .write_metadata(provenance::RECORD, self.provenance.entries())
        })();
        match closing {
            Ok(()) => self.writer.finish(),
            Err(e) => {
                self.writer.abandon();
                Err(e)
            }
        }
    }

    /// Drops the unfinished log (removes its partial file).
    pub fn abandon(self) {
        self.writer.abandon()
    }
}

fn jpeg_err(w: &LogWriter, topic: &str, e: String) -> LogError {
    LogError::Write {
        path: w.path().to_path_buf(),
        detail: format!("rendering {topic}: {e}"),
    }
}

/// The `PairStats` of a pair.
fn pair_stats<'a>(msg: &PairMsg, frame_id: &str, sources: &Sources<'a>) -> ros::PairStats<'a> {
    let pair = &msg.result;
    ros::PairStats {
        header: crate::log::writer::header(msg.stamp_ns, frame_id),
        stamp_next: ros::Time::from_ns(msg.stamp_next_ns),
        pair_index: msg.pair_index,
        points_used: pair.points_used as u32,
        inliers: pair.inliers as u32,
        rigid_ratio: rigid_ratio(&pair.rigidity) as f32,
        residual_px: pair.residual_px as f32,
        iterations: pair.iterations as u32,
        refined: pair.refined,
        flow_source: sources.flow.into(),
        rigidity_source: sources.rigidity.into(),
        pose_source: if pair.aligned {
            format!("{}+direct", sources.pose).into()
        } else {
            sources.pose.into()
        },
    }
}
