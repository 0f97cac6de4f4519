//! The default layout sent with every recording (Rerun's blueprint API), so a recording
//! looks right when opened: the 3D world (trajectory, frustum with the images, point
//! cloud, scene-flow arrows) on the left; on the right a grid of the 2D images (colour,
//! depth, rigidity, optical flow, ego-motion flow, projected scene flow) above tabs of
//! time series (pose statistics, rigid ratio and residual, per-stage milliseconds).
//! Views that have no data (e.g. colour in `view` without `--input`) simply stay empty.

use rerun::blueprint::{
    Blueprint, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TimePanel,
    TimeSeriesView, Vertical,
};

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
        Spatial3DView::new("world").with_origin(paths::WORLD).into(),
        right.into(),
    ])
    .with_column_shares([1.0, 1.4]);
    Blueprint::new(root)
        .with_auto_views(false)
        .with_time_panel(TimePanel::new().with_timeline(paths::FRAME_TIMELINE))
}
