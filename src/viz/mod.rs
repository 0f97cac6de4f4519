//! Rerun logging (ARCHITECTURE.md "Inspection: Rerun recordings", issue 8): every stage's
//! result of a frame pair on a timeline, as an `.rrd` file, streamed to a running viewer
//! over gRPC, or to a viewer spawned for the purpose.
//!
//! The entity tree follows Rerun's conventions for RGB-D cameras:
//!
//! | entity | archetype | content |
//! | --- | --- | --- |
//! | `world/camera` | `Transform3D` | `world_from_cam(t)`: the camera motions C1 of the paper (eq. 1) composed, world = frame 0's camera |
//! | `world/trajectory` | `LineStrips3D` | every camera position so far, one strip |
//! | `world/camera/image` | `Pinhole` | the intrinsics (at the logged image size), RDF |
//! | `world/camera/image/color` | `Image` / `EncodedImage` | frame t's colour |
//! | `world/camera/image/depth` | `DepthImage` | frame t's depth, metres (meter 1.0, 0 = invalid) |
//! | `world/camera/image/rigidity` | `SegmentationImage` | class 1 "moving", 2 "rigid" |
//! | `world/camera/image/{optical_flow,ego_flow,projected_scene_flow}` | `Image` | Middlebury colour wheel, one scale per pair (eqs. 4-5) |
//! | `world/points` | `Points3D` | frame t's pixels back-projected into the world, classed by rigidity |
//! | `world/scene_flow` | `Arrows3D` | the 3D scene flow (eq. 3) of moving points where it is known, in the world |
//! | `stats/*` | `Scalars` | inliers, rigid ratio, residual, points used |
//! | `stats/ms/*` | `Scalars` | per pair: `flow`, `rigidity`, `pose_compose` (the stages' times, carried by the pair), `write`, `pair_interval` (the sink's), `rrd` (the recording's own) |
//!
//! The default 3D view leaves out the images under the pinhole other than the colour
//! (`paths::HIDDEN_IN_3D`): Rerun back-projects a `DepthImage` under a pinhole into a
//! cloud coloured by depth, which buried the rigidity-coloured points.
//!
//! Two timelines: `frame` (the pair index, or the frame index for `synth`) and `log_time`
//! (frame t's header stamp, as a timestamp; the same name and value as Rerun's MCAP loader
//! gives the MCAP's log time, so a recording and the output MCAP line up). Rerun's own
//! wall-clock `log_time` is switched off so it cannot clash. Wall-clock timings go only
//! here (`stats/ms/*`), never into the deterministic MCAP output.

pub mod background;
pub mod blueprint;
pub mod cloud;
pub mod images;
pub mod paths;
pub mod recorder;
mod rr;
pub mod trajectory;

use std::path::PathBuf;

pub use background::BackgroundRecorder;
pub use recorder::{GroundTruthView, PairRecord, PairView, Recorder};
pub use trajectory::CameraTrajectory;

/// The gRPC address of a viewer started with plain `rerun` on this machine (Rerun's default
/// port 9876), used by `--connect` without a value.
pub const DEFAULT_CONNECT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The Rerun crate version the recordings are written with; a viewer (or `rerun-sdk`) of
/// the same version reads them.
pub const RERUN_VERSION: &str = "0.36.3";

/// Where a recording goes and how it is logged: at most one sink (the flags `--rrd`,
/// `--connect`, `--spawn` of `process`, `live`, `synth`, `eval` and `view`, `cli::VizArgs`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VizOptions {
    /// Write a Rerun recording (.rrd), as `PATH.partial` renamed when complete.
    pub rrd: Option<PathBuf>,
    /// Stream to a running Rerun viewer at this gRPC URL.
    pub connect: Option<String>,
    /// Start a Rerun viewer and stream to it.
    pub spawn: bool,
    /// Log images at 1/N of their size (each side).
    pub scale: u32,
    /// Log the colour image and the flow pictures as JPEG of this quality (1-100).
    pub jpeg_quality: Option<u8>,
    /// Back-project every N-th pixel (each side) into `world/points`.
    pub points_stride: u32,
}

impl Default for VizOptions {
    /// No recording; full-size images, raw RGB, every fourth pixel in the cloud.
    fn default() -> Self {
        Self {
            rrd: None,
            connect: None,
            spawn: false,
            scale: 1,
            jpeg_quality: None,
            points_stride: 4,
        }
    }
}

impl VizOptions {
    /// True when a sink is chosen.
    pub fn wants_recording(&self) -> bool {
        self.rrd.is_some() || self.connect.is_some() || self.spawn
    }
}

/// Everything that can go wrong with a recording; each says which sink, entity or input.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The sink could not be opened (file not creatable, bad URL, no viewer to spawn).
    #[error("Rerun output {sink}: {detail}")]
    Sink {
        /// The sink, as the user named it (`--rrd PATH`, `--connect URL`, `--spawn`).
        sink: String,
        /// What went wrong.
        detail: String,
    },
    /// An entity could not be serialised or logged.
    #[error("Rerun entity {entity}: {detail}")]
    Log {
        /// The entity path.
        entity: String,
        /// What the SDK said.
        detail: String,
    },
    /// The data handed to the recorder is inconsistent (planes of different sizes, ...).
    #[error("Rerun logging, {what}: {detail}")]
    Input {
        /// Which pair or frame.
        what: String,
        /// What is wrong.
        detail: String,
    },
    /// The recording could not be completed (flush failed, rename failed).
    #[error("Rerun output {sink}: could not complete the recording: {detail}")]
    Finish {
        /// The sink.
        sink: String,
        /// What went wrong.
        detail: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_connect_url_is_the_sdks() {
        // `--connect` without a value must reach a viewer started with plain `rerun`.
        assert_eq!(DEFAULT_CONNECT_URL, rr::DEFAULT_CONNECT_URL);
    }
}
