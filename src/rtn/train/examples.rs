//! The training examples: one synthetic pair encoded at the network size with its
//! targets ([`Example`]), and which pair each index of a run draws ([`example_base`]).

use super::augment;
use super::config::TrainConfig;
use crate::camera::Se3;
use crate::frame::Mask;
use crate::rtn::encode::{encode_frame, EncodedFrame};
use crate::rtn::euler::vector_from_pose;
use crate::rtn::RtnError;
use crate::synth::{training_pair, SynthConfig, SynthPreset};

/// One encoded training example (both frames, both directions' targets).
#[derive(Clone)]
pub(crate) struct Example {
    pub(crate) frame0: EncodedFrame,
    pub(crate) frame1: EncodedFrame,
    /// Ground-truth camera motion of the pair.
    pub(crate) cam1_from_cam0: Se3,
    /// `[t, Θ]` of cam1_from_cam0 and of its inverse.
    pub(crate) pose_forward: [f64; 6],
    pub(crate) pose_backward: [f64; 6],
    /// Rigid (1) / moving (0) / no target ([`IGNORE_LABEL`]) labels at the network size
    /// for frame t and t+1.
    pub(crate) labels0: Vec<u8>,
    pub(crate) labels1: Vec<u8>,
}

/// A label that sets no target: the pixel adds nothing to the rigidity loss (real
/// pairs' pixels the geometry cannot decide, see [`super::adapt`]).
pub(crate) const IGNORE_LABEL: u8 = 2;

/// Labels (1 rigid) of a 255-rigid mask at `w × h` by nearest sampling.
fn labels_at(mask: &Mask, w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let sy = ((y * mask.height) / h).min(mask.height - 1);
        for x in 0..w {
            let sx = ((x * mask.width) / w).min(mask.width - 1);
            out.push(u8::from(*mask.at(sx, sy) >= 128));
        }
    }
    out
}

/// The synthetic configuration of example `index` (preset, depth noise and frame
/// interval cycled in that order) before `training_pair` derives its seed.
pub(crate) fn example_base(cfg: &TrainConfig, index: usize) -> SynthConfig {
    let (w, h) = (cfg.rtn.input_width, cfg.rtn.input_height);
    let presets = cfg.presets.len().max(1);
    let preset = cfg
        .presets
        .get(index % presets)
        .copied()
        .unwrap_or(SynthPreset::High);
    let mut base = SynthConfig::new(preset, cfg.seed, 2).with_size(w, h);
    base.static_camera_fraction = cfg.static_camera_fraction;
    base.depth_noise = cfg.mix_depth_noise && (index / presets) % 2 == 1;
    let interval = augment::interval_of(&cfg.frame_intervals, index, 2 * presets);
    base.fps = augment::keyframe_fps(base.fps, interval);
    let realism = (cfg.realism_probability, cfg.realism_traits);
    base.realism = augment::realism_of(cfg.seed, index, realism, interval);
    base
}

pub(crate) fn make_example(cfg: &TrainConfig, index: usize) -> Result<Example, RtnError> {
    let (w, h) = (cfg.rtn.input_width, cfg.rtn.input_height);
    let pair = training_pair(&example_base(cfg, index), index)?;
    let k = pair.frame0.intrinsics;
    Ok(Example {
        frame0: encode_frame(&pair.frame0.color, &pair.frame0.depth_m, &k, w, h)?,
        frame1: encode_frame(&pair.frame1.color, &pair.frame1.depth_m, &k, w, h)?,
        cam1_from_cam0: pair.gt.cam1_from_cam0,
        pose_forward: vector_from_pose(&pair.gt.cam1_from_cam0),
        pose_backward: vector_from_pose(&pair.gt.cam1_from_cam0.inverse()),
        labels0: labels_at(&pair.gt.rigidity, w, h),
        labels1: labels_at(&pair.gt.rigidity_backward, w, h),
    })
}
