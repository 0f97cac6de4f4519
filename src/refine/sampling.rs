//! Correspondence sampling for the refinement (paper section 4.2, with the details of the
//! authors' released implementation): a stride-4 grid at least 8 px from the border,
//! rigid and flow-consistent pixels only, a flow target inside frame t+1 that is rigid
//! there too, valid depth within 0.01-500 m, and at most 12 000 points, the closest to
//! the camera when there are more.

use nalgebra::{Point2, Point3};

use super::masks::CleanedMasks;
use super::problem::{RefineConfig, RefineInput};
use crate::flow::consistency::occlusion_mask;
use crate::frame::Mask;
use crate::motion::sample_depth_m;

/// One flow correspondence of a frame-t pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    /// The frame-t point `π⁻¹(u₀, z₀)`, frame-t camera coordinates, metres.
    pub p0: Point3<f64>,
    /// The flow target `u₀ + δu^of` in frame t+1, pixels.
    pub u1: Point2<f64>,
    /// The frame-(t+1) point `π⁻¹(u₁, z₁)` in frame-(t+1) coordinates, when asked for.
    pub p1: Option<Point3<f64>>,
}

/// The sampled correspondences and the occlusion map they were filtered with.
#[derive(Clone, Debug)]
pub struct Samples {
    /// At most `max_points` correspondences, ordered by increasing frame-t depth
    /// (ties in raster order).
    pub correspondences: Vec<Correspondence>,
    /// How many passed every test before the cap.
    pub candidates: usize,
    /// Forward-backward consistency of frame t (255 = occluded / inconsistent).
    pub occlusion: Mask,
}

fn depth_in_range(cfg: &RefineConfig, depth_m: f64) -> bool {
    depth_m >= cfg.min_depth_m && depth_m <= cfg.max_depth_m
}

