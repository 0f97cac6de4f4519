//! The recorder: one Rerun `RecordingStream` to a file, a running viewer or a spawned
//! one, and the mapping of a pair's results (or a `synth` frame) onto the entity tree of
//! `viz/mod.rs`. The only I/O of `viz/`: the SDK's sink, and the rename that completes
//! an `.rrd`.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::rr::{self, RecordingStream, RecordingStreamBuilder};

use super::blueprint::send_default_blueprint;
use super::cloud::{back_project, scene_flow_arrows};
use super::images::{self, RIGIDITY_CLASSES};
use super::trajectory::{relative_to_first, CameraTrajectory};
use super::{paths, VizError, VizOptions};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{ColorImage, FlowField, Mask, Plane, RgbdFrame};
use crate::refine::pair::{rigid_ratio, PairResult};

/// The colour of the camera's trajectory line (neither class colour: it is no point).
/// Most positions the trajectory strip holds (older ones are thinned beyond it).
const TRAJECTORY_POINTS: usize = 2048;

const TRAJECTORY_RGB: [u8; 3] = [250, 200, 40];

/// An entity's rows are handed on once they hold this many bytes (the SDK's default is
/// 2 MiB or 200 ms): an image or cloud goes to the file writer with its own pair, in the
/// time the run leaves idle, instead of piling up for the flush at the end of the run.
/// The small rows (scalars, poses) still gather for 200 ms, so they stay few chunks.
const BATCH_FLUSH_BYTES: u64 = 128 * 1024;

/// How long `finish` waits for a viewer to take the last data.
const GRPC_FLUSH_TIMEOUT: Duration = Duration::from_secs(60);
/// ...and then for the connection to close.
const GRPC_CLOSE_GRACE: Duration = Duration::from_secs(2);

/// One pair's results, borrowed from wherever they live (`process`, `live`, `view`).
pub struct PairView<'a> {
    /// Index of the pair in the stream, from 0 (the `frame` timeline).
    pub pair_index: u64,
    /// Frame t's header stamp (the `log_time` timeline).
    pub stamp0_ns: u64,
    /// Frame t+1's header stamp (to tell a broken chain of pairs).
    pub stamp1_ns: u64,
    /// Frame t (colour, depth, intrinsics); `None` when only the output log is known
    /// (`view` without `--input`): then the pinhole, colour, depth, points and arrows
    /// are left out.
    pub frame0: Option<&'a RgbdFrame>,
    /// Forward optical flow of frame t.
    pub optical_flow: &'a FlowField,
    /// The pair's camera motion, motion fields, rigidity and statistics.
    pub result: &'a PairResult,
    /// Wall-clock milliseconds spent on this pair (`stats/ms/<name>`: the pipeline
    /// stages' `flow`, `rigidity`, `pose_compose` as they travelled with the pair, then
    /// e.g. the sink's `write` and `pair_interval`); empty when unknown.
    pub stage_ms: &'a [(&'a str, f64)],
}

/// One pair's results, owned: what a run hands to the [`super::BackgroundRecorder`]
/// (the graph's sink builds it from the pair message it received).
#[derive(Clone, Debug)]
pub struct PairRecord {
    /// Index of the pair in the stream, from 0.
    pub pair_index: u64,
    /// Frame t's header stamp.
    pub stamp0_ns: u64,
    /// Frame t+1's header stamp.
    pub stamp1_ns: u64,
    /// Frame t, when it was kept for the recording.
    pub frame0: Option<RgbdFrame>,
    /// Forward optical flow of frame t.
    pub optical_flow: FlowField,
    /// The pair's camera motion, motion fields, rigidity and statistics.
    pub result: PairResult,
    /// Wall-clock milliseconds spent on this pair, as in [`PairView::stage_ms`].
    pub stage_ms: Vec<(&'static str, f64)>,
}

impl PairRecord {
    /// The record as a [`PairView`].
    pub fn view(&self) -> PairView<'_> {
        PairView {
            pair_index: self.pair_index,
            stamp0_ns: self.stamp0_ns,
            stamp1_ns: self.stamp1_ns,
            frame0: self.frame0.as_ref(),
            optical_flow: &self.optical_flow,
            result: &self.result,
            stage_ms: &self.stage_ms,
        }
    }
}

