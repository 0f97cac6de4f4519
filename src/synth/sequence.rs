//! A synthetic sequence: the scene, camera trajectory and movers of one configuration,
//! rendered frame by frame with the ground truth of every consecutive pair.
//!
//! Building a sequence draws the room and the camera path from the seed, then draws
//! movers for the preset and keeps the first draw whose mean non-rigid fraction,
//! measured on a coarse render of sampled frames, falls inside the preset's bucket
//! (and whose movers keep clear of the camera), so every sequence honours its preset.

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::camera_path::CameraPath;
use super::config::{SynthConfig, SynthError, SynthPreset};
use super::depth_noise::noisy_depth;
use super::environment::{build_environment, Layout};
use super::ground_truth::{flow_and_occlusion, rigidity_mask, MOVING};
use super::populate::{populate, PresetParams};
use super::raycast::{FrameGeometry, NO_HIT};
use super::render::{render, RenderBuffers};
use super::scene::{Lighting, Scene, ROOM};
use super::sensor_colour::sensor_colour;
use super::shape::{Placement, ShapeKind};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{ColorImage, DepthImage, FlowField, Mask};

/// Stamp of frame 0: 2023-11-14T22:13:20Z, a fixed epoch so output is deterministic.
pub const EPOCH_NS: u64 = 1_700_000_000_000_000_000;

/// How many mover draws the calibration tries before it keeps the best one.
const MAX_ATTEMPTS: u64 = 48;
/// Frames the calibration renders at most.
const CALIBRATION_FRAMES: usize = 24;
/// Width of the calibration render, pixels.
const CALIBRATION_WIDTH: usize = 64;
/// Closest a mover may come to the camera centre, metres.
const MOVER_CLEARANCE_M: f64 = 0.35;

/// SplitMix64 of `a` and `b`: decorrelated sub-seeds.
pub(crate) fn mix_seed(a: u64, b: u64) -> u64 {
    let mut z = a ^ b
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(0x632b_e59b_d9b4_e019);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthFrame {
    /// Position in the sequence, from 0.
    pub index: usize,
    /// Stamp, nanoseconds: `EPOCH_NS + index / fps`.
    pub stamp_ns: u64,
    /// Colour, RGB8.
    pub color: ColorImage,
    /// Depth as the sensor reports it, metres, 0 = invalid: exact, or with the sensor
    /// model when `depth_noise` is on.
    pub depth_m: DepthImage,
    /// Exact depth, metres (0 only where nothing was hit, which the room prevents).
    pub depth_exact_m: DepthImage,
    /// 255 = static scene, 0 = on an object that moves between this frame and the next
    /// (for the last frame: the next, unrendered instant).
    pub rigidity: Mask,
    /// Pose of the optical frame in the world (world z up, metres).
    pub world_from_camera: Se3,
    /// Intrinsics of the rendered camera.
    pub intrinsics: Intrinsics,
}

impl SynthFrame {
    /// The frame as the decode stage delivers it (what `process` reads back from the
    /// log): colour, sensor depth, intrinsics, stamp and index.
    pub fn to_rgbd(&self) -> crate::frame::RgbdFrame {
        crate::frame::RgbdFrame {
            stamp_ns: self.stamp_ns,
            seq: self.index as u64,
            color: self.color.clone(),
            depth_m: self.depth_m.clone(),
            intrinsics: self.intrinsics,
        }
    }
}

/// Ground truth of the pair (t, t+1).
#[derive(Clone, Debug, PartialEq)]
pub struct SynthPairGt {
    /// Stamp of frame t, nanoseconds.
    pub stamp_ns: u64,
    /// Flow of frame t's pixels into frame t+1, pixels (NaN where a point goes behind
    /// the camera).
    pub optical_flow: FlowField,
    /// Flow of frame t+1's pixels back into frame t.
    pub optical_flow_backward: FlowField,
    /// Frame t: 255 where the point is not visible in frame t+1 (hidden, turned away,
    /// or outside `[0, w-1] × [0, h-1]`), 0 where it is.
    pub occlusion: Mask,
    /// Frame t+1: 255 where the point is not visible in frame t.
    pub occlusion_backward: Mask,
    /// Frame t's rigidity for this pair (255 static, 0 moving).
    pub rigidity: Mask,
    /// Frame t+1's rigidity for this pair (the same objects, seen in frame t+1).
    pub rigidity_backward: Mask,
    /// The paper's C1: frame-t camera coordinates → frame-(t+1) camera coordinates.
    pub cam1_from_cam0: Se3,
    /// True when the camera did not move in this pair (identity `cam1_from_cam0`).
    pub static_camera: bool,
}

/// A frame together with what the pair ground truth needs from its render.
#[derive(Clone, Debug)]
pub struct SynthView {
    /// The frame.
    pub frame: SynthFrame,
    origin: u64,
    geometry: FrameGeometry,
    buffers: RenderBuffers,
    placements: Vec<Placement>,
}

/// A frame and, unless it is the last, the ground truth of the pair it starts.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthStep {
    /// Frame t.
    pub frame: SynthFrame,
    /// Pair (t, t+1); `None` for the last frame.
    pub pair: Option<SynthPairGt>,
}

