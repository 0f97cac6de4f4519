//! rigidflow: per-pixel rigidity, camera motion, ego-motion flow, projected scene flow
//! and 3D scene flow from RGB-D logs, after Lv et al., "Learning Rigidity in Dynamic
//! Scenes with a Moving Camera for 3D Motion Field Estimation" (ECCV 2018).

#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod allocator;
pub mod app;
pub mod camera;
pub mod cli;
pub mod commands;
pub mod eval;
pub mod flow;
pub mod frame;
#[cfg(feature = "fuzzing")]
pub mod fuzzing;
pub mod import;
pub mod log;
pub mod motion;
pub mod outputs;
pub mod pipeline;
pub mod refine;
pub mod rtn;
pub mod synth;
pub mod viz;