impl<'a> PairView<'a> {
    /// The view of a pair as `process` has it: both frames, the flow and the result.
    pub fn new(
        pair_index: u64,
        frame0: &'a RgbdFrame,
        frame1: &'a RgbdFrame,
        optical_flow: &'a FlowField,
        result: &'a PairResult,
        stage_ms: &'a [(&'a str, f64)],
    ) -> Self {
        Self {
            pair_index,
            stamp0_ns: frame0.stamp_ns,
            stamp1_ns: frame1.stamp_ns,
            frame0: Some(frame0),
            optical_flow,
            result,
            stage_ms,
        }
    }
}

/// Ground truth of a `synth` frame.
pub struct GroundTruthView<'a> {
    /// Pose of the camera in the generator's world; logged relative to the first frame's.
    pub world_from_camera: &'a Se3,
    /// True rigidity of the frame (255 static).
    pub rigidity: &'a Mask,
    /// True forward flow to the next frame (none for the last frame).
    pub optical_flow: Option<&'a FlowField>,
    /// True occlusion (255 = not visible in the next frame).
    pub occlusion: Option<&'a Mask>,
}

enum Sink {
    /// Writing `partial`, renamed to `path` by `finish`.
    File { partial: PathBuf, path: PathBuf },
    /// Streaming to a viewer at `url` (given or spawned).
    Viewer { url: String, spawned: bool },
}

impl Sink {
    fn describe(&self) -> String {
        match self {
            Sink::File { path, .. } => format!("--rrd {}", path.display()),
            Sink::Viewer { url, spawned } if *spawned => format!("--spawn ({url})"),
            Sink::Viewer { url, .. } => format!("--connect={url}"),
        }
    }
}

/// A Rerun recording being written (see the module documentation of `viz`).
pub struct Recorder {
    rec: RecordingStream,
    sink: Sink,
    scale: usize,
    jpeg_quality: Option<u8>,
    points_stride: usize,
    trajectory: CameraTrajectory,
    /// The camera positions logged so far (`world/trajectory`), metres in the world.
    trajectory_positions: Vec<[f32; 3]>,
    /// The first ground-truth pose (`log_frame`), the world of a `synth` recording.
    first_world_from_camera: Option<Se3>,
    /// The pinhole last logged: intrinsics at full size and the full size.
    pinhole: Option<(Intrinsics, (usize, usize))>,
}

fn log_err(entity: &str) -> impl FnOnce(rr::RecordingStreamError) -> VizError + '_ {
    move |e| VizError::Log {
        entity: entity.to_string(),
        detail: e.to_string(),
    }
}

/// `PATH.partial` beside `PATH`.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}

impl Recorder {
    /// The recording the flags ask for, or `None` when none of --rrd, --connect, --spawn
    /// was given. Sends the annotation context, the world's axes and the blueprint.
    pub fn open(args: &VizOptions, app_id: &'static str) -> Result<Option<Recorder>, VizError> {
        let batching = rr::log::ChunkBatcherConfig {
            flush_num_bytes: BATCH_FLUSH_BYTES,
            ..rr::log::ChunkBatcherConfig::DEFAULT
        };
        // The SDK's environment variables (RERUN_FLUSH_*) still take precedence.
        let batching = batching.apply_env().map_err(|e| VizError::Sink {
            sink: "the recording's batcher".into(),
            detail: e.to_string(),
        })?;
        let builder = RecordingStreamBuilder::new(app_id)
            .enabled(true)
            .batcher_config(batching);
        let (rec, sink) = if let Some(path) = &args.rrd {
            let partial = partial_path(path);
            let sink = Sink::File {
                partial: partial.clone(),
                path: path.clone(),
            };
            let rec = builder.save(&partial).map_err(|e| VizError::Sink {
                sink: sink.describe(),
                detail: format!("cannot create {}: {e}", partial.display()),
            })?;
            (rec, sink)
        } else if let Some(url) = &args.connect {
            let sink = Sink::Viewer {
                url: url.clone(),
                spawned: false,
            };
            let rec = builder
                .connect_grpc_opts(url.clone())
                .map_err(|e| VizError::Sink {
                    sink: sink.describe(),
                    detail: format!("{e} (expected a URL like {})", super::DEFAULT_CONNECT_URL),
                })?;
            (rec, sink)
        } else if args.spawn {
            let sink = Sink::Viewer {
                url: super::DEFAULT_CONNECT_URL.to_string(),
                spawned: true,
            };
            let rec = builder.spawn().map_err(|e| VizError::Sink {
                sink: "--spawn".to_string(),
                detail: format!(
                    "{e}\nThe viewer must be version {}; or write a file with --rrd and open \
                     it later with `rerun FILE.rrd`.",
                    super::RERUN_VERSION
                ),
            })?;
            (rec, sink)
        } else {
            return Ok(None);
        };
        // The SDK's own `log_time` is the wall clock; ours is the log's stamp.
        rec.set_log_time_enabled(false);
        let recorder = Recorder {
            rec,
            sink,
            scale: args.scale.max(1) as usize,
            jpeg_quality: args.jpeg_quality,
            points_stride: args.points_stride.max(1) as usize,
            trajectory: CameraTrajectory::new(),
            trajectory_positions: Vec::new(),
            first_world_from_camera: None,
            pinhole: None,
        };
        recorder.log_static_context(app_id)?;
        Ok(Some(recorder))
    }

