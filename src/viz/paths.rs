//! Entity paths and timeline names of rigidflow's Rerun recordings (the tree in
//! `viz/mod.rs`), in one place so the recorder, the blueprint, the tests and
//! `scripts/read_rrd.py` agree.

/// Root of the 3D scene: frame 0's camera coordinates (x right, y down, z forward).
pub const WORLD: &str = "world";
/// The camera: `Transform3D` world_from_cam(t).
pub const CAMERA: &str = "world/camera";
/// The camera's positions so far: `LineStrips3D` (one strip).
pub const TRAJECTORY: &str = "world/trajectory";
/// The image plane: `Pinhole`.
pub const IMAGE: &str = "world/camera/image";
/// Frame t's colour.
pub const COLOR: &str = "world/camera/image/color";
/// Frame t's depth, metres.
pub const DEPTH: &str = "world/camera/image/depth";
/// Rigidity of frame t (segmentation: [`crate::viz::images::MOVING_CLASS`],
/// [`crate::viz::images::RIGID_CLASS`]).
pub const RIGIDITY: &str = "world/camera/image/rigidity";
/// Forward optical flow of frame t, colour-coded.
pub const OPTICAL_FLOW: &str = "world/camera/image/optical_flow";
/// Ego-motion flow (eq. 4), colour-coded.
pub const EGO_FLOW: &str = "world/camera/image/ego_flow";
/// Projected scene flow (eq. 5), colour-coded.
pub const PROJECTED_SCENE_FLOW: &str = "world/camera/image/projected_scene_flow";
/// Ground-truth occlusion of frame t (synth only; segmentation, 1 = occluded).
pub const OCCLUSION: &str = "world/camera/image/occlusion";
/// Frame t's back-projected points, in the world.
pub const POINTS: &str = "world/points";
/// 3D scene flow (eq. 3) of moving points, in the world.
pub const SCENE_FLOW: &str = "world/scene_flow";
/// Root of the scalar time series.
pub const STATS: &str = "stats";
/// Per-stage wall-clock milliseconds: `stats/ms/<stage>`.
pub const STATS_MS: &str = "stats/ms";

/// The images under the pinhole that the 3D view leaves out, so that its frustum shows
/// the colour image and nothing hides the rigidity-coloured points: a `DepthImage` under
/// a pinhole is drawn in 3D as a cloud coloured by depth, and every image under it would
/// be stacked in the image plane. Each still has its 2D view.
pub const HIDDEN_IN_3D: [&str; 6] = [
    DEPTH,
    RIGIDITY,
    OPTICAL_FLOW,
    EGO_FLOW,
    PROJECTED_SCENE_FLOW,
    OCCLUSION,
];

/// The per-pair image entities, in blueprint order.
pub const PAIR_IMAGES: [&str; 6] = [
    COLOR,
    DEPTH,
    RIGIDITY,
    OPTICAL_FLOW,
    EGO_FLOW,
    PROJECTED_SCENE_FLOW,
];

/// Sequence timeline: the pair index (`process`, `view`, `eval`) or frame index (`synth`).
pub const FRAME_TIMELINE: &str = "frame";
/// Timestamp timeline: frame t's header stamp (the MCAP log time of its messages).
pub const LOG_TIME_TIMELINE: &str = "log_time";

/// The scalar entity `stats/<name>`.
pub fn stat(name: &str) -> String {
    format!("{STATS}/{}", name.trim_start_matches('/'))
}

/// The scalar entity `stats/ms/<stage>` of a stage's wall-clock time.
pub fn stage_ms(stage: &str) -> String {
    format!("{STATS_MS}/{}", sanitize(stage))
}

/// A stage name as one entity-path part: ASCII letters, digits and `_`, anything else `_`.
fn sanitize(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "_".to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_names_become_one_path_part() {
        // A stage name with separators or spaces must not create nested entities.
        assert_eq!(stage_ms("flow"), "stats/ms/flow");
        assert_eq!(stage_ms("pose+compose"), "stats/ms/pose_compose");
        assert_eq!(stage_ms("a/b c"), "stats/ms/a_b_c");
        assert_eq!(stage_ms(""), "stats/ms/_");
        assert_eq!(stat("eval/flow_epe_px"), "stats/eval/flow_epe_px");
    }

    #[test]
    fn every_image_is_under_the_pinhole() {
        // Images sit in 3D only when they are descendants of the Pinhole entity.
        for p in PAIR_IMAGES.iter().chain([&OCCLUSION]) {
            assert!(p.starts_with(&format!("{IMAGE}/")), "{p}");
        }
        assert!(IMAGE.starts_with(&format!("{CAMERA}/")));
    }
}
