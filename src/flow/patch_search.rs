//! Inverse-compositional patch search of DIS (Kroeger et al., ECCV 2016, section 2.1,
//! equations 1-4) on one pyramid scale, as OpenCV's `DISOpticalFlow` does it: patches on
//! a regular grid (size θps, stride from the overlap θov), each initialised from the
//! coarser scale's dense flow at its centre, improved by spatial propagation from the
//! neighbours already visited (a forward and a backward sweep, each over 8 fixed
//! horizontal stripes so the result does not depend on the thread count), then by
//! Gauss-Newton steps with the patch's constant Hessian (the inverse-compositional
//! trick), optionally on mean-normalised intensities.
//!
//! OpenCV's conventions are kept where they change the result: the template gradients
//! are unnormalised 3x3 Sobel values (so each update is 1/8 of a full Gauss-Newton step),
//! a sweep stops at the first step that does not lower the patch error (after applying
//! it), and a result further than one patch size from its starting point is discarded.

use rayon::prelude::*;

use super::gray::{sobel3, GrayImage, ScaleFrames};
use super::par::use_parallel_heavy;
use super::simd::F4;

/// Minimum determinant of a patch's structure tensor (OpenCV's `EPS`).
const DET_EPS: f32 = 0.001;
/// Number of stripes the propagation sweeps are split into (fixed, as in OpenCV).
const STRIPES: usize = 8;
/// Minimum replicated border around frame 1 (OpenCV's `border_size`).
const MIN_BORDER: usize = 16;

/// The replicated border frame 1 needs for patches of `patch_size` pixels.
pub(crate) fn border_for(patch_size: usize) -> usize {
    MIN_BORDER.max(patch_size)
}

/// The regular grid of patches on one scale: patch `(is, js)` has its top-left pixel at
/// `(js * stride, is * stride)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PatchGrid {
    /// Patch side, pixels.
    pub size: usize,
    /// Distance between neighbouring patches, pixels.
    pub stride: usize,
    /// Patches per row.
    pub cols: usize,
    /// Patch rows.
    pub rows: usize,
}

impl PatchGrid {
    /// The grid over a `w × h` image (needs `w, h >= size` and `1 <= stride`).
    pub fn new(w: usize, h: usize, size: usize, stride: usize) -> Self {
        Self {
            size,
            stride,
            cols: 1 + (w - size) / stride,
            rows: 1 + (h - size) / stride,
        }
    }
}

/// The settings of one search.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SearchSettings {
    /// Total gradient-descent iterations per patch (split over the sweeps).
    pub gradient_descent_iterations: usize,
    /// Compare mean-normalised patches (robust to brightness changes).
    pub mean_normalization: bool,
    /// Try the neighbours' flow as candidates (two sweeps) or not (one sweep).
    pub spatial_propagation: bool,
}

/// Per-patch constants: inverse structure tensor and gradient sums.
#[derive(Clone, Copy, Debug, Default)]
struct PatchTemplate {
    inv_h11: f32,
    inv_h12: f32,
    inv_h22: f32,
    grad_sum_x: f32,
    grad_sum_y: f32,
}

/// Sums over one patch comparison.
#[derive(Clone, Copy, Debug)]
struct PatchSums {
    /// Σ d², d = warped frame 1 − frame 0.
    sq: f32,
    /// Σ d.
    sum: f32,
    /// Σ d·Ix.
    gx: f32,
    /// Σ d·Iy.
    gy: f32,
}

/// Everything the search on one scale reads.
struct Search<'a> {
    grid: PatchGrid,
    w: usize,
    h: usize,
    i0: &'a [f32],
    gx: Vec<f32>,
    gy: Vec<f32>,
    i1: &'a [f32],
    i1_width: usize,
    border: usize,
    templates: Vec<PatchTemplate>,
    settings: SearchSettings,
    inv_patch_pixels: f32,
    dense: &'a [[f32; 2]],
}