    fn log_static_context(&self, app_id: &'static str) -> Result<(), VizError> {
        send_default_blueprint(&self.rec, app_id).map_err(log_err("blueprint"))?;
        let classes = RIGIDITY_CLASSES
            .map(|(id, label, [r, g, b])| (u16::from(id), label, rr::Rgba32::from_rgb(r, g, b)));
        self.rec
            .log_static(paths::WORLD, &rr::AnnotationContext::new(classes))
            .map_err(log_err(paths::WORLD))?;
        self.rec
            .log_static(paths::WORLD, &rr::ViewCoordinates::RDF())
            .map_err(log_err(paths::WORLD))
    }

    /// Sets both timelines for what is logged next: `frame` = `frame_index`, `log_time` =
    /// `stamp_ns`. `log_pair` and `log_frame` set them themselves; `eval` calls this
    /// before [`Recorder::log_scalar`].
    pub fn set_time(&self, frame_index: u64, stamp_ns: u64) {
        self.rec.set_time_sequence(
            paths::FRAME_TIMELINE,
            i64::try_from(frame_index).unwrap_or(i64::MAX),
        );
        self.rec.set_timestamp_nanos_since_epoch(
            paths::LOG_TIME_TIMELINE,
            i64::try_from(stamp_ns).unwrap_or(i64::MAX),
        );
    }

    /// Logs `value` as the scalar `stats/<name>` at the current time (e.g.
    /// `eval/flow_epe_px`); NaN and infinities are logged as they are (Rerun leaves a gap).
    pub fn log_scalar(&self, name: &str, value: f64) -> Result<(), VizError> {
        let entity = paths::stat(name);
        self.rec
            .log(entity.as_str(), &rr::Scalars::single(value))
            .map_err(log_err(&entity))
    }