/// Samples the correspondences of a pair. With `need_depth1`, only those whose flow target
/// has a valid frame-(t+1) depth in range are kept, with `p1` set (the 3D-3D
/// correspondences RANSAC needs). Sizes must have been checked by the caller.
pub fn sample_correspondences(
    cfg: &RefineConfig,
    input: &RefineInput<'_>,
    need_depth1: bool,
) -> Samples {
    let (w, h) = (input.depth0_m.width, input.depth0_m.height);
    let k = &input.intrinsics;
    let occlusion = match input.occlusion {
        Some(m) => m.clone(),
        None => occlusion_mask(
            input.forward_flow,
            input.backward_flow,
            cfg.consistency_threshold_px,
        ),
    };
    let masks = CleanedMasks::new(
        input.rigidity0,
        input.rigidity1,
        &occlusion,
        cfg.rigidity_dilation_px,
        cfg.consistency_erosion_px,
    );

    let mut found = Vec::new();
    let stride = cfg.stride.max(1);
    let rows = (cfg.border_px..h.saturating_sub(cfg.border_px)).step_by(stride);
    for y in rows {
        for x in (cfg.border_px..w.saturating_sub(cfg.border_px)).step_by(stride) {
            let i = y * w + x;
            if !masks.rigid0(x, y) || !masks.consistent(x, y) {
                continue;
            }
            let z0 = input.depth0_m.data[i] as f64;
            if !(z0.is_finite() && depth_in_range(cfg, z0)) {
                continue;
            }
            let [du, dv] = input.forward_flow.data[i];
            let (u1, v1) = (x as f64 + du as f64, y as f64 + dv as f64);
            if !(u1 >= 0.0 && v1 >= 0.0 && u1 <= (w - 1) as f64 && v1 <= (h - 1) as f64) {
                continue;
            }
            // The target pixel (nearest) must be rigid in frame t+1 as well.
            if !masks.rigid1(u1.round() as usize, v1.round() as usize) {
                continue;
            }
            let p1 = if need_depth1 {
                let Some(depth1) = input.depth1_m else {
                    continue;
                };
                match sample_depth_m(depth1, u1, v1) {
                    Some(z1) if depth_in_range(cfg, z1) => Some(k.unproject(u1, v1, z1)),
                    _ => continue,
                }
            } else {
                None
            };
            found.push(Correspondence {
                p0: k.unproject(x as f64, y as f64, z0),
                u1: Point2::new(u1, v1),
                p1,
            });
        }
    }
    let candidates = found.len();
    // By depth, equal depths in raster order (the order found), so the cap is
    // deterministic: sorting small (depth, index) keys moves less than the records.
    let mut order: Vec<(f64, usize)> = found.iter().map(|c| c.p0.z).zip(0..).collect();
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let found: Vec<Correspondence> = order
        .iter()
        .take(cfg.max_points)
        .map(|&(_, i)| found[i])
        .collect();
    Samples {
        correspondences: found,
        candidates,
        occlusion,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::frame::{DepthImage, FlowField};

    fn input<'a>(depth: &'a DepthImage, fwd: &'a FlowField, bwd: &'a FlowField) -> RefineInput<'a> {
        RefineInput::new(Intrinsics::new(50.0, 50.0, 19.5, 19.5), depth, fwd, bwd)
    }

    #[test]
    fn grid_starts_at_the_border_and_steps_by_the_stride() {
        // Proves the grid: rows/cols 8, 12, ..., < size - 8, every one kept on a valid,
        // consistent, static scene (40 px: 8, 12, ..., 28 → 6 × 6 points).
        let depth = DepthImage::filled(40, 40, 2.0);
        let fwd = FlowField::filled(40, 40, [0.0, 0.0]);
        let s = sample_correspondences(&RefineConfig::default(), &input(&depth, &fwd, &fwd), false);
        assert_eq!(s.candidates, 36);
        let k = Intrinsics::new(50.0, 50.0, 19.5, 19.5);
        assert_eq!(s.correspondences[0].p0, k.unproject(8.0, 8.0, 2.0));
        assert_eq!(s.correspondences[35].u1, Point2::new(28.0, 28.0));
    }

    #[test]
    fn cap_keeps_the_closest_points_in_raster_order_for_ties() {
        // Proves the 'closest to the camera' selection and its deterministic tie order.
        let mut depth = DepthImage::filled(40, 40, 3.0);
        *depth.at_mut(28, 28) = 1.0;
        *depth.at_mut(12, 8) = 2.0;
        let fwd = FlowField::filled(40, 40, [0.0, 0.0]);
        let cfg = RefineConfig {
            max_points: 3,
            ..RefineConfig::default()
        };
        let s = sample_correspondences(&cfg, &input(&depth, &fwd, &fwd), false);
        assert_eq!(s.candidates, 36);
        let u: Vec<(f64, f64)> = s.correspondences.iter().map(|c| (c.u1.x, c.u1.y)).collect();
        assert_eq!(u, vec![(28.0, 28.0), (12.0, 8.0), (8.0, 8.0)]);
    }

    #[test]
    fn invalid_depth_moving_pixels_and_leaving_flow_are_dropped() {
        // Proves each per-pixel rejection: depth outside 0.01-500 m, a moving pixel
        // (and its dilated neighbourhood), a flow target outside frame t+1.
        let mut depth = DepthImage::filled(40, 40, 2.0);
        *depth.at_mut(8, 8) = 0.0;
        *depth.at_mut(12, 8) = 600.0;
        let mut fwd = FlowField::filled(40, 40, [0.0, 0.0]);
        *fwd.at_mut(16, 8) = [-30.0, 0.0];
        let bwd = fwd.clone();
        let mut rigidity = Mask::filled(40, 40, 255);
        *rigidity.at_mut(21, 20) = 0; // dilated by 5 → removes (20, 20)
        let mut inp = input(&depth, &fwd, &bwd);
        inp.rigidity0 = Some(&rigidity);
        let cfg = RefineConfig {
            consistency_erosion_px: 1,
            ..RefineConfig::default()
        };
        let s = sample_correspondences(&cfg, &inp, false);
        assert_eq!(s.candidates, 36 - 4);
        assert!(s
            .correspondences
            .iter()
            .all(|c| c.u1 != Point2::new(20.0, 20.0)));
    }
}
