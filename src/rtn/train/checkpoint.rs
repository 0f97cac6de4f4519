//! Resumable training checkpoints: everything a run needs to continue bit for bit —
//! the weights with the batch-norm running statistics, Adam's moments and step count,
//! the learning-rate schedule, the batch-order random stream's position and the rest of
//! the current epoch's permutation, and the [`TrainConfig`].
//!
//! A checkpoint after step N is two files in the checkpoint folder:
//! `step-00000N.safetensors` (tensors `net.<name>`, `adam.m.<name>`, `adam.v.<name>`)
//! and `step-00000N.json` (the rest). Each is written to `<name>.partial` and renamed,
//! the JSON last, so a checkpoint exists exactly when its JSON does, and a crash
//! mid-write leaves the previous checkpoints intact.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::adam::AdamState;
use super::config::{LrSchedule, TrainConfig};
use crate::rtn::{RtnConfig, RtnError};
use crate::synth::SynthPreset;

/// Identifies the JSON of a checkpoint.
const FORMAT: &str = "rigidflow-rtn-checkpoint";
/// Version of the checkpoint layout.
const VERSION: u32 = 1;

/// The complete state of a training run after `step` steps.
#[derive(Clone, Debug)]
pub struct TrainState {
    /// The run's configuration.
    pub config: TrainConfig,
    /// Steps done.
    pub step: usize,
    /// Every network tensor (parameters and running statistics) by name.
    pub network: BTreeMap<String, Tensor>,
    /// The optimiser's moments and step count.
    pub adam: AdamState,
    /// The learning-rate schedule in force.
    pub schedule: LrSchedule,
    /// Position (in 32-bit words) of the batch-order ChaCha stream.
    pub order_rng_word_pos: u128,
    /// Examples of the current epoch not yet used (popped from the back).
    pub order_remaining: Vec<usize>,
    /// Exponential moving average of the loss (for progress display).
    pub ema_loss: Option<f32>,
}

#[derive(Serialize, Deserialize)]
struct ConfigRecord {
    width_multiplier: f32,
    input_width: usize,
    input_height: usize,
    steps: usize,
    batch: usize,
    lr: f64,
    seed: u64,
    pairs: usize,
    presets: Vec<String>,
    static_camera_fraction: f64,
    mix_depth_noise: bool,
    pose_weight: f64,
    rotation_weight: f64,
    backward_probability: f64,
    frame_intervals: Vec<usize>,
    identical_view_fraction: f64,
    /// Absent in checkpoints written before the trait existed (they trained without).
    #[serde(default)]
    realism_probability: f64,
    /// Near structure, hand-held turns, sensor colour (absent before: all three).
    #[serde(default = "all_traits")]
    realism_traits: [bool; 3],
}

fn all_traits() -> [bool; 3] {
    [true; 3]
}

#[derive(Serialize, Deserialize)]
struct ScheduleRecord {
    peak_lr: f64,
    start_step: usize,
    start_fraction: f64,
    total_steps: usize,
}

#[derive(Serialize, Deserialize)]
struct Meta {
    format: String,
    version: u32,
    step: usize,
    tensors: String,
    config: ConfigRecord,
    schedule: ScheduleRecord,
    adam_step: usize,
    /// u128 as a decimal string (JSON numbers are doubles for many readers).
    order_rng_word_pos: String,
    order_remaining: Vec<usize>,
    ema_loss: Option<f32>,
}

fn record_of(c: &TrainConfig) -> ConfigRecord {
    ConfigRecord {
        width_multiplier: c.rtn.width_multiplier,
        input_width: c.rtn.input_width,
        input_height: c.rtn.input_height,
        steps: c.steps,
        batch: c.batch,
        lr: c.lr,
        seed: c.seed,
        pairs: c.pairs,
        presets: c.presets.iter().map(|p| p.name().to_string()).collect(),
        static_camera_fraction: c.static_camera_fraction,
        mix_depth_noise: c.mix_depth_noise,
        pose_weight: c.pose_weight,
        rotation_weight: c.rotation_weight,
        backward_probability: c.backward_probability,
        frame_intervals: c.frame_intervals.clone(),
        identical_view_fraction: c.identical_view_fraction,
        realism_probability: c.realism_probability,
        realism_traits: [
            c.realism_traits.near_structure,
            c.realism_traits.handheld_turns,
            c.realism_traits.sensor_colour,
        ],
    }
}

