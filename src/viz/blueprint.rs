//! The default layout sent with every recording (Rerun's blueprint API), so a recording
//! looks right when opened: the 3D world (trajectory, frustum with the colour image,
//! point cloud coloured by rigidity, scene-flow arrows; the other images of the pinhole,
//! the depth above all, are left out of it: see [`paths::HIDDEN_IN_3D`]) on the left; on the right a grid of the 2D images (colour,
//! depth, rigidity, optical flow, ego-motion flow, projected scene flow) above tabs of
//! time series (pose statistics, rigid ratio and residual, per-stage milliseconds).
//! Views that have no data (e.g. colour in `view` without `--input`) simply stay empty.

use rerun::blueprint::{
    Blueprint, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TimePanel,
    TimeSeriesView, Vertical,
};

use rerun::blueprint::components::PlayState;

use super::paths;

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