    /// Logs one pair: the camera pose, trajectory and pinhole, frame t's colour and depth,
    /// rigidity, the three flows, the point cloud, the scene-flow arrows and the
    /// statistics, with the stages' milliseconds and the recording's own (`stats/ms/rrd`).
    pub fn log_pair(&mut self, pair: &PairView) -> Result<(), VizError> {
        let started = Instant::now();
        let r = pair.result;
        let size = (pair.optical_flow.width, pair.optical_flow.height);
        check_pair_sizes(pair, size)?;
        self.set_time(pair.pair_index, pair.stamp0_ns);
        let world_from_cam0 =
            self.trajectory
                .pose_then_advance(pair.stamp0_ns, pair.stamp1_ns, &r.cam1_from_cam0);
        self.log_pose(&world_from_cam0)?;
        if let Some(f0) = pair.frame0 {
            self.log_camera(f0)?;
            let points = back_project(
                &f0.depth_m,
                &f0.intrinsics,
                Some(&r.rigidity),
                self.points_stride,
                &world_from_cam0,
            );
            self.log_points(&points)?;
            let arrows = scene_flow_arrows(
                &f0.depth_m,
                &f0.intrinsics,
                &r.rigidity,
                &r.motion.scene_flow_m,
                self.points_stride * 2,
                &world_from_cam0,
            );
            let entity = paths::SCENE_FLOW;
            self.rec
                .log(
                    entity,
                    &rr::Arrows3D::from_vectors(arrows.vectors)
                        .with_origins(arrows.origins)
                        .with_class_ids([u16::from(images::MOVING_CLASS)]),
                )
                .map_err(log_err(entity))?;
        }
        self.log_rigidity(paths::RIGIDITY, &r.rigidity)?;
        let flows = [
            (paths::OPTICAL_FLOW, pair.optical_flow),
            (paths::EGO_FLOW, &r.motion.ego_motion_flow),
            (paths::PROJECTED_SCENE_FLOW, &r.motion.projected_scene_flow),
        ];
        let scale_px = images::flow_scale(&flows.map(|(_, f)| f));
        for (entity, flow) in flows {
            let small = images::subsample(flow, self.scale);
            let picture = images::FlowColorTable::shared().picture(&small, scale_px);
            self.log_rgb(entity, Cow::Owned(picture))?;
        }
        self.log_scalar("inliers", r.inliers as f64)?;
        self.log_scalar("points_used", r.points_used as f64)?;
        self.log_scalar("rigid_ratio", rigid_ratio(&r.rigidity))?;
        self.log_scalar("residual_px", r.residual_px)?;
        self.log_scalar("iterations", r.iterations as f64)?;
        self.log_scalar("refined", if r.refined { 1.0 } else { 0.0 })?;
        self.log_scalar("flow_scale_px", f64::from(scale_px))?;
        let own = [("rrd", started.elapsed().as_secs_f64() * 1e3)];
        let stages = pair.stage_ms.iter().chain(&own);
        for (stage, ms) in stages {
            let entity = paths::stage_ms(stage);
            self.rec
                .log(entity.as_str(), &rr::Scalars::single(*ms))
                .map_err(log_err(&entity))?;
        }
        Ok(())
    }

    /// Logs one frame of a `synth` sequence at `frame` = `frame_index`: colour, depth,
    /// pinhole and points, and with ground truth the pose (relative to the first frame's),
    /// the true rigidity, flow and occlusion.
    pub fn log_frame(
        &mut self,
        frame_index: u64,
        frame: &RgbdFrame,
        gt: Option<&GroundTruthView>,
    ) -> Result<(), VizError> {
        let size = (frame.color.width, frame.color.height);
        let what = || format!("frame {frame_index}");
        check_size(&what(), "depth", &frame.depth_m, size)?;
        if let Some(g) = gt {
            check_size(&what(), "ground-truth rigidity", g.rigidity, size)?;
            if let Some(f) = g.optical_flow {
                check_size(&what(), "ground-truth flow", f, size)?;
            }
            if let Some(m) = g.occlusion {
                check_size(&what(), "ground-truth occlusion", m, size)?;
            }
        }
        self.set_time(frame_index, frame.stamp_ns);
        let world_from_cam = match gt {
            Some(g) => {
                let first = *self
                    .first_world_from_camera
                    .get_or_insert(*g.world_from_camera);
                relative_to_first(&first, g.world_from_camera)
            }
            None => Se3::identity(),
        };
        self.log_pose(&world_from_cam)?;
        self.log_camera(frame)?;
        let points = back_project(
            &frame.depth_m,
            &frame.intrinsics,
            gt.map(|g| g.rigidity),
            self.points_stride,
            &world_from_cam,
        );
        self.log_points(&points)?;
        if let Some(g) = gt {
            self.log_rigidity(paths::RIGIDITY, g.rigidity)?;
            if let Some(flow) = g.optical_flow {
                let scale_px = images::flow_scale(&[flow]);
                let small = images::subsample(flow, self.scale);
                self.log_rgb(
                    paths::OPTICAL_FLOW,
                    Cow::Owned(images::FlowColorTable::shared().picture(&small, scale_px)),
                )?;
            }
            if let Some(occ) = g.occlusion {
                let small = images::subsample(occ, self.scale).into_owned();
                let entity = paths::OCCLUSION;
                self.rec
                    .log(
                        entity,
                        &rr::Image::from_l8(small.data, dims(small.width, small.height)),
                    )
                    .map_err(log_err(entity))?;
            }
            self.log_scalar("rigid_ratio", rigid_ratio(g.rigidity))?;
        }
        Ok(())
    }

