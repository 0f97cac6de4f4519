//! Densification of DIS (Kroeger et al., ECCV 2016, section 2.1, equation 3): the flow
//! of a pixel is the weighted mean of the flows of all patches that overlap it, each
//! weighted by `1 / max(1, |I1(x + u) − I0(x)|)`, its photometric error at that pixel (as
//! OpenCV's `DISOpticalFlow` computes it; the paper's weight is the inverse squared
//! error). Pixels past the last patch of a row or column take the last patches.
//! Samples are clamped to the image as OpenCV does.

use super::gray::{floor_f32, ScaleFrames};
use super::par::{build_rows, use_parallel_heavy};
use super::patch_search::PatchGrid;
use super::simd::F4;

/// Keeps bilinear samples strictly inside the image (OpenCV's `EPS`).
const EDGE_EPS: f32 = 0.001;

/// Range of patch indices (inclusive) overlapping position `p` along one axis.
#[inline]
fn overlapping(p: usize, size: usize, stride: usize, count: usize) -> (usize, usize) {
    let last = (p / stride).min(count - 1);
    let first = if p >= size {
        (p - size) / stride + 1
    } else {
        0
    };
    (first.min(last), last)
}

/// Dense flow (row-major, size of `i0`) from the sparse patch flow `sparse` on `grid`.
///
/// Computed row by row: each pixel row adds the weighted flows of the patch rows that
/// cover it, patch by patch in (row, column) order, so every pixel sums its patches in
/// that fixed order. A patch whose samples stay inside frame 1 is processed four pixels
/// at a time with constant bilinear weights; near the border samples are clamped
/// pixel by pixel.
pub(crate) fn densify(frames: &ScaleFrames, grid: PatchGrid, sparse: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let (w, h) = (frames.w, frames.h);
    let max_x = w as f32 - 1.0 - EDGE_EPS;
    let max_y = h as f32 - 1.0 - EDGE_EPS;
    // Per patch: its pixel columns (the last patch also takes the columns past it) and
    // its bilinear sampling offsets and weights.
    let patches: Vec<PatchSpan> = sparse
        .iter()
        .enumerate()
        .map(|(n, &flow)| {
            let js = n % grid.cols;
            let x0 = js * grid.stride;
            let x1 = if js + 1 == grid.cols {
                w
            } else {
                x0 + grid.size
            };
            let (fx, fy) = (floor_f32(flow[0]), floor_f32(flow[1]));
            let (ax, ay) = (flow[0] - fx, flow[1] - fy);
            let (dx, dy) = (fx as isize, fy as isize);
            // Inside horizontally: no clamping (float test, as the clamp sees it) and
            // every sample column in the row (integer test).
            let inside_x = x0 as f32 + flow[0] >= 0.0
                && (x1 - 1) as f32 + flow[0] <= max_x
                && x0 as isize + dx >= 0
                && x1 as isize + dx < w as isize;
            PatchSpan {
                x0,
                x1,
                flow,
                dx,
                dy,
                inside_x,
                weights: [
                    (1.0 - ax) * (1.0 - ay),
                    ax * (1.0 - ay),
                    (1.0 - ax) * ay,
                    ax * ay,
                ],
            }
        })
        .collect();
    build_rows(h, w, use_parallel_heavy(w * h), |y, row| {
        let mut acc = vec![0f32; 3 * w];
        let (su, rest) = acc.split_at_mut(w);
        let (sv, sw) = rest.split_at_mut(w);
        let base = &frames.i0[y * w..(y + 1) * w];
        let (is0, is1) = overlapping(y, grid.size, grid.stride, grid.rows);
        for p in &patches[is0 * grid.cols..(is1 + 1) * grid.cols] {
            let ym = y as f32 + p.flow[1];
            let y_top = y as isize + p.dy;
            let inside =
                p.inside_x && ym >= 0.0 && ym <= max_y && y_top >= 0 && y_top + 1 < h as isize;
            if inside {
                accumulate_inside(frames, base, p, y_top as usize, su, sv, sw);
            } else {
                let f = p.flow;
                for x in p.x0..p.x1 {
                    let xm = (x as f32 + f[0]).max(0.0).min(max_x);
                    let ymc = ym.max(0.0).min(max_y);
                    let (xl, yl) = (xm as usize, ymc as usize);
                    let (ax, ay) = (xm - xl as f32, ymc - yl as f32);
                    let (r0, r1) = (frames.i1_row(yl), frames.i1_row(yl + 1));
                    let sample = ax * ay * r1[xl + 1]
                        + (1.0 - ax) * ay * r1[xl]
                        + ax * (1.0 - ay) * r0[xl + 1]
                        + (1.0 - ax) * (1.0 - ay) * r0[xl];
                    let coef = 1.0 / (sample - base[x]).abs().max(1.0);
                    su[x] += coef * f[0];
                    sv[x] += coef * f[1];
                    sw[x] += coef;
                }
            }
        }
        // sw >= 1 patch weight > 0: every pixel is covered by at least one patch.
        for (x, out) in row.iter_mut().enumerate() {
            *out = [su[x] / sw[x], sv[x] / sw[x]];
        }
    })
}