fn config_of(r: ConfigRecord, path: &Path) -> Result<TrainConfig, RtnError> {
    let presets = r
        .presets
        .iter()
        .map(|p| p.parse::<SynthPreset>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(path, e.to_string()))?;
    Ok(TrainConfig {
        rtn: RtnConfig {
            width_multiplier: r.width_multiplier,
            input_width: r.input_width,
            input_height: r.input_height,
        },
        steps: r.steps,
        batch: r.batch,
        lr: r.lr,
        seed: r.seed,
        pairs: r.pairs,
        presets,
        static_camera_fraction: r.static_camera_fraction,
        mix_depth_noise: r.mix_depth_noise,
        pose_weight: r.pose_weight,
        rotation_weight: r.rotation_weight,
        backward_probability: r.backward_probability,
        frame_intervals: r.frame_intervals,
        identical_view_fraction: r.identical_view_fraction,
        realism_probability: r.realism_probability,
        realism_traits: crate::synth::Realism {
            near_structure: r.realism_traits[0],
            handheld_turns: r.realism_traits[1],
            sensor_colour: r.realism_traits[2],
        },
    })
}

fn bad(path: &Path, reason: impl Into<String>) -> RtnError {
    RtnError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// File stem of the checkpoint after `step` steps.
fn stem(step: usize) -> String {
    format!("step-{step:06}")
}

/// Writes `bytes` to `path` through `path.partial` and a rename.
fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), RtnError>,
) -> Result<(), RtnError> {
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    write(&partial)?;
    std::fs::rename(&partial, path).map_err(|e| bad(path, format!("renaming: {e}")))
}

/// Writes the checkpoint of `state` into `dir` (created if missing) and returns the
/// path of its `.safetensors` file (what `--resume` takes).
pub fn save_checkpoint(dir: &Path, state: &TrainState) -> Result<PathBuf, RtnError> {
    std::fs::create_dir_all(dir).map_err(|e| bad(dir, format!("creating: {e}")))?;
    let name = stem(state.step);
    let tensor_path = dir.join(format!("{name}.safetensors"));
    let json_path = dir.join(format!("{name}.json"));
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for (n, t) in &state.network {
        tensors.insert(format!("net.{n}"), t.to_device(&Device::Cpu)?);
    }
    for (n, (m, v)) in &state.adam.moments {
        tensors.insert(format!("adam.m.{n}"), m.to_device(&Device::Cpu)?);
        tensors.insert(format!("adam.v.{n}"), v.to_device(&Device::Cpu)?);
    }
    write_atomically(&tensor_path, |p| {
        candle_core::safetensors::save(&tensors, p).map_err(|e| bad(p, e.to_string()))
    })?;
    let s = &state.schedule;
    let meta = Meta {
        format: FORMAT.into(),
        version: VERSION,
        step: state.step,
        tensors: format!("{name}.safetensors"),
        config: record_of(&state.config),
        schedule: ScheduleRecord {
            peak_lr: s.peak_lr,
            start_step: s.start_step,
            start_fraction: s.start_fraction,
            total_steps: s.total_steps,
        },
        adam_step: state.adam.step_t,
        order_rng_word_pos: state.order_rng_word_pos.to_string(),
        order_remaining: state.order_remaining.clone(),
        ema_loss: state.ema_loss,
    };
    let text = serde_json::to_string_pretty(&meta).map_err(|e| bad(&json_path, e.to_string()))?;
    write_atomically(&json_path, |p| {
        std::fs::write(p, text).map_err(|e| bad(p, format!("writing: {e}")))
    })?;
    Ok(tensor_path)
}