    /// The camera's pose at `world/camera` and the line of every camera position so far
    /// at `world/trajectory`.
    fn log_pose(&mut self, world_from_cam: &Se3) -> Result<(), VizError> {
        let t = world_from_cam.translation.vector;
        let q = world_from_cam.rotation.coords; // x, y, z, w
        let position = [t.x as f32, t.y as f32, t.z as f32];
        let entity = paths::CAMERA;
        self.rec
            .log(
                entity,
                &rr::Transform3D::from_translation_rotation(
                    position,
                    rr::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
                ),
            )
            .map_err(log_err(entity))?;
        self.trajectory_positions.push(position);
        if self.trajectory_positions.len() > TRAJECTORY_POINTS {
            // The strip is logged whole each pair: keep it bounded on long runs by
            // dropping every second position (the newest stays).
            let last = self.trajectory_positions.len() - 1;
            let mut i = 0;
            self.trajectory_positions.retain(|_| {
                i += 1;
                (i - 1) % 2 == 0 || i - 1 == last
            });
        }
        let entity = paths::TRAJECTORY;
        self.rec
            .log(
                entity,
                &rr::LineStrips3D::new([self.trajectory_positions.iter().copied()]).with_colors([
                    rr::Color::from_rgb(TRAJECTORY_RGB[0], TRAJECTORY_RGB[1], TRAJECTORY_RGB[2]),
                ]),
            )
            .map_err(log_err(entity))
    }

    /// The pinhole (when the intrinsics or size changed), colour and depth of a frame.
    fn log_camera(&mut self, frame: &RgbdFrame) -> Result<(), VizError> {
        let full = (frame.color.width, frame.color.height);
        if self.pinhole != Some((frame.intrinsics, full)) {
            let (w, h) = images::scaled_size(full.0, full.1, self.scale);
            let k = images::scaled_intrinsics(&frame.intrinsics, self.scale);
            let entity = paths::IMAGE;
            self.rec
                .log(
                    entity,
                    &pinhole(&k, (w, h), image_plane_distance_m(&frame.depth_m)),
                )
                .map_err(log_err(entity))?;
            self.pinhole = Some((frame.intrinsics, full));
        }
        self.log_rgb(
            paths::COLOR,
            images::downscale_color(&frame.color, self.scale),
        )?;
        let depth = images::subsample(&frame.depth_m, self.scale);
        let entity = paths::DEPTH;
        self.rec
            .log(
                entity,
                &rr::DepthImage::from_data_type_and_bytes(
                    // One copy, straight from the frame at full size.
                    bytemuck::cast_slice::<f32, u8>(&depth.data).to_vec(),
                    dims(depth.width, depth.height),
                    rr::ChannelDatatype::F32,
                )
                .with_meter(1.0),
            )
            .map_err(log_err(entity))
    }

    fn log_points(&self, points: &super::cloud::WorldPoints) -> Result<(), VizError> {
        let entity = paths::POINTS;
        self.rec
            .log(
                entity,
                &rr::Points3D::new(points.positions.iter().copied())
                    .with_class_ids(points.class_ids.iter().copied()),
            )
            .map_err(log_err(entity))
    }

    fn log_rigidity(&self, entity: &str, mask: &Mask) -> Result<(), VizError> {
        let classes = images::rigidity_classes(&images::subsample(mask, self.scale));
        let format = rr::components::ImageFormat::segmentation(
            dims(classes.width, classes.height),
            rr::ChannelDatatype::U8,
        );
        self.rec
            .log(entity, &rr::SegmentationImage::new(classes.data, format))
            .map_err(log_err(entity))
    }

    /// An RGB picture, raw or (with `--viz-jpeg`) as JPEG.
    /// Logs a colour image, raw or as JPEG; an owned image's pixels go to Rerun as they
    /// are (no copy).
    fn log_rgb(&self, entity: &str, img: Cow<'_, ColorImage>) -> Result<(), VizError> {
        match self.jpeg_quality {
            Some(q) => {
                let bytes = images::encode_jpeg(&img, q).map_err(|detail| VizError::Log {
                    entity: entity.to_string(),
                    detail: format!("JPEG encoding: {detail}"),
                })?;
                self.rec.log(
                    entity,
                    &rr::EncodedImage::from_file_contents(bytes)
                        .with_media_type(rr::MediaType::jpeg()),
                )
            }
            None => {
                let size = dims(img.width, img.height);
                let bytes = match img {
                    Cow::Owned(img) => images::into_rgb_bytes(img),
                    Cow::Borrowed(img) => images::rgb_bytes(img),
                };
                self.rec.log(entity, &rr::Image::from_rgb24(bytes, size))
            }
        }
        .map_err(log_err(entity))
    }

