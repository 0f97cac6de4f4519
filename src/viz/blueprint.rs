//! The default layout sent with every recording (Rerun's blueprint API), so a recording
//! looks right when opened: the 3D world (trajectory, frustum with the colour image,
//! point cloud coloured by rigidity, scene-flow arrows; the other images of the pinhole,
//! the depth above all, are left out of it: see [`paths::HIDDEN_IN_3D`]) on the left; on the right a grid of the 2D images (colour,
//! depth, rigidity, optical flow, ego-motion flow, projected scene flow) above tabs of
//! time series (pose statistics, rigid ratio and residual, per-stage milliseconds).
//! Views that have no data (e.g. colour in `view` without `--input`) simply stay empty.
//! The 3D view's eye starts behind and above the first camera ([`send_default_blueprint`]).

use re_sdk_types::blueprint::archetypes::{EyeControls3D, ViewBlueprint};

use super::paths;
use super::rr::blueprint::components::{PlayState, ViewClass};
use super::rr::blueprint::BlueprintActivation;
use super::rr::blueprint::{
    Blueprint, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TimePanel,
    TimeSeriesView, Vertical,
};
use super::rr::external::re_log_types::BlueprintActivationCommand;
use super::rr::log::{Chunk, LogMsg};
use super::rr::{RecordingStream, RecordingStreamBuilder, RecordingStreamResult};

/// Where the 3D view's eye starts, metres in the world (frame 0's camera: x right, y down,
/// z forward): 1.6 m above and 3.2 m behind the first camera, looking at a point 2 m
/// ahead of it (the middle of a room's depth), the way up the camera's own. The frustum
/// stands in the foreground and the scene it looks at fills the view. Rerun's own eye
/// looks at the middle of everything from a corner, which leaves the camera at the edge.
const EYE_POSITION_M: [f32; 3] = [0.0, -1.6, -3.2];
/// The point the eye looks at (and orbits), metres in the world.
const EYE_LOOK_TARGET_M: [f32; 3] = [0.0, 0.0, 2.0];
/// The eye's up: the camera's (its y axis points down).
const EYE_UP: [f32; 3] = [0.0, -1.0, 0.0];

/// The title of each image view, in [`paths::PAIR_IMAGES`] order.
pub const IMAGE_VIEW_NAMES: [&str; 6] = [
    "colour",
    "depth (m)",
    "rigidity",
    "optical flow",
    "ego-motion flow",
    "projected scene flow",
];

/// The default blueprint of a rigidflow recording.
pub fn default_blueprint() -> Blueprint {
    let images: Vec<ContainerLike> = paths::PAIR_IMAGES
        .iter()
        .zip(IMAGE_VIEW_NAMES)
        .map(|(path, name)| Spatial2DView::new(name).with_origin(*path).into())
        .collect();
    let series = Tabs::new([
        TimeSeriesView::new("pose")
            .with_origin(paths::STATS)
            .with_contents([
                format!("+ {}", paths::stat("inliers")),
                format!("+ {}", paths::stat("points_used")),
            ])
            .into(),
        TimeSeriesView::new("rigidity & residual")
            .with_origin(paths::STATS)
            .with_contents([
                format!("+ {}", paths::stat("rigid_ratio")),
                format!("+ {}", paths::stat("residual_px")),
            ])
            .into(),
        TimeSeriesView::new("stage ms")
            .with_origin(paths::STATS_MS)
            .into(),
        TimeSeriesView::new("all stats")
            .with_origin(paths::STATS)
            .into(),
    ]);
    let right = Vertical::new([Grid::new(images).with_grid_columns(3).into(), series.into()])
        .with_row_shares([2.0, 1.0]);
    let root = Horizontal::new([
        Spatial3DView::new("world")
            .with_origin(paths::WORLD)
            .with_contents(world_contents())
            .into(),
        right.into(),
    ])
    .with_column_shares([1.0, 1.4]);
    // Paused: a recording opens on its first pair instead of following to the last (the
    // time panel has no "current time" in Rerun 0.36's blueprint, only the play state).
    Blueprint::new(root).with_auto_views(false).with_time_panel(
        TimePanel::new()
            .with_timeline(paths::FRAME_TIMELINE)
            .with_play_state(PlayState::Paused),
    )
}