/// Sparse flow on `grid` (row-major, `grid.rows × grid.cols`) for frame 0 towards frame
/// 1 of `frames` (`i0`: frame 0 as bytes), starting from the dense flow `dense` of the
/// coarser scale (zero at the start). All have the frames' size, at least `grid.size`
/// on each side, and `frames` has a border of at least [`border_for`] the patch size.
pub(crate) fn inverse_search(
    i0: &GrayImage,
    frames: &ScaleFrames,
    dense: &[[f32; 2]],
    grid: PatchGrid,
    settings: SearchSettings,
) -> Vec<[f32; 2]> {
    let (w, h) = (frames.w, frames.h);
    let (gx_i, gy_i) = sobel3(i0);
    let templates = patch_templates(&gx_i, &gy_i, w, grid);
    let search = Search {
        grid,
        w,
        h,
        i0: &frames.i0,
        gx: gx_i.iter().map(|&v| v as f32).collect(),
        gy: gy_i.iter().map(|&v| v as f32).collect(),
        i1: &frames.i1,
        i1_width: frames.i1_width,
        border: frames.border,
        templates,
        settings,
        inv_patch_pixels: 1.0 / (grid.size * grid.size) as f32,
        dense,
    };
    let mut sparse = vec![[0f32; 2]; grid.rows * grid.cols];
    let stripe_rows = grid.rows.div_ceil(STRIPES);
    let chunk = stripe_rows * grid.cols;
    let run = |(k, stripe): (usize, &mut [[f32; 2]])| {
        let first = k * stripe_rows;
        search.stripe(first, first + stripe.len() / grid.cols, stripe);
    };
    if use_parallel_heavy(w * h) {
        sparse.par_chunks_mut(chunk).enumerate().for_each(run);
    } else {
        sparse.chunks_mut(chunk).enumerate().for_each(run);
    }
    sparse
}

/// Inverse structure tensor and gradient sums of every patch, from exact integer sums.
fn patch_templates(gx: &[i32], gy: &[i32], w: usize, grid: PatchGrid) -> Vec<PatchTemplate> {
    let n = grid.size;
    let h = gx.len() / w;
    // Horizontal window sums at the patch columns, for every image row.
    let mut rows = vec![[0i64; 5]; h * grid.cols];
    for y in 0..h {
        let (rx, ry) = (&gx[y * w..(y + 1) * w], &gy[y * w..(y + 1) * w]);
        for js in 0..grid.cols {
            let x0 = js * grid.stride;
            let mut s = [0i64; 5];
            for (&a, &b) in rx[x0..x0 + n].iter().zip(&ry[x0..x0 + n]) {
                let (a, b) = (i64::from(a), i64::from(b));
                s[0] += a * a;
                s[1] += a * b;
                s[2] += b * b;
                s[3] += a;
                s[4] += b;
            }
            rows[y * grid.cols + js] = s;
        }
    }
    let mut out = Vec::with_capacity(grid.rows * grid.cols);
    for is in 0..grid.rows {
        let y0 = is * grid.stride;
        for js in 0..grid.cols {
            let mut s = [0i64; 5];
            for y in y0..y0 + n {
                let r = rows[y * grid.cols + js];
                for (acc, v) in s.iter_mut().zip(r) {
                    *acc += v;
                }
            }
            let (xx, xy, yy) = (s[0] as f64, s[1] as f64, s[2] as f64);
            let mut det = xx * yy - xy * xy;
            if det.abs() < f64::from(DET_EPS) {
                det = f64::from(DET_EPS);
            }
            out.push(PatchTemplate {
                inv_h11: (yy / det) as f32,
                inv_h12: (-xy / det) as f32,
                inv_h22: (xx / det) as f32,
                grad_sum_x: s[3] as f32,
                grad_sum_y: s[4] as f32,
            });
        }
    }
    out
}