/// A deterministic synthetic RGB-D sequence with exact ground truth.
#[derive(Clone, Debug)]
pub struct SynthSequence {
    config: SynthConfig,
    /// Identifies the sequence a view was rendered by.
    origin: u64,
    scene: Scene,
    kinds: Vec<ShapeKind>,
    camera: CameraPath,
    camera_time_s: Vec<f64>,
    calibrated_non_rigid: f64,
}

/// Camera times: the camera pauses (identical pose) for a pair with probability
/// `fraction`, so `camera_time_s[t + 1] == camera_time_s[t]` exactly then.
fn camera_times(frames: usize, fps: f64, fraction: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, 0xca3e_7a11));
    let mut steps = 0u64;
    let mut out = Vec::with_capacity(frames + 1);
    out.push(0.0);
    for _ in 0..frames {
        if !rng.random_bool(fraction) {
            steps += 1;
        }
        out.push(steps as f64 / fps);
    }
    out
}

fn prim_moving(scene: &Scene, a: &[Placement], b: &[Placement]) -> Vec<bool> {
    let objects = scene.moving_objects(a, b);
    scene
        .primitives
        .iter()
        .map(|p| objects[p.object as usize])
        .collect()
}

/// Mean non-rigid fraction of a coarse render at sampled frames.
fn coarse_non_rigid(
    scene: &Scene,
    kinds: &[ShapeKind],
    camera: &CameraPath,
    times: &[f64],
    config: &SynthConfig,
) -> f64 {
    let w = CALIBRATION_WIDTH;
    let h = ((w * config.height) as f64 / config.width as f64)
        .round()
        .max(4.0) as usize;
    let k = config.intrinsics.scaled(
        w as f64 / config.width as f64,
        h as f64 / config.height as f64,
    );
    let n = config.frames.min(CALIBRATION_FRAMES);
    let mut total = 0.0;
    for j in 0..n {
        let t = if n > 1 {
            j * (config.frames - 1) / (n - 1)
        } else {
            0
        };
        let a = scene.placements_at(t as f64 / config.fps);
        let b = scene.placements_at((t + 1) as f64 / config.fps);
        let moving = prim_moving(scene, &a, &b);
        let pose = camera.world_from_camera(times[t]);
        let g = FrameGeometry::new(&a, kinds, ROOM, &pose, &k, w, h);
        let mut count = 0usize;
        g.for_each_pixel(|_, _, _, hit| {
            if hit.is_some_and(|hit| hit.prim != NO_HIT && moving[hit.prim as usize]) {
                count += 1;
            }
        });
        total += count as f64 / (w * h) as f64;
    }
    total / n as f64
}

