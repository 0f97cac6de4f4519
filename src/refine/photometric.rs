//! Whether a camera motion explains the images themselves, not only the optical flow
//! (the calibrated decision of section 4.2 on real sensors, judged on the pixels).
//!
//! The flow is a proxy for what the images show. Where it is wrong, consistently
//! forward and backward, a static surface looks moving to every flow-based test: on
//! Redwood a grained metal door post, whose vertical texture let patch matching carry the
//! wall's flow onto it, misses its true ego-motion flow by 5 px. Yet warping frame t+1 by
//! the camera motion lines the post up about as well as the flow does. A mover is the
//! opposite: the camera motion's warp misaligns its outline and texture.
//!
//! "About as well" is measured against what a misalignment would cost on that texture.
//! For each pixel, [`warp_evidence`] gives the squared luma differences of frame t+1
//! warped by the optical flow and by the ego-motion flow, and the error the displacement
//! `d` between the two would cause if it were real: `|∇I|² |d|² / 2` on average over its
//! directions, at most twice the texture's local variance (a misalignment larger than
//! the texture's grain costs no more than that). Summed over a moving region
//! ([`crate::refine::explained::calibrated_rigidity`]), the motion explains the region
//! when its warp's extra error is a small share of that cost (0.07 on the post; 0.3-3.9
//! on the people, the door and the robot of the real dynamic pairs; 0.6 on a slow
//! synthetic mover, whose small displacement costs little), and the cost is well above
//! the noise (a flat region says nothing either way).
//!
//! Pure functions of planes.

use rayon::prelude::*;

use crate::frame::{ColorImage, FlowField, Plane};

/// BT.601 luma of one pixel, grey levels.
#[inline]
fn luma(p: [u8; 3]) -> f32 {
    0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
}

/// The luma of a colour image, grey levels.
fn luma_plane(image: &ColorImage) -> Plane<f32> {
    Plane {
        width: image.width,
        height: image.height,
        data: image.data.par_iter().map(|&p| luma(p)).collect(),
    }
}

/// Bilinear sample of `plane` at `(x, y)`; `None` outside it or not finite.
fn bilinear(plane: &Plane<f32>, x: f32, y: f32) -> Option<f32> {
    let (w, h) = (plane.width, plane.height);
    if w == 0 || h == 0 || !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize| plane.data[yy * w + xx];
    let top = at(x0, y0) + (at(x1, y0) - at(x0, y0)) * fx;
    let bottom = at(x0, y1) + (at(x1, y1) - at(x0, y1)) * fx;
    Some(top + (bottom - top) * fy)
}

/// The evidence is gathered on every `SAMPLE_STEP`-th pixel of every `SAMPLE_STEP`-th
/// row: a region's sums are as telling on a quarter of its pixels, for a quarter of the
/// work.
const SAMPLE_STEP: usize = 2;
/// The noise is read off every `NOISE_STEP`-th pixel of every `NOISE_STEP`-th row.
const NOISE_STEP: usize = 4;

/// What the images say of a camera motion on the pixels asked for
/// ([`warp_evidence`]).
#[derive(Clone, Debug)]
pub struct WarpEvidence {
    /// Per pixel of frame t: `[e_flow, e_ego, p]`, the squared luma differences
    /// `(I₁(x + F(x)) − I₀(x))²` under the optical flow and under the ego-motion flow,
    /// and `p = min(|∇I₀|² |F − ego|² / 2, 2 var)`, the error the displacement between
    /// the two would cause on average over its directions if it were real (at most twice
    /// the texture's variance `var` over 9 × 9: no misalignment larger than the texture's
    /// grain costs more), grey levels². Only on every other pixel of every other row;
    /// NaN elsewhere, where not asked for, and where either target is unknown or outside
    /// frame t+1.
    pub errors: Vec<[f32; 3]>,
    /// The pair's brightness-constancy noise σ², grey levels²: the robust spread of the
    /// flow's warp error over the usable pixels (every fourth of every fourth row).
    pub noise_grey2: f32,
}

/// Smallest noise σ, grey levels (8-bit quantisation).
const MIN_NOISE_GREY: f32 = 0.5;

/// Half the side of the window of the texture's local variance, px.
const VARIANCE_HALF_WINDOW: usize = 4;

/// The variance of `plane` over the `(2 half + 1)²` window at `(x, y)` (clipped at the
/// border), from every other pixel of every other row of it.
fn local_variance(plane: &Plane<f32>, x: usize, y: usize, half: usize) -> f32 {
    let (w, h) = (plane.width, plane.height);
    let (mut sum, mut sum2, mut n) = (0.0f32, 0.0f32, 0.0f32);
    for yy in (y.saturating_sub(half)..(y + half + 1).min(h)).step_by(2) {
        for xx in (x.saturating_sub(half)..(x + half + 1).min(w)).step_by(2) {
            let v = plane.data[yy * w + xx];
            sum += v;
            sum2 += v * v;
            n += 1.0;
        }
    }
    let mean = sum / n;
    (sum2 / n - mean * mean).max(0.0)
}