impl Search<'_> {
    /// Both sweeps over patch rows `first..end`; `out` holds exactly those rows.
    fn stripe(&self, first: usize, end: usize, out: &mut [[f32; 2]]) {
        if self.grid.size == 8 {
            self.stripe_with::<Patch8>(first, end, out);
        } else {
            self.stripe_with::<AnyPatch>(first, end, out);
        }
    }

    /// [`Self::stripe`] with the patch kernel `K`.
    fn stripe_with<K: PatchKernel>(&self, first: usize, end: usize, out: &mut [[f32; 2]]) {
        let g = self.grid;
        let cols = g.cols;
        let half = g.size / 2;
        let sweeps = if self.settings.spatial_propagation {
            2
        } else {
            1
        };
        let inner = self.settings.gradient_descent_iterations / sweeps;
        let rows = end - first;
        for sweep in 0..sweeps {
            let forward = sweep % 2 == 0;
            for r in 0..rows {
                let lr = if forward { r } else { rows - 1 - r };
                let is = first + lr;
                for c in 0..cols {
                    let js = if forward { c } else { cols - 1 - c };
                    let (i, j) = (is * g.stride, js * g.stride);
                    let idx = lr * cols + js;
                    if sweep == 0 {
                        out[idx] = self.dense[(i + half) * self.w + j + half];
                    }
                    let kernel = K::new(self, i, j);
                    let t = &self.templates[is * cols + js];
                    let mut best = out[idx];
                    // The sums at `best`, when known: the first descent step reuses them.
                    let mut best_sums = None;
                    if self.settings.spatial_propagation {
                        let own = self.combine(self.sums(&kernel, i, j, best), t);
                        let mut min_err = own.0;
                        best_sums = Some(own);
                        let neighbours = [
                            (c > 0).then(|| if forward { idx - 1 } else { idx + 1 }),
                            (r > 0).then(|| if forward { idx - cols } else { idx + cols }),
                        ];
                        for n in neighbours.into_iter().flatten() {
                            let candidate = out[n];
                            let sums = self.combine(self.sums(&kernel, i, j, candidate), t);
                            if sums.0 < min_err {
                                min_err = sums.0;
                                best = candidate;
                                best_sums = Some(sums);
                            }
                        }
                        out[idx] = best;
                    }
                    let mut cur = best;
                    let mut prev_err = f32::INFINITY;
                    for step in 0..inner {
                        let (err, dux, duy) = match best_sums {
                            Some(known) if step == 0 => known,
                            _ => self.combine(self.sums(&kernel, i, j, cur), t),
                        };
                        cur[0] -= t.inv_h11 * dux + t.inv_h12 * duy;
                        cur[1] -= t.inv_h12 * dux + t.inv_h22 * duy;
                        if err >= prev_err {
                            break;
                        }
                        prev_err = err;
                    }
                    let (dx, dy) = (cur[0] - best[0], cur[1] - best[1]);
                    if (dx * dx + dy * dy).sqrt() <= g.size as f32 {
                        out[idx] = cur;
                    }
                }
            }
        }
    }

    /// (error, Σ d·Ix, Σ d·Iy), mean-normalised if configured.
    #[inline]
    fn combine(&self, s: PatchSums, t: &PatchTemplate) -> (f32, f32, f32) {
        if self.settings.mean_normalization {
            // 1 / (pixels per patch): exact for the presets' 8x8 patches, so this is
            // bit-identical to dividing.
            let inv_n = self.inv_patch_pixels;
            (
                s.sq - s.sum * s.sum * inv_n,
                s.gx - s.sum * t.grad_sum_x * inv_n,
                s.gy - s.sum * t.grad_sum_y * inv_n,
            )
        } else {
            (s.sq, s.gx, s.gy)
        }
    }

    /// Bilinear sampling origin and weights of the patch at `(j, i)` moved by `flow`,
    /// clamped so that the patch stays inside the padded frame 1.
    #[inline]
    fn warp(&self, i: usize, j: usize, flow: [f32; 2]) -> (usize, [f32; 4]) {
        let b = self.border as f32;
        let lo = b - self.grid.size as f32 + 1.0;
        let yi = (i as f32 + flow[1] + b)
            .max(lo)
            .min(b + self.h as f32 - 1.0);
        let xj = (j as f32 + flow[0] + b)
            .max(lo)
            .min(b + self.w as f32 - 1.0);
        // Both are >= lo >= 1 after the clamp, so truncation is the floor.
        let (y0, x0) = (yi as usize, xj as usize);
        let (fy, fx) = (yi - y0 as f32, xj - x0 as f32);
        let weights = [
            (1.0 - fy) * (1.0 - fx),
            (1.0 - fy) * fx,
            fy * (1.0 - fx),
            fy * fx,
        ];
        (y0 * self.i1_width + x0, weights)
    }

    /// Patch sums of the patch at `(j, i)` moved by `flow`.
    #[inline]
    fn sums<K: PatchKernel>(&self, kernel: &K, i: usize, j: usize, flow: [f32; 2]) -> PatchSums {
        let (origin, wt) = self.warp(i, j, flow);
        kernel.sums(self, i, j, origin, wt)
    }
}