/// Smallest distance between the camera centre and a moving primitive's surface bound
/// over the sequence (sampled at up to 400 frames).
fn mover_clearance(scene: &Scene, camera: &CameraPath, times: &[f64], config: &SynthConfig) -> f64 {
    let samples = config.frames.min(400);
    let mut closest = f64::INFINITY;
    for j in 0..samples {
        let t = if samples > 1 {
            j * (config.frames - 1) / (samples - 1)
        } else {
            0
        };
        let eye = camera.position(times[t]);
        let placements = scene.placements_at(t as f64 / config.fps);
        for o in scene.objects.iter().filter(|o| !o.is_static()) {
            for p in &placements[o.first..o.first + o.count] {
                let d = (p.translation - eye).norm() - p.half_extents.max();
                closest = closest.min(d);
            }
        }
    }
    closest
}

impl SynthSequence {
    /// Builds the scene, trajectory and movers of `config` (see the module comment).
    pub fn new(config: &SynthConfig) -> Result<Self, SynthError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(config.seed, 1));
        let mut scene = Scene::new(Lighting {
            ambient: 0.4,
            sun_dir: Vector3::z(),
            sun: 0.3,
            lamp_pos: Vector3::zeros(),
            lamp: 0.0,
            tint: [1.0; 3],
        });
        let mut near_rng = ChaCha8Rng::seed_from_u64(mix_seed(config.seed, 0x4ea7));
        let near = config.realism.near_structure.then_some(&mut near_rng);
        let layout: Layout = build_environment(&mut rng, &mut scene, near);
        let mut camera = CameraPath::random(&mut rng, &layout.camera_zone);
        if config.realism.handheld_turns {
            let mut turn_rng = ChaCha8Rng::seed_from_u64(mix_seed(config.seed, 0x7a4d));
            camera = camera.with_handheld_turns(&mut turn_rng);
        }
        let camera_time_s = camera_times(
            config.frames,
            config.fps,
            config.static_camera_fraction,
            config.seed,
        );
        let params = PresetParams::of(config.preset);
        let preset_key = match config.preset {
            SynthPreset::Low => 11,
            SynthPreset::Mid => 12,
            SynthPreset::High => 13,
        };
        let (lo, hi) = params.accept;
        let mut best: Option<(f64, Scene, f64)> = None;
        for attempt in 0..MAX_ATTEMPTS {
            let mut rng =
                ChaCha8Rng::seed_from_u64(mix_seed(mix_seed(config.seed, preset_key), attempt));
            let mut candidate = scene.clone();
            populate(&mut rng, &mut candidate, &layout, &params);
            let kinds: Vec<ShapeKind> = candidate.primitives.iter().map(|p| p.kind).collect();
            let clearance = mover_clearance(&candidate, &camera, &camera_time_s, config);
            let ratio = coarse_non_rigid(&candidate, &kinds, &camera, &camera_time_s, config);
            let miss = (lo - ratio).max(ratio - hi).max(0.0);
            let score = miss
                + if clearance < MOVER_CLEARANCE_M {
                    10.0
                } else {
                    0.0
                };
            if best.as_ref().is_none_or(|b| score < b.0) {
                let done = score == 0.0;
                best = Some((score, candidate, ratio));
                if done {
                    break;
                }
            }
        }
        // MAX_ATTEMPTS > 0, so the loop ran and stored a candidate.
        let (_, scene, calibrated_non_rigid) = best.unwrap_or((0.0, scene, 0.0));
        let kinds = scene.primitives.iter().map(|p| p.kind).collect();
        let origin = mix_seed(
            mix_seed(config.seed, preset_key),
            (config.width as u64) << 32 ^ config.height as u64 ^ (config.frames as u64) << 16,
        );
        Ok(Self {
            config: config.clone(),
            origin,
            scene,
            kinds,
            camera,
            camera_time_s,
            calibrated_non_rigid,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.config
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.config.frames
    }

    /// Always false: a sequence has at least one frame.
    pub fn is_empty(&self) -> bool {
        self.config.frames == 0
    }

    /// Number of primitives in the scene (room, furniture, movers).
    pub fn primitive_count(&self) -> usize {
        self.scene.primitives.len()
    }

    /// The mean non-rigid fraction the calibration measured on its coarse render.
    pub fn calibrated_non_rigid_ratio(&self) -> f64 {
        self.calibrated_non_rigid
    }

    fn check(&self, t: usize) -> Result<(), SynthError> {
        if t < self.config.frames {
            Ok(())
        } else {
            Err(SynthError::FrameOutOfRange {
                index: t,
                frames: self.config.frames,
            })
        }
    }

    /// Stamp of frame `t`, nanoseconds.
    pub fn stamp_ns(&self, t: usize) -> u64 {
        EPOCH_NS + (t as f64 * 1e9 / self.config.fps).round() as u64
    }

    /// Camera pose of frame `t` in the world.
    pub fn world_from_camera(&self, t: usize) -> Result<Se3, SynthError> {
        self.check(t)?;
        Ok(self.camera.world_from_camera(self.camera_time_s[t]))
    }

    /// True when the camera does not move between frames `t` and `t + 1`.
    pub fn is_static_camera_pair(&self, t: usize) -> bool {
        t < self.config.frames && self.camera_time_s[t] == self.camera_time_s[t + 1]
    }

    /// Renders frame `t` with what `pair_ground_truth` needs.
    pub fn render(&self, t: usize) -> Result<SynthView, SynthError> {
        self.check(t)?;
        Ok(self.render_unchecked(t))
    }

    fn render_unchecked(&self, t: usize) -> SynthView {
        let c = &self.config;
        let placements = self.scene.placements_at(t as f64 / c.fps);
        let next = self.scene.placements_at((t + 1) as f64 / c.fps);
        let moving = prim_moving(&self.scene, &placements, &next);
        let pose = self.camera.world_from_camera(self.camera_time_s[t]);
        let geometry = FrameGeometry::new(
            &placements,
            &self.kinds,
            ROOM,
            &pose,
            &c.intrinsics,
            c.width,
            c.height,
        );
        let (buffers, mut color) = render(&self.scene, &geometry, &pose, &c.intrinsics);
        if c.realism.sensor_colour {
            sensor_colour(&mut color, mix_seed(c.seed, 0xc010), t as f64 / c.fps);
        }
        let depth_exact_m = DepthImage {
            width: c.width,
            height: c.height,
            data: buffers.depth_m.iter().map(|&z| z as f32).collect(),
        };
        let depth_m = if c.depth_noise {
            let k = c.intrinsics;
            noisy_depth(
                &buffers.depth_m,
                &buffers.normal,
                c.width,
                c.height,
                k.fx,
                |x, y| [(x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0],
                mix_seed(mix_seed(c.seed, 0xde97), t as u64),
            )
        } else {
            depth_exact_m.clone()
        };
        let rigidity = rigidity_mask(&buffers, c.width, c.height, &moving);
        SynthView {
            frame: SynthFrame {
                index: t,
                stamp_ns: self.stamp_ns(t),
                color,
                depth_m,
                depth_exact_m,
                rigidity,
                world_from_camera: pose,
                intrinsics: c.intrinsics,
            },
            origin: self.origin,
            geometry,
            buffers,
            placements,
        }
    }

    /// Renders frame `t`.
    pub fn frame(&self, t: usize) -> Result<SynthFrame, SynthError> {
        Ok(self.render(t)?.frame)
    }

    /// Ground truth of the pair of consecutive views `v0` (frame t) and `v1` (t+1),
    /// both rendered by this sequence.
    pub fn pair_ground_truth(
        &self,
        v0: &SynthView,
        v1: &SynthView,
    ) -> Result<SynthPairGt, SynthError> {
        if v1.frame.index != v0.frame.index + 1
            || v1.frame.index >= self.config.frames
            || v0.origin != self.origin
            || v1.origin != self.origin
        {
            return Err(SynthError::NotAPair {
                first: v0.frame.index,
                second: v1.frame.index,
            });
        }
        Ok(self.pair_unchecked(v0, v1))
    }

    fn pair_unchecked(&self, v0: &SynthView, v1: &SynthView) -> SynthPairGt {
        let k = &self.config.intrinsics;
        let (optical_flow, occlusion) =
            flow_and_occlusion(k, &v0.geometry, &v0.buffers, &v1.geometry, &v1.buffers);
        let (optical_flow_backward, occlusion_backward) =
            flow_and_occlusion(k, &v1.geometry, &v1.buffers, &v0.geometry, &v0.buffers);
        let moving = prim_moving(&self.scene, &v0.placements, &v1.placements);
        let rigidity_backward =
            rigidity_mask(&v1.buffers, self.config.width, self.config.height, &moving);
        let t = v0.frame.index;
        let static_camera = self.is_static_camera_pair(t);
        let cam1_from_cam0 = if static_camera {
            Se3::identity()
        } else {
            v1.frame.world_from_camera.inverse() * v0.frame.world_from_camera
        };
        SynthPairGt {
            stamp_ns: v0.frame.stamp_ns,
            optical_flow,
            optical_flow_backward,
            occlusion,
            occlusion_backward,
            rigidity: v0.frame.rigidity.clone(),
            rigidity_backward,
            cam1_from_cam0,
            static_camera,
        }
    }

    /// Every frame in order, each rendered once, with the ground truth of the pair it
    /// starts.
    pub fn iter(&self) -> SynthFrames<'_> {
        SynthFrames {
            sequence: self,
            next: 0,
            pending: None,
        }
    }
}