/// The warp errors of frame t's pixels for which `wanted(i)`, and the pair's noise from
/// the pixels for which `usable(i)` (see [`WarpEvidence`]).
pub fn warp_evidence(
    color0: &ColorImage,
    color1: &ColorImage,
    optical_flow: &FlowField,
    ego_motion_flow: &FlowField,
    wanted: impl Fn(usize) -> bool + Sync,
    usable: impl Fn(usize) -> bool + Sync,
) -> WarpEvidence {
    let (w, h) = (color0.width, color0.height);
    let luma0 = luma_plane(color0);
    let luma1 = luma_plane(color1);
    let here = |x: usize, y: usize| luma0.data[y * w + x];
    let warped_error = |x: usize, y: usize, d: &[f32; 2]| -> Option<f32> {
        let a = bilinear(&luma1, x as f32 + d[0], y as f32 + d[1])?;
        let v = a - here(x, y);
        Some(v * v)
    };
    let mut errors = vec![[f32::NAN; 3]; w * h];
    errors
        .par_chunks_mut(w.max(1))
        .enumerate()
        .filter(|(y, _)| y % SAMPLE_STEP == 0)
        .for_each(|(y, row)| {
            for x in (0..w).step_by(SAMPLE_STEP) {
                let i = y * w + x;
                if !wanted(i) {
                    continue;
                }
                let (Some(f), Some(e)) = (optical_flow.data.get(i), ego_motion_flow.data.get(i))
                else {
                    continue;
                };
                let (Some(by_flow), Some(by_motion)) =
                    (warped_error(x, y, f), warped_error(x, y, e))
                else {
                    continue;
                };
                let gx = 0.5 * (here((x + 1).min(w - 1), y) - here(x.saturating_sub(1), y));
                let gy = 0.5 * (here(x, (y + 1).min(h - 1)) - here(x, y.saturating_sub(1)));
                let (dx, dy) = (f[0] - e[0], f[1] - e[1]);
                // A misalignment larger than the texture's grain costs at most twice
                // the texture's (local) variance.
                let cost = (0.5 * (gx * gx + gy * gy) * (dx * dx + dy * dy))
                    .min(2.0 * local_variance(&luma0, x, y, VARIANCE_HALF_WINDOW));
                row[x] = [by_flow, by_motion, cost];
            }
        });
    let mut spread: Vec<f32> = (0..h)
        .into_par_iter()
        .step_by(NOISE_STEP)
        .flat_map_iter(|y| {
            let (usable, warped_error) = (&usable, &warped_error);
            (0..w)
                .step_by(NOISE_STEP)
                .filter(move |&x| usable(y * w + x))
                .filter_map(move |x| {
                    let f = optical_flow.data.get(y * w + x)?;
                    warped_error(x, y, f).map(f32::sqrt)
                })
        })
        .collect();
    let noise = if spread.is_empty() {
        MIN_NOISE_GREY
    } else {
        let mid = spread.len() / 2;
        let (_, m, _) = spread.select_nth_unstable_by(mid, f32::total_cmp);
        (1.4826 * *m).max(MIN_NOISE_GREY)
    };
    WarpEvidence {
        errors,
        noise_grey2: noise * noise,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    /// Proves the errors measure alignment: a ramp shifted by 2 px is matched exactly by
    /// a flow of 2 px and missed by 10 grey levels a pixel by a zero flow, whose 2 px
    /// across a gradient of 5 grey levels a pixel would cost 50 on average over the
    /// directions; pixels not wanted, or sent outside the image, have no error.
    #[test]
    fn the_warp_that_lines_the_images_up_has_no_error() {
        let (w, h) = (16, 4);
        let ramp = |shift: usize| {
            let data = (0..w * h)
                .map(|i| {
                    let v = (5 * ((i % w) + shift)) as u8;
                    [v, v, v]
                })
                .collect();
            Plane::from_vec(w, h, data).unwrap()
        };
        // Frame t+1's content moved left by 2 px: I1(x) = I0(x + 2).
        let (c0, c1) = (ramp(0), ramp(2));
        let flow = Plane::filled(w, h, [-2.0f32, 0.0]);
        let still = Plane::filled(w, h, [0.0f32, 0.0]);
        let ev = warp_evidence(&c0, &c1, &flow, &still, |i| i != 2 * w + 4, |_| true);
        let e = &ev.errors;
        let i = 2 * w + 6;
        assert!(e[i][0] < 1e-6, "{:?}", e[i]);
        assert!((e[i][1] - 100.0).abs() < 1e-2, "{:?}", e[i]);
        assert!((e[i][2] - 50.0).abs() < 1e-2, "{:?}", e[i]);
        assert!(e[2 * w + 4].iter().all(|v| v.is_nan()), "not wanted");
        assert!(
            e[2 * w + 7].iter().all(|v| v.is_nan()),
            "off the sample grid"
        );
        assert!(
            e[w].iter().all(|v| v.is_nan()),
            "x = 0 - 2 leaves the image"
        );
        assert_eq!(
            ev.noise_grey2,
            MIN_NOISE_GREY * MIN_NOISE_GREY,
            "exact images"
        );
    }
}