/// Sends [`default_blueprint`] to `rec`, with the 3D view's eye of [`EYE_POSITION_M`].
///
/// The SDK's blueprint builder cannot set a view's eye from Rust (its view properties are
/// crate-private), so the blueprint is built in memory, the 3D view found by its class,
/// and its `EyeControls3D` property logged to the same blueprint store before it is sent.
/// Should the view not be found (another SDK), the blueprint goes without the eye.
pub fn send_default_blueprint(
    rec: &RecordingStream,
    app_id: &'static str,
) -> RecordingStreamResult<()> {
    let (scratch, storage) = RecordingStreamBuilder::new(app_id).memory()?;
    default_blueprint().send(&scratch, BlueprintActivation::default())?;
    let mut blueprint = Vec::new();
    let mut activation = None;
    for msg in storage.take() {
        match msg {
            LogMsg::BlueprintActivationCommand(cmd) => activation = Some(cmd),
            msg if msg.store_id().is_blueprint() => blueprint.push(msg),
            _ => {}
        }
    }
    let Some(activation) = activation else {
        return Ok(());
    };
    if let Some(view) = view_of_class(&blueprint, "3D") {
        blueprint.extend(eye_messages(app_id, &activation, &view)?);
    }
    rec.send_blueprint(blueprint, activation);
    Ok(())
}

/// The blueprint path (`view/UUID`) of the first view of `class` among `msgs`.
fn view_of_class(msgs: &[LogMsg], class: &str) -> Option<String> {
    let field = ViewBlueprint::descriptor_class_identifier().component;
    msgs.iter().find_map(|msg| {
        let LogMsg::ArrowMsg(_, arrow) = msg else {
            return None;
        };
        let chunk = Chunk::from_arrow_msg(arrow).ok()?;
        let found = chunk
            .iter_component::<ViewClass>(field)
            .any(|row| row.iter().any(|c| c.0.as_str() == class));
        found.then(|| chunk.entity_path().to_string())
    })
}

/// The messages that set the eye of the view at `view` in the blueprint `activation`
/// names (the same store: its application and recording id, at blueprint time 0).
fn eye_messages(
    app_id: &'static str,
    activation: &BlueprintActivationCommand,
    view: &str,
) -> RecordingStreamResult<Vec<LogMsg>> {
    let (eye, storage) = RecordingStreamBuilder::new(app_id)
        .recording_id(activation.blueprint_id.recording_id().clone())
        .blueprint()
        .memory()?;
    eye.set_time_sequence("blueprint", 0);
    eye.log(
        format!("{}/EyeControls3D", view.trim_start_matches('/')),
        &EyeControls3D::new()
            .with_position(EYE_POSITION_M)
            .with_look_target(EYE_LOOK_TARGET_M)
            .with_eye_up(EYE_UP),
    )?;
    Ok(storage
        .take()
        .into_iter()
        .filter(|msg| matches!(msg, LogMsg::ArrowMsg(..)))
        .collect())
}

/// The query of the 3D view: everything under `world` except [`paths::HIDDEN_IN_3D`].
pub fn world_contents() -> Vec<String> {
    std::iter::once("+ $origin/**".to_string())
        .chain(paths::HIDDEN_IN_3D.iter().map(|p| format!("- {p}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_3d_view_leaves_out_every_image_but_the_colour() {
        // The depth image would be back-projected into a cloud coloured by depth that
        // buries the rigidity classes; the other images would cover the colour image in
        // the frustum. The colour must stay.
        let q = world_contents();
        assert_eq!(q[0], "+ $origin/**");
        for p in paths::PAIR_IMAGES {
            let excluded = q.contains(&format!("- {p}"));
            assert_eq!(excluded, p != paths::COLOR, "{p}");
        }
    }
}