/// The comparison of one patch with frame 1 (one implementation per patch-size class).
trait PatchKernel {
    /// Prepares the template of the patch with top-left pixel `(j, i)`.
    fn new(search: &Search<'_>, i: usize, j: usize) -> Self;

    /// Sums against frame 1 sampled from padded index `origin` with bilinear weights
    /// `wt` (top-left, top-right, bottom-left, bottom-right).
    fn sums(
        &self,
        search: &Search<'_>,
        i: usize,
        j: usize,
        origin: usize,
        wt: [f32; 4],
    ) -> PatchSums;
}

/// Any patch size: scalar loops reading the images directly.
struct AnyPatch;

impl PatchKernel for AnyPatch {
    fn new(_: &Search<'_>, _: usize, _: usize) -> Self {
        AnyPatch
    }

    fn sums(&self, s: &Search<'_>, i: usize, j: usize, origin: usize, wt: [f32; 4]) -> PatchSums {
        let n = s.grid.size;
        let w1 = s.i1_width;
        let mut out = PatchSums {
            sq: 0.0,
            sum: 0.0,
            gx: 0.0,
            gy: 0.0,
        };
        for r in 0..n {
            let o0 = (i + r) * s.w + j;
            let a = &s.i1[origin + r * w1..origin + r * w1 + n + 1];
            let b = &s.i1[origin + (r + 1) * w1..origin + (r + 1) * w1 + n + 1];
            let (i0, gx, gy) = (&s.i0[o0..o0 + n], &s.gx[o0..o0 + n], &s.gy[o0..o0 + n]);
            for k in 0..n {
                let d = wt[0] * a[k] + wt[1] * a[k + 1] + wt[2] * b[k] + wt[3] * b[k + 1] - i0[k];
                out.sq += d * d;
                out.sum += d;
                out.gx += d * gx[k];
                out.gy += d * gy[k];
            }
        }
        out
    }
}

/// 8x8 patches: two four-lane vectors per row, each sum accumulated in one vector (the
/// two halves of a row added first, as OpenCV does) and reduced in a fixed order at the
/// end. Frame 0 and its gradients are read in place.
struct Patch8 {
    /// Index of the patch's top-left pixel in frame 0.
    origin: usize,
}

impl PatchKernel for Patch8 {
    #[inline]
    fn new(s: &Search<'_>, i: usize, j: usize) -> Self {
        Patch8 {
            origin: i * s.w + j,
        }
    }

