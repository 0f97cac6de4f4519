//! Rigidity-Transform Network (RTN), Lv et al. ECCV 2018, section 4.1 and figure 4.
//!
//! A fully convolutional encoder-decoder over two RGB-D frames encoded as
//! `[(u−cx)/fx, (v−cy)/fy, 1/d, r, g, b]` each (12 channels): six conv + batch-norm +
//! ReLU layers, spatial average pooling to a pose (translation and Euler angles
//! α β γ with R = Rx·Ry·Rz, [`euler`]) and five 4×4 stride-2 transposed convolutions
//! with a two-class rigidity head at every scale, no skip connections. Layer details
//! follow the authors' released model (NVlabs/learningrigidity, `models/RigidityNet.py`);
//! a channel-width multiplier shrinks it for CPU use ([`RtnConfig`]).
//!
//! - [`encode`]: the input encoding and resizing to the network size;
//! - [`network`]: the layers, seeded He initialisation and the forward pass;
//! - [`model`]: the inference API (both directions, masks at input resolution) and
//!   safetensors I/O;
//! - [`device`]: the candle device choice;
//! - [`train`]: everything that learns weights, apart from inference and the only part
//!   that uses the scene generator: the paper's losses and Adam training on in-memory
//!   synthetic pairs, with its optimiser ([`train::adam`]), data augmentation
//!   ([`train::augment`]), resumable checkpoints ([`train::checkpoint`]), periodic
//!   validation ([`train::validate`]) and the fine-tuning on unlabelled real pairs with
//!   targets from the geometry ([`train::adapt`]).

pub mod device;
pub mod encode;
pub mod engine;
pub mod euler;
pub mod model;
pub mod network;
pub mod train;

pub use device::DeviceSpec;
pub use encode::{encode_input, EncodedPair};
pub use euler::{euler_from_rotation, pose_from_vector, rotation_from_euler, vector_from_pose};
pub use model::{RtnModel, RtnOutput};
pub use network::Rtn;

use thiserror::Error;

/// Network shape: the width multiplier (1.0 = the paper's 32…1024 channels) and the
/// size every input is resized to (both multiples of 32, the encoder's total stride).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RtnConfig {
    /// Multiplies every layer's channel count (1.0 = the paper).
    pub width_multiplier: f32,
    /// Network input width, pixels (multiple of 32).
    pub input_width: usize,
    /// Network input height, pixels (multiple of 32).
    pub input_height: usize,
}

impl Default for RtnConfig {
    /// The shipped model's shape (see models/README.md): quarter width, 128×96.
    fn default() -> Self {
        Self {
            width_multiplier: 0.25,
            input_width: 128,
            input_height: 96,
        }
    }
}

/// The encoder's total stride; network inputs are padded to a multiple of it.
pub const STRIDE: usize = 32;
/// Number of rigidity scales (full resolution, 1/2, 1/4, 1/8, 1/16).
pub const SCALES: usize = 5;
/// Label of the rigid (static) class in the two-class rigidity logits.
pub const RIGID_CLASS: usize = 1;

impl RtnConfig {
    /// Checks the multiplier (in (0, 4]) and that the input size is a positive
    /// multiple of 32.
    pub fn validate(&self) -> Result<(), RtnError> {
        if !(self.width_multiplier > 0.0 && self.width_multiplier <= 4.0) {
            return Err(RtnError::InvalidConfig(format!(
                "width multiplier {} outside (0, 4]",
                self.width_multiplier
            )));
        }
        for (name, side) in [("width", self.input_width), ("height", self.input_height)] {
            if side == 0 || side % STRIDE != 0 || side > 8192 {
                return Err(RtnError::InvalidConfig(format!(
                    "input {name} {side} is not a positive multiple of {STRIDE} (≤ 8192)"
                )));
            }
        }
        Ok(())
    }

    /// Channel count of a layer whose paper width is `base` (at least 1).
    pub fn channels(&self, base: usize) -> usize {
        ((base as f32 * self.width_multiplier).round() as usize).max(1)
    }
}

/// Everything that can go wrong building, running, training, saving or loading the RTN.
#[derive(Debug, Error)]
pub enum RtnError {
    /// A configuration value is out of range.
    #[error("invalid RTN configuration: {0}")]
    InvalidConfig(String),
    /// Input images are empty, of mismatched sizes or have invalid intrinsics.
    #[error("invalid RTN input: {0}")]
    InvalidInput(String),
    /// A model file misses a tensor or has one of the wrong shape.
    #[error("invalid RTN model file: {0}")]
    InvalidModel(String),
    /// A tensor operation failed (candle).
    #[error("tensor error: {0}")]
    Tensor(#[from] candle_core::Error),
    /// Generating synthetic training data failed (a `synth::SynthError`, kept as the
    /// source; made by `train`, so inference does not depend on the generator).
    #[error("synthetic data: {0}")]
    Synth(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Training diverged (a non-finite loss).
    #[error("training diverged at step {0} (non-finite loss)")]
    Diverged(usize),
    /// The requested device does not exist or this build cannot use it.
    #[error("device unavailable: {0}")]
    DeviceUnavailable(String),
    /// A checkpoint could not be written, read or does not fit the run.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint file or folder.
        path: std::path::PathBuf,
        /// What went wrong.
        reason: String,
    },
}