/// Iterator over a sequence's frames and pairs (see [`SynthSequence::iter`]).
#[derive(Debug)]
pub struct SynthFrames<'a> {
    sequence: &'a SynthSequence,
    next: usize,
    pending: Option<SynthView>,
}

impl Iterator for SynthFrames<'_> {
    type Item = SynthStep;

    fn next(&mut self) -> Option<SynthStep> {
        let s = self.sequence;
        let t = self.next;
        if t >= s.config.frames {
            return None;
        }
        self.next += 1;
        let current = match self.pending.take() {
            Some(v) => v,
            None => s.render_unchecked(t),
        };
        let pair = if t + 1 < s.config.frames {
            let following = s.render_unchecked(t + 1);
            let gt = s.pair_unchecked(&current, &following);
            self.pending = Some(following);
            Some(gt)
        } else {
            None
        };
        Some(SynthStep {
            frame: current.frame,
            pair,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.sequence.config.frames - self.next;
        (left, Some(left))
    }
}

impl ExactSizeIterator for SynthFrames<'_> {}

/// Fraction of a rigidity mask's pixels that are non-rigid (value 0).
pub fn non_rigid_ratio(rigidity: &Mask) -> f64 {
    if rigidity.is_empty() {
        return 0.0;
    }
    rigidity.data.iter().filter(|&&v| v == MOVING).count() as f64 / rigidity.len() as f64
}

/// Fraction of frame t's pixels whose occlusion value equals the exact visibility
/// found by casting the frame-(t+1) ray through the flow's end point for every pixel.
#[cfg(test)]
pub(crate) fn exact_visibility_agreement(
    v0: &SynthView,
    v1: &SynthView,
    flow: &FlowField,
    occlusion: &Mask,
) -> f64 {
    let (w, h) = (flow.width, flow.height);
    let mut agree = 0usize;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let prim = v0.buffers.prim[i];
            let [du, dv] = flow.data[i];
            let (u, v) = (x as f64 + f64::from(du), y as f64 + f64::from(dv));
            let exact_visible = prim != NO_HIT
                && du.is_finite()
                && (0.0..=(w - 1) as f64).contains(&u)
                && (0.0..=(h - 1) as f64).contains(&v)
                && {
                    let s = &v0.geometry.prims[prim as usize];
                    let d = &v1.geometry.prims[prim as usize];
                    let p = v0.geometry.ray(x as f64, y as f64) * v0.buffers.depth_m[i];
                    let q = d.cam_from_canon * (s.canon_from_cam * (p - s.center)) + d.center;
                    v1.geometry.cast(u, v).is_some_and(|hit| {
                        hit.prim == prim && (hit.t - q.z).abs() <= 1e-6 * q.z + 1e-9
                    })
                };
            if exact_visible == (occlusion.data[i] == 0) {
                agree += 1;
            }
        }
    }
    agree as f64 / (w * h) as f64
}