    #[inline]
    fn sums(&self, s: &Search<'_>, _: usize, _: usize, origin: usize, wt: [f32; 4]) -> PatchSums {
        let (w0, w1) = (s.w, s.i1_width);
        let (w00, w01, w10, w11) = (
            F4::splat(wt[0]),
            F4::splat(wt[1]),
            F4::splat(wt[2]),
            F4::splat(wt[3]),
        );
        // One bounds check per row: every load below is inside these 8- / 9-long rows.
        let i1_row = |r: usize| &s.i1[origin + r * w1..origin + r * w1 + 9];
        let i0_row = |plane: &'_ [f32], r: usize| -> [F4; 2] {
            let row = &plane[self.origin + r * w0..self.origin + r * w0 + 8];
            [F4::load(row, 0), F4::load(row, 4)]
        };
        let mut sq = F4::zero();
        let mut sum = F4::zero();
        let mut sx = F4::zero();
        let mut sy = F4::zero();
        let mut top = i1_row(0);
        for r in 0..8 {
            let bottom = i1_row(r + 1);
            let [a0, a1] = i0_row(s.i0, r);
            let d0 = w00 * F4::load(top, 0)
                + w01 * F4::load(top, 1)
                + w10 * F4::load(bottom, 0)
                + w11 * F4::load(bottom, 1)
                - a0;
            let d1 = w00 * F4::load(top, 4)
                + w01 * F4::load(top, 5)
                + w10 * F4::load(bottom, 4)
                + w11 * F4::load(bottom, 5)
                - a1;
            let [gx0, gx1] = i0_row(&s.gx, r);
            let [gy0, gy1] = i0_row(&s.gy, r);
            sx += d0 * gx0 + d1 * gx1;
            sy += d0 * gy0 + d1 * gy1;
            sq += d0 * d0 + d1 * d1;
            sum += d0 + d1;
            top = bottom;
        }
        PatchSums {
            sq: sq.sum(),
            sum: sum.sum(),
            gx: sx.sum(),
            gy: sy.sum(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    fn blob_image(w: usize, h: usize, shift_x: f32, shift_y: f32) -> GrayImage {
        let data = (0..h)
            .flat_map(|y| {
                (0..w).map(move |x| {
                    let (fx, fy) = (x as f32 - shift_x, y as f32 - shift_y);
                    let v = 128.0
                        + 60.0 * (fx * 0.35).sin() * (fy * 0.3).cos()
                        + 40.0 * ((fx + fy) * 0.21).cos();
                    v.round().clamp(0.0, 255.0) as u8
                })
            })
            .collect();
        Plane::from_vec(w, h, data).unwrap()
    }

    #[test]
    fn grid_covers_the_image_with_whole_patches() {
        // Proves the patch count per axis: 1 + (w - size) / stride.
        let g = PatchGrid::new(40, 30, 8, 4);
        assert_eq!((g.cols, g.rows), (9, 6));
        assert_eq!((g.cols - 1) * 4 + 8, 40);
    }

    #[test]
    fn search_recovers_a_subpixel_shift_from_zero() {
        // Proves the inverse-compositional iterations converge on a smooth texture: a
        // (0.6, -0.4) px shift is found from a zero start to within 0.1 px at most
        // interior patches.
        let (w, h) = (48, 40);
        let i0 = blob_image(w, h, 0.0, 0.0);
        let i1 = blob_image(w, h, 0.6, -0.4);
        let grid = PatchGrid::new(w, h, 8, 4);
        let dense = vec![[0.0; 2]; w * h];
        for size_known in [true, false] {
            let settings = SearchSettings {
                gradient_descent_iterations: 64,
                mean_normalization: true,
                spatial_propagation: true,
            };
            let sparse = if size_known {
                inverse_search(&i0, &ScaleFrames::new(&i0, &i1, 16), &dense, grid, settings)
            } else {
                // Patch size 7 takes the generic path.
                let g7 = PatchGrid::new(w, h, 7, 4);
                inverse_search(&i0, &ScaleFrames::new(&i0, &i1, 16), &dense, g7, settings)
            };
            let good = sparse
                .iter()
                .filter(|f| (f[0] - 0.6).abs() < 0.1 && (f[1] + 0.4).abs() < 0.1)
                .count();
            assert!(good * 10 >= sparse.len() * 8, "{good}/{}", sparse.len());
        }
    }

    #[test]
    fn templates_invert_the_structure_tensor() {
        // Proves inv(H) * H = I for a textured patch.
        let img = blob_image(16, 16, 0.0, 0.0);
        let (gx, gy) = sobel3(&img);
        let grid = PatchGrid::new(16, 16, 8, 8);
        let t = patch_templates(&gx, &gy, 16, grid)[3];
        let (mut xx, mut xy, mut yy) = (0f64, 0f64, 0f64);
        for y in 8..16 {
            for x in 8..16 {
                let (a, b) = (f64::from(gx[y * 16 + x]), f64::from(gy[y * 16 + x]));
                xx += a * a;
                xy += a * b;
                yy += b * b;
            }
        }
        let i11 = f64::from(t.inv_h11) * xx + f64::from(t.inv_h12) * xy;
        let i12 = f64::from(t.inv_h11) * xy + f64::from(t.inv_h12) * yy;
        let i22 = f64::from(t.inv_h12) * xy + f64::from(t.inv_h22) * yy;
        assert!((i11 - 1.0).abs() < 1e-3 && i12.abs() < 1e-3 && (i22 - 1.0).abs() < 1e-3);
    }
}