    /// Breaks in the chain of pairs seen so far (a pair whose frame t was not the previous
    /// pair's frame t+1; the trajectory keeps the last pose there).
    pub fn trajectory_gaps(&self) -> u64 {
        self.trajectory.gaps()
    }

    /// Completes the recording: flushes everything to the sink and, for `--rrd`, closes
    /// the file (with its footer) and renames PATH.partial to PATH.
    pub fn finish(self) -> Result<(), VizError> {
        let Recorder { rec, sink, .. } = self;
        let finish_err = |detail: String| VizError::Finish {
            sink: sink.describe(),
            detail,
        };
        let flushed = match &sink {
            Sink::File { .. } => {
                let flushed = rec.flush_blocking();
                // Drops the sink: the file sink writes its footer and closes the file.
                rec.disconnect();
                drop(rec);
                flushed.map_err(|e| e.to_string())
            }
            Sink::Viewer { .. } => {
                // A viewer that never answers (a closed port, a viewer gone) must not hold
                // the run: the SDK's flush gives up after its timeout, but dropping its
                // gRPC sink then waits for the connection for good. So the flush and the
                // drop run on their own thread, and the run waits for them only so long;
                // the process's exit ends that thread.
                let (done, result) = std::sync::mpsc::channel();
                let spawned = std::thread::Builder::new()
                    .name("rerun-finish".into())
                    .spawn(move || {
                        let flushed = rec.flush_with_timeout(GRPC_FLUSH_TIMEOUT);
                        rec.disconnect();
                        drop(rec);
                        let _ = done.send(flushed.map_err(|e| e.to_string()));
                    });
                match spawned {
                    Err(e) => Err(format!("starting its thread: {e}")),
                    Ok(_) => result
                        .recv_timeout(GRPC_FLUSH_TIMEOUT + GRPC_CLOSE_GRACE)
                        .unwrap_or_else(|_| {
                            Err(format!(
                                "the viewer did not take the recording within {} s; is it running there?",
                                (GRPC_FLUSH_TIMEOUT + GRPC_CLOSE_GRACE).as_secs()
                            ))
                        }),
                }
            }
        };
        flushed.map_err(finish_err)?;
        if let Sink::File { partial, path } = &sink {
            // A recording the run replaces is removed first: renaming over an existing file
            // makes ext4 (auto_da_alloc) write the whole new file out before the rename
            // returns, tens of ms at the end of every run that overwrites its recording.
            // The new file is complete either way; only the old one goes a moment earlier.
            let _ = std::fs::remove_file(path);
            std::fs::rename(partial, path).map_err(|e| {
                finish_err(format!(
                    "renaming {} to {}: {e}",
                    partial.display(),
                    path.display()
                ))
            })?;
        }
        Ok(())
    }

    /// Gives up on the recording: for `--rrd`, the partial file is removed.
    pub fn abandon(self) {
        let Recorder { rec, sink, .. } = self;
        if let Sink::Viewer { .. } = sink {
            // Closing a gRPC sink waits for its connection, which a viewer that never
            // answers never gives: the thread is left to the process's exit.
            let _ = std::thread::Builder::new()
                .name("rerun-abandon".into())
                .spawn(move || {
                    rec.disconnect();
                    drop(rec);
                });
            return;
        }
        rec.disconnect();
        drop(rec);
        if let Sink::File { partial, .. } = sink {
            // Best effort: the partial file is never presented as a recording anyway.
            let _ = std::fs::remove_file(partial);
        }
    }
}

fn dims(width: usize, height: usize) -> [u32; 2] {
    [
        u32::try_from(width).unwrap_or(u32::MAX),
        u32::try_from(height).unwrap_or(u32::MAX),
    ]
}

