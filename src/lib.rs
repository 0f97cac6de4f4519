//! rigidflow: per-pixel rigidity, camera motion, ego-motion flow, projected scene flow
//! and 3D scene flow from RGB-D logs, after Lv et al., "Learning Rigidity in Dynamic
//! Scenes with a Moving Camera for 3D Motion Field Estimation" (ECCV 2018).

pub mod camera;
pub mod eval;
// The flow module is being written beside this change; only its consistency check is
// wired until it lands.
pub mod flow {
    //! Optical flow (DESIGN.md "flow" stage).
    pub mod color_wheel;
    pub mod consistency;
}
pub mod cli;
pub mod commands;
pub mod frame;
pub mod import;
pub mod log;
pub mod motion;
pub mod pipeline;
pub mod refine;
pub mod synth;