/// One patch as the densification uses it.
#[derive(Clone, Copy)]
struct PatchSpan {
    /// Pixel columns `x0..x1` the patch contributes to.
    x0: usize,
    x1: usize,
    /// Its flow.
    flow: [f32; 2],
    /// `floor(flow)`: integer offset of the samples.
    dx: isize,
    dy: isize,
    /// Whether all samples of a row fall inside frame 1 horizontally.
    inside_x: bool,
    /// Bilinear weights of the four neighbours (top-left, top-right, bottom-left,
    /// bottom-right) from the fractional part of the flow.
    weights: [f32; 4],
}

/// Adds the weighted flow of a patch to the row accumulators, for an image row whose
/// samples lie in frame-1 rows `y_top` and `y_top + 1`, all inside the image.
#[inline]
fn accumulate_inside(
    frames: &ScaleFrames,
    base: &[f32],
    p: &PatchSpan,
    y_top: usize,
    su: &mut [f32],
    sv: &mut [f32],
    sw: &mut [f32],
) {
    let (r0, r1) = (frames.i1_row(y_top), frames.i1_row(y_top + 1));
    let (dx, wt) = (p.dx, p.weights);
    // Sample columns of pixels x0..x1: shifted by dx, plus one to the right.
    let start = (p.x0 as isize + dx) as usize;
    let n = p.x1 - p.x0;
    let (a0, a1) = (&r0[start..start + n + 1], &r1[start..start + n + 1]);
    let (base, su, sv, sw) = (
        &base[p.x0..p.x1],
        &mut su[p.x0..p.x1],
        &mut sv[p.x0..p.x1],
        &mut sw[p.x0..p.x1],
    );
    let mut k = 0;
    let wv = wt.map(F4::splat);
    let (fu, fv, one4) = (F4::splat(p.flow[0]), F4::splat(p.flow[1]), F4::splat(1.0));
    while k + 4 <= n {
        let v = wv[0] * F4::load(a0, k)
            + wv[1] * F4::load(a0, k + 1)
            + wv[2] * F4::load(a1, k)
            + wv[3] * F4::load(a1, k + 1);
        let coef = one4.div((v - F4::load(base, k)).abs().max(one4));
        (F4::load(su, k) + coef * fu).store(su, k);
        (F4::load(sv, k) + coef * fv).store(sv, k);
        (F4::load(sw, k) + coef).store(sw, k);
        k += 4;
    }
    for k in k..n {
        let v = wt[0] * a0[k] + wt[1] * a0[k + 1] + wt[2] * a1[k] + wt[3] * a1[k + 1];
        let coef = 1.0 / (v - base[k]).abs().max(1.0);
        su[k] += coef * p.flow[0];
        sv[k] += coef * p.flow[1];
        sw[k] += coef;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    #[test]
    fn overlap_ranges_match_the_patch_grid() {
        // Proves which patches cover a position: size 8, stride 3, 5 patches (0..=4,
        // starting at 0, 3, 6, 9, 12, covering 0..20).
        assert_eq!(overlapping(0, 8, 3, 5), (0, 0));
        assert_eq!(overlapping(7, 8, 3, 5), (0, 2));
        assert_eq!(overlapping(8, 8, 3, 5), (1, 2));
        assert_eq!(overlapping(19, 8, 3, 5), (4, 4));
        // Past the last patch: the last patch is used.
        assert_eq!(overlapping(21, 8, 3, 5), (4, 4));
    }

    #[test]
    fn constant_sparse_flow_stays_constant_and_errors_down_weight() {
        // Proves a uniform patch flow densifies to itself, and that a patch whose flow
        // has a large photometric error counts less than a consistent one.
        let (w, h) = (16, 8);
        let data: Vec<u8> = (0..h)
            .flat_map(|_| (0..w).map(|x| (x * 10) as u8))
            .collect();
        let img = Plane::from_vec(w, h, data).unwrap();
        let grid = PatchGrid::new(w, h, 8, 4);
        let uniform = vec![[0.0, 0.0]; grid.rows * grid.cols];
        let frames = ScaleFrames::new(&img, &img, 16);
        let dense = densify(&frames, grid, &uniform);
        assert!(dense.iter().all(|f| *f == [0.0, 0.0]));
        // Patch 1 (x 4..12) claims a 2 px shift that is wrong for an identical pair.
        let mut sparse = uniform.clone();
        sparse[1] = [2.0, 0.0];
        let dense = densify(&frames, grid, &sparse);
        // At x = 6 patches 0 and 1 overlap: weights 1 (error 0) and 1/20 (error 20).
        let u = dense[6][0];
        assert!((u - 2.0 / 21.0).abs() < 1e-6, "{u}");
    }
}
