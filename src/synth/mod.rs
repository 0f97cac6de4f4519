//! Synthetic dynamic RGB-D scenes with exact ground truth: the generator behind
//! `rigidflow synth`, standing in for the paper's REFRESH data set (Lv et al.,
//! ECCV 2018, section 5 and appendix D: static rooms, a moving camera, independently
//! moving humans; colour, depth, optical flow, rigidity and camera poses).
//!
//! A room with furniture and clutter (procedural textures of several families,
//! Lambertian lighting), a camera on a smooth hand-held, robot or pan-tilt trajectory,
//! and movers for the chosen preset (articulated figures walking or acting, flying,
//! spinning, sliding and deforming objects) are ray cast per pixel on the CPU. Each
//! pixel knows the primitive and the exact surface point it shows, so the ground truth
//! is exact: flow of a static pixel is the reprojection of its depth through C1, flow
//! of a moving pixel follows its object, occlusion is an exact visibility test.
//!
//! ```
//! use rigidflow::synth::{SynthConfig, SynthPreset, SynthSequence};
//!
//! let config = SynthConfig::new(SynthPreset::Mid, 7, 2).with_size(80, 60);
//! let sequence = SynthSequence::new(&config)?;
//! for step in sequence.iter() {
//!     // step.frame: colour, depth, rigidity, pose; step.pair: flows, occlusion, C1.
//!     assert_eq!(step.pair.is_some(), step.frame.index == 0);
//! }
//! # Ok::<(), rigidflow::synth::SynthError>(())
//! ```
//!
//! Same configuration ⇒ bit-identical output; the training-set mode
//! ([`training_pairs`]) generates independent pairs in parallel, deterministic per index.

mod camera_path;
mod config;
mod depth_noise;
mod environment;
mod ground_truth;
mod movers;
mod populate;
mod preview;
mod raycast;
mod render;
mod scene;
mod sensor_colour;
mod sequence;
mod shape;
mod texture;
mod training;

#[cfg(test)]
mod tests;

pub use config::{Realism, SynthConfig, SynthError, SynthPreset, MAX_FRAMES, MAX_SIDE, MIN_SIDE};
pub use preview::{contact_sheet, FlowToColor};
pub use sequence::{
    non_rigid_ratio, SynthFrame, SynthFrames, SynthPairGt, SynthSequence, SynthStep, SynthView,
    EPOCH_NS,
};
pub use training::{training_pair, training_pair_config, training_pairs, SynthTrainingPair};