/// The complete checkpoints in `dir` (those with a JSON), by step.
pub fn checkpoints_in(dir: &Path) -> Result<Vec<(usize, PathBuf)>, RtnError> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| bad(dir, format!("listing: {e}")))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(step) = name
            .strip_prefix("step-")
            .and_then(|r| r.strip_suffix(".json"))
            .and_then(|n| n.parse::<usize>().ok())
        else {
            continue;
        };
        out.push((step, entry.path()));
    }
    out.sort();
    Ok(out)
}

/// Deletes all but the newest `keep` checkpoints of `dir` (0 keeps all).
pub fn prune_checkpoints(dir: &Path, keep: usize) -> Result<(), RtnError> {
    if keep == 0 {
        return Ok(());
    }
    let all = checkpoints_in(dir)?;
    for (step, json) in all.iter().take(all.len().saturating_sub(keep)) {
        // The JSON first: without it the checkpoint no longer counts as complete.
        std::fs::remove_file(json).map_err(|e| bad(json, format!("deleting: {e}")))?;
        let tensors = dir.join(format!("{}.safetensors", stem(*step)));
        std::fs::remove_file(&tensors).map_err(|e| bad(&tensors, format!("deleting: {e}")))?;
    }
    Ok(())
}

/// Reads a checkpoint: its `.safetensors` or `.json` file, or a checkpoint folder (the
/// newest complete checkpoint in it).
pub fn load_checkpoint(path: &Path) -> Result<TrainState, RtnError> {
    let json_path = if path.is_dir() {
        checkpoints_in(path)?
            .pop()
            .map(|(_, p)| p)
            .ok_or_else(|| bad(path, "no complete checkpoint (step-N.json) in this folder"))?
    } else {
        path.with_extension("json")
    };
    let text = std::fs::read_to_string(&json_path)
        .map_err(|e| bad(&json_path, format!("reading: {e}")))?;
    let meta: Meta = serde_json::from_str(&text).map_err(|e| bad(&json_path, e.to_string()))?;
    if meta.format != FORMAT || meta.version != VERSION {
        return Err(bad(
            &json_path,
            format!("not a version-{VERSION} {FORMAT} file"),
        ));
    }
    let dir = json_path.parent().unwrap_or(Path::new("."));
    let tensor_path = dir.join(&meta.tensors);
    let tensors = candle_core::safetensors::load(&tensor_path, &Device::Cpu)
        .map_err(|e| bad(&tensor_path, e.to_string()))?;
    let mut network = BTreeMap::new();
    let mut first = BTreeMap::new();
    let mut second = BTreeMap::new();
    for (name, t) in tensors {
        if let Some(n) = name.strip_prefix("net.") {
            network.insert(n.to_string(), t);
        } else if let Some(n) = name.strip_prefix("adam.m.") {
            first.insert(n.to_string(), t);
        } else if let Some(n) = name.strip_prefix("adam.v.") {
            second.insert(n.to_string(), t);
        }
    }
    let mut moments = BTreeMap::new();
    for (n, m) in first {
        let v = second
            .remove(&n)
            .ok_or_else(|| bad(&tensor_path, format!("adam.v.{n} missing")))?;
        moments.insert(n, (m, v));
    }
    let order_rng_word_pos = meta
        .order_rng_word_pos
        .parse::<u128>()
        .map_err(|e| bad(&json_path, format!("order_rng_word_pos: {e}")))?;
    let s = meta.schedule;
    Ok(TrainState {
        config: config_of(meta.config, &json_path)?,
        step: meta.step,
        network,
        adam: AdamState {
            step_t: meta.adam_step,
            moments,
        },
        schedule: LrSchedule {
            peak_lr: s.peak_lr,
            start_step: s.start_step,
            start_fraction: s.start_fraction,
            total_steps: s.total_steps,
        },
        order_rng_word_pos,
        order_remaining: meta.order_remaining,
        ema_loss: meta.ema_loss,
    })
}