/// Rerun's pinhole of intrinsics `k` (pixel centres at integer coordinates, as
/// `crate::camera` has them) for a `size` image: Rerun puts pixel centres at +0.5, so the
/// principal point moves by half a pixel. Camera axes RDF (the optical frame).
pub fn pinhole(k: &Intrinsics, size: (usize, usize), image_plane_distance_m: f32) -> rr::Pinhole {
    let [fx, fy, cx, cy] = pinhole_matrix_entries(k);
    rr::Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx, cy, 1.0]])
        .with_resolution([size.0 as f32, size.1 as f32])
        .with_camera_xyz(rr::components::ViewCoordinates::RDF)
        .with_image_plane_distance(image_plane_distance_m)
}

/// `[fx, fy, cx, cy]` of Rerun's pinhole for `k` (principal point +0.5 px).
pub fn pinhole_matrix_entries(k: &Intrinsics) -> [f32; 4] {
    [
        k.fx as f32,
        k.fy as f32,
        (k.cx + 0.5) as f32,
        (k.cy + 0.5) as f32,
    ]
}

/// Where the frustum's image is drawn: a quarter of the median valid depth (so the
/// picture sits in front of the points it shows), 0.25-2 m; 0.5 m without depth.
pub fn image_plane_distance_m(depth_m: &Plane<f32>) -> f32 {
    let mut valid: Vec<f32> = depth_m
        .data
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    if valid.is_empty() {
        return 0.5;
    }
    let mid = valid.len() / 2;
    let (_, median, _) = valid.select_nth_unstable_by(mid, f32::total_cmp);
    (*median * 0.25).clamp(0.25, 2.0)
}

fn check_size<T>(
    what: &str,
    plane_name: &str,
    plane: &Plane<T>,
    size: (usize, usize),
) -> Result<(), VizError> {
    plane.check_size(size).map_err(|(w, h)| VizError::Input {
        what: what.to_string(),
        detail: format!(
            "{plane_name} is {w}×{h} ({} values), expected {}×{}",
            plane.len(),
            size.0,
            size.1
        ),
    })
}

fn check_pair_sizes(pair: &PairView, size: (usize, usize)) -> Result<(), VizError> {
    let what = format!("pair {}", pair.pair_index);
    let r = pair.result;
    check_size(&what, "optical flow", pair.optical_flow, size)?;
    check_size(&what, "rigidity", &r.rigidity, size)?;
    check_size(&what, "ego-motion flow", &r.motion.ego_motion_flow, size)?;
    check_size(
        &what,
        "projected scene flow",
        &r.motion.projected_scene_flow,
        size,
    )?;
    check_size(&what, "scene flow", &r.motion.scene_flow_m, size)?;
    if let Some(f0) = pair.frame0 {
        check_size(&what, "frame t's colour", &f0.color, size)?;
        check_size(&what, "frame t's depth", &f0.depth_m, size)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_principal_point_moves_to_rerun_pixel_centres() {
        // rigidflow's cx = 319.5 is the centre of a 640-wide image (pixel centres at
        // integers); Rerun's pixel centres are at +0.5, so its centre is 320.
        let e = pinhole_matrix_entries(&Intrinsics::new(525.0, 520.0, 319.5, 239.5));
        assert_eq!(e, [525.0, 520.0, 320.0, 240.0]);
    }

    #[test]
    fn the_image_plane_sits_at_a_quarter_of_the_median_depth() {
        // Median of {0 (invalid), 2, 4, 8} valid = 4 m → 1 m; no depth → 0.5 m; far
        // scenes are clamped at 2 m.
        let d = Plane::from_vec(4, 1, vec![0.0, 2.0, 4.0, 8.0]).unwrap();
        assert_eq!(image_plane_distance_m(&d), 1.0);
        assert_eq!(image_plane_distance_m(&Plane::filled(2, 2, 0.0)), 0.5);
        assert_eq!(image_plane_distance_m(&Plane::filled(2, 2, 100.0)), 2.0);
    }

    #[test]
    fn the_partial_file_is_beside_the_recording() {
        // finish() renames PATH.partial to PATH, so the partial must be a sibling.
        assert_eq!(
            partial_path(Path::new("/a/b/out.rrd")),
            PathBuf::from("/a/b/out.rrd.partial")
        );
    }
}
