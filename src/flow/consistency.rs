//! Forward-backward flow consistency (paper section 4.2; the occlusion test of the
//! authors' released refinement): a pixel of frame t is consistent when following its
//! forward flow into frame t+1 and the backward flow found there brings it back to
//! within `threshold_px` of where it started.

use rayon::prelude::*;

use crate::frame::{FlowField, Mask, Plane};

/// The threshold the reference refinement uses, pixels.
pub const DEFAULT_THRESHOLD_PX: f32 = 0.75;

/// Value of an occluded / inconsistent pixel in the mask [`occlusion_mask`] returns.
pub const OCCLUDED: u8 = 255;

/// Bilinear sample of a flow field at a sub-pixel position; `None` outside the image.
#[inline]
pub fn sample_flow_bilinear(flow: &FlowField, x: f32, y: f32) -> Option<[f32; 2]> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (w, h) = (flow.width, flow.height);
    if x > (w - 1) as f32 || y > (h - 1) as f32 {
        return None;
    }
    // x, y ≥ 0 here, so truncation is floor (and needs no libm call).
    let x0 = (x as usize).min(w.saturating_sub(2));
    let y0 = (y as usize).min(h.saturating_sub(2));
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let f00 = flow.at(x0, y0);
    let f10 = flow.at(x1, y0);
    let f01 = flow.at(x0, y1);
    let f11 = flow.at(x1, y1);
    let mut out = [0.0f32; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let top = f00[c] * (1.0 - ax) + f10[c] * ax;
        let bottom = f01[c] * (1.0 - ax) + f11[c] * ax;
        *o = top * (1.0 - ay) + bottom * ay;
    }
    Some(out)
}

/// Occlusion map of frame t from forward flow (t → t+1) and backward flow (t+1 → t):
/// [`OCCLUDED`] where the round trip misses by more than `threshold_px`, where the
/// forward flow leaves the image, or where either flow is not finite; 0 elsewhere.
pub fn occlusion_mask(forward: &FlowField, backward: &FlowField, threshold_px: f32) -> Mask {
    occlusion_from_round_trip(&round_trip_error_px(forward, backward), threshold_px)
}

/// [`occlusion_mask`] from the round trips [`round_trip_error_px`] measured: for a
/// caller that needs both (the pose stage: its refinements' occlusion and the flow's own
/// error).
pub fn occlusion_from_round_trip(round_trip: &Plane<f32>, threshold_px: f32) -> Mask {
    let data = round_trip
        .data
        .iter()
        .map(|&e| if e <= threshold_px { 0 } else { OCCLUDED })
        .collect();
    Mask {
        width: round_trip.width,
        height: round_trip.height,
        data,
    }
}

/// The forward-backward round-trip error of every pixel of frame t, px; NaN where the
/// forward flow is not finite, leaves the image, or lands where the backward flow is
/// not finite.
pub fn round_trip_error_px(forward: &FlowField, backward: &FlowField) -> Plane<f32> {
    let mut out = Plane::filled(forward.width, forward.height, f32::NAN);
    let width = forward.width.max(1);
    out.data
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let [du, dv] = *forward.at(x, y);
                if !(du.is_finite() && dv.is_finite()) {
                    continue;
                }
                if let Some([bu, bv]) = sample_flow_bilinear(backward, x as f32 + du, y as f32 + dv)
                {
                    let (ex, ey) = (du + bu, dv + bv);
                    *o = (ex * ex + ey * ey).sqrt();
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_translation_and_its_inverse_are_consistent_inside_the_overlap() {
        let fwd = FlowField::filled(20, 10, [3.0, 1.0]);
        let bwd = FlowField::filled(20, 10, [-3.0, -1.0]);
        let occ = occlusion_mask(&fwd, &bwd, DEFAULT_THRESHOLD_PX);
        assert_eq!(*occ.at(0, 0), 0);
        assert_eq!(*occ.at(16, 8), 0);
        // Pixels whose flow leaves the image have no correspondence.
        assert_eq!(*occ.at(17, 0), OCCLUDED);
        assert_eq!(*occ.at(0, 9), OCCLUDED);
    }

    #[test]
    fn a_round_trip_error_above_the_threshold_is_occluded() {
        let fwd = FlowField::filled(8, 8, [1.0, 0.0]);
        let bwd = FlowField::filled(8, 8, [-1.0, 0.8]);
        let occ = occlusion_mask(&fwd, &bwd, 0.75);
        assert!(occ.data.iter().all(|&m| m == OCCLUDED));
        let bwd_ok = FlowField::filled(8, 8, [-1.0, 0.7]);
        assert_eq!(*occlusion_mask(&fwd, &bwd_ok, 0.75).at(2, 2), 0);
    }

    #[test]
    fn bilinear_sampling_interpolates_and_rejects_outside() {
        let mut f = FlowField::filled(2, 2, [0.0, 0.0]);
        *f.at_mut(1, 0) = [2.0, 0.0];
        *f.at_mut(1, 1) = [2.0, 4.0];
        let s = sample_flow_bilinear(&f, 0.5, 0.5).unwrap();
        assert!((s[0] - 1.0).abs() < 1e-6 && (s[1] - 1.0).abs() < 1e-6);
        assert!(sample_flow_bilinear(&f, -0.1, 0.0).is_none());
        assert!(sample_flow_bilinear(&f, 1.01, 0.0).is_none());
        assert!(sample_flow_bilinear(&f, f32::NAN, 0.0).is_none());
    }
}
