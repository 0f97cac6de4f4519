//! Depth-guided clean-up of a rigidity mask, with the guided filter of He, Sun and Tang
//! ("Guided Image Filtering", ECCV 2010). Not in Lv et al.: it sharpens the network's
//! masks in the refinement stage (section 4.2), the one the geometric check starts from
//! and the one the stage hands out.
//!
//! The RTN decodes its mask at its own input size (128 × 96 for the shipped model) and has
//! no skip connections (section 4.1), so its boundaries lag the objects by a few network
//! pixels. At 320 × 240 these halos hold most of the static pixels it calls moving
//! (models/EXPERIMENTS.md). Rigidity changes where an object ends, and in an RGB-D
//! frame an object mostly ends at a depth discontinuity. The filter makes the mask, window
//! by window, an affine function of inverse depth, so a mask edge moves to the depth edge
//! that explains it and a blurred blob fills the depth segment it mostly covers.
//!
//! For a guide `I` (inverse depth, 1/m) and an input `p` (1 = rigid), with window means
//! `mean(·)` over a `(2r+1)²` square (the image's border pixels repeated outwards):
//! - `a = (mean(I p) − mean(I) mean(p)) / (var(I) + ε)` and `b = mean(p) − a mean(I)`;
//! - `q = mean(a) I + mean(b)`.
//!
//! The passes repeat this on `q` clipped to [0, 1]. The mask is `q ≥ ½`, except that a
//! moving region too small for the window to judge stays as it was. The statistics are
//! computed at a reduced resolution (He and Sun's fast guided filter), `q` at full
//! resolution.

use crate::frame::{DepthImage, Mask};

use super::is_rigid;
use super::regions::{MovingRegions, NO_REGION};

/// Settings of the depth-guided mask clean-up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthGuideConfig {
    /// Window radius as a fraction of the image's larger side. The halo to be fixed is a
    /// few network pixels, so it scales with the image (0.15 × 320 = 48 px).
    pub radius_fraction: f32,
    /// Regulariser ε, (1/m)². Far below the inverse-depth variance of a window split
    /// between an object and what is behind it (1 m and 4 m, half each: 0.14), so depth
    /// edges decide; it only steadies windows of nearly constant depth.
    pub eps_per_m2: f64,
    /// Filter passes (each on the clipped result of the last).
    pub passes: usize,
    /// Moving regions (4-connected) smaller than this fraction of the filter's window
    /// area stay as they are. The affine model of a window fits its majority, so a small
    /// mover in the middle of the window's depth range would be handed to the rigid
    /// scene around it (on `low`, with movers of 2-3 % of the image, every one was).
    pub keep_regions_below_window_fraction: f64,
}

impl Default for DepthGuideConfig {
    /// The measured settings (models/EXPERIMENTS.md, "Depth-guided output mask").
    fn default() -> Self {
        Self {
            radius_fraction: 0.15,
            eps_per_m2: 3e-4,
            passes: 2,
            keep_regions_below_window_fraction: 1.0 / 3.0,
        }
    }
}

impl DepthGuideConfig {
    /// The window radius in pixels for a `width × height` image (at least 1).
    pub fn radius_px(&self, width: usize, height: usize) -> usize {
        let side = width.max(height) as f32;
        ((self.radius_fraction * side).round() as usize).max(1)
    }

    /// The subsampling of the fast guided filter for a `width × height` image: the
    /// coefficients are computed with the larger side at about [`Self::WORKING_SIDE_PX`].
    pub fn subsampling(&self, width: usize, height: usize) -> usize {
        (width.max(height) / Self::WORKING_SIDE_PX).max(1)
    }

    /// The larger side of the image the coefficients are computed on, px. At 0.15 of it
    /// the window radius is 24 working pixels, so the subsampling costs no accuracy
    /// that matters; at 640 × 480 the window statistics see a sixteenth of the pixels.
    pub const WORKING_SIDE_PX: usize = 160;

    /// The area under which a moving region is kept as it is, px.
    pub fn keep_regions_below_px(&self, width: usize, height: usize) -> usize {
        let side = 2 * self.radius_px(width, height) + 1;
        (self.keep_regions_below_window_fraction * (side * side) as f64) as usize
    }
}

/// Means over `(2r+1)²` windows of a `width × height` image whose border pixels repeat
/// outwards (scipy's `mode="nearest"`). Clipping the windows to the image instead was
/// worse at the radii used here: at the border a clipped window holds only the pixels
/// on the inner side, so its mean is centred r/2 inside the image. Separable running
/// sums: O(1) per pixel whatever the radius.
struct BoxMean {
    width: usize,
    height: usize,
    radius: usize,
    /// The horizontal pass's window sums, row-major.
    rows: Vec<f64>,
    /// `(height + 1) × width` column prefix sums of `rows`.
    columns: Vec<f64>,
}

impl BoxMean {
    fn new(width: usize, height: usize, radius: usize) -> Self {
        Self {
            width,
            height,
            radius,
            rows: vec![0.0; width * height],
            columns: vec![0.0; width * (height + 1)],
        }
    }

    /// The window range `[lo, hi)` of position `i` in `0..n` and how many copies of the
    /// first and of the last value pad it to `2r + 1`.
    #[inline]
    fn span(i: usize, n: usize, r: usize) -> (usize, usize, usize, usize) {
        let lo = i.saturating_sub(r);
        let hi = (i + r + 1).min(n);
        (lo, hi, r.saturating_sub(i), (i + r + 1).saturating_sub(n))
    }

    /// The window means of `values` (`width × height`, row-major).
    fn mean(&mut self, values: &[f64]) -> Vec<f64> {
        let (w, h, r) = (self.width, self.height, self.radius);
        let mut prefix = vec![0.0; w + 1];
        for y in 0..h {
            let row = &values[y * w..(y + 1) * w];
            for x in 0..w {
                prefix[x + 1] = prefix[x] + row[x];
            }
            for x in 0..w {
                let (lo, hi, before, after) = Self::span(x, w, r);
                self.rows[y * w + x] =
                    prefix[hi] - prefix[lo] + before as f64 * row[0] + after as f64 * row[w - 1];
            }
        }
        for y in 0..h {
            for x in 0..w {
                self.columns[(y + 1) * w + x] = self.columns[y * w + x] + self.rows[y * w + x];
            }
        }
        let count = ((2 * r + 1) * (2 * r + 1)) as f64;
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            let (lo, hi, before, after) = Self::span(y, h, r);
            for x in 0..w {
                let sum = self.columns[hi * w + x] - self.columns[lo * w + x]
                    + before as f64 * self.rows[x]
                    + after as f64 * self.rows[(h - 1) * w + x];
                out.push(sum / count);
            }
        }
        out
    }
}

/// Block means of a `width × height` image over `factor × factor` blocks (the last row
/// and column of blocks averaged over the pixels they hold): `(values, w', h')`.
fn downsample(
    values: &[f32],
    width: usize,
    height: usize,
    factor: usize,
) -> (Vec<f64>, usize, usize) {
    if factor == 1 {
        return (
            values.iter().map(|&v| f64::from(v)).collect(),
            width,
            height,
        );
    }
    let (lw, lh) = (width.div_ceil(factor), height.div_ceil(factor));
    let mut means = vec![0.0; lw * lh];
    for by in 0..lh {
        let rows = by * factor..((by + 1) * factor).min(height);
        let block_h = rows.len();
        let out = &mut means[by * lw..(by + 1) * lw];
        for y in rows {
            let row = &values[y * width..(y + 1) * width];
            for (o, block) in out.iter_mut().zip(row.chunks(factor)) {
                *o += block.iter().map(|&v| f64::from(v)).sum::<f64>();
            }
        }
        for (bx, o) in out.iter_mut().enumerate() {
            let block_w = ((bx + 1) * factor).min(width) - bx * factor;
            *o /= (block_w * block_h) as f64;
        }
    }
    (means, lw, lh)
}

/// For each of `n` full-resolution positions, the two low-resolution samples (of `low_n`)
/// around it and the weight of the second: pixel `j` of the low image is centred on full
/// position `(j + ½) factor − ½`; beyond the outer centres the edge sample repeats.
fn bilinear_taps(n: usize, low_n: usize, factor: usize) -> Vec<(usize, usize, f64)> {
    (0..n)
        .map(|i| {
            let at = ((i as f64 + 0.5) / factor as f64 - 0.5).clamp(0.0, (low_n - 1) as f64);
            let j0 = at.floor() as usize;
            let j1 = (j0 + 1).min(low_n - 1);
            (j0, j1, at - j0 as f64)
        })
        .collect()
}

/// The guided filter, computed as He and Sun's fast guided filter ("Fast Guided
/// Filter", 2015): the window statistics and the coefficients `a`, `b` on the guide and
/// input subsampled by `factor`, their window means bilinearly upsampled, and `q` formed
/// with the full-resolution guide, so edges stay at full resolution. The guide's
/// statistics are computed once, for several passes.
struct GuidedFilter {
    width: usize,
    height: usize,
    factor: usize,
    /// The full-resolution guide.
    guide: Vec<f32>,
    /// The subsampled guide.
    low_guide: Vec<f64>,
    mean_guide: Vec<f64>,
    /// `var(I) + ε` per window (subsampled).
    var_guide_eps: Vec<f64>,
    boxes: BoxMean,
    x_taps: Vec<(usize, usize, f64)>,
    y_taps: Vec<(usize, usize, f64)>,
}

impl GuidedFilter {
    /// The filter of a non-empty `width × height` guide (row-major) with window radius
    /// `radius` px and regulariser `eps` (in the guide's units squared), working at
    /// `1 / factor` of the resolution (1 = the exact filter; the radius is scaled with it
    /// and is at least 1 working pixel).
    fn new(
        guide: Vec<f32>,
        width: usize,
        height: usize,
        radius: usize,
        eps: f64,
        factor: usize,
    ) -> Self {
        let factor = factor.max(1);
        let (low_guide, lw, lh) = downsample(&guide, width, height, factor);
        let low_radius = ((radius as f64 / factor as f64).round() as usize).max(1);
        let mut boxes = BoxMean::new(lw, lh, low_radius);
        let mean_guide = boxes.mean(&low_guide);
        let squares: Vec<f64> = low_guide.iter().map(|g| g * g).collect();
        let var_guide_eps = boxes
            .mean(&squares)
            .iter()
            .zip(&mean_guide)
            // A rounding-negative variance of a flat window is zero.
            .map(|(m2, m)| (m2 - m * m).max(0.0) + eps)
            .collect();
        Self {
            width,
            height,
            factor,
            guide,
            low_guide,
            mean_guide,
            var_guide_eps,
            boxes,
            x_taps: bilinear_taps(width, lw, factor),
            y_taps: bilinear_taps(height, lh, factor),
        }
    }

    /// The window-averaged coefficients `(mean(a), mean(b))` of a low-resolution input.
    fn coefficients(&mut self, low_input: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mean_input = self.boxes.mean(low_input);
        let products: Vec<f64> = self
            .low_guide
            .iter()
            .zip(low_input)
            .map(|(g, p)| g * p)
            .collect();
        let mean_product = self.boxes.mean(&products);
        let mut a = Vec::with_capacity(low_input.len());
        let mut b = Vec::with_capacity(low_input.len());
        for i in 0..low_input.len() {
            let cov = mean_product[i] - self.mean_guide[i] * mean_input[i];
            let ai = cov / self.var_guide_eps[i];
            a.push(ai);
            b.push(mean_input[i] - ai * self.mean_guide[i]);
        }
        (self.boxes.mean(&a), self.boxes.mean(&b))
    }

    /// The filtered `input` at the working resolution, `mean(a) I + mean(b)` with the
    /// subsampled guide: for a mask needed only at block precision.
    fn apply_low(&mut self, low_input: &[f64]) -> Vec<f64> {
        let (mean_a, mean_b) = self.coefficients(low_input);
        mean_a
            .iter()
            .zip(&mean_b)
            .zip(&self.low_guide)
            .map(|((a, b), g)| a * g + b)
            .collect()
    }

    /// The filtered `input` (the guide's size).
    fn apply(&mut self, input: &[f32]) -> Vec<f32> {
        let (low_input, lw, _) = downsample(input, self.width, self.height, self.factor);
        let (mean_a, mean_b) = self.coefficients(&low_input);
        // Vertically first, into rows of the low resolution, then along each row.
        let mut row_a = vec![0.0; lw];
        let mut row_b = vec![0.0; lw];
        let mut out = Vec::with_capacity(input.len());
        for (y, &(y0, y1, wy)) in self.y_taps.iter().enumerate() {
            let lerp_rows = |m: &[f64], row: &mut [f64]| {
                let (top, bottom) = (&m[y0 * lw..(y0 + 1) * lw], &m[y1 * lw..(y1 + 1) * lw]);
                for ((r, t), b) in row.iter_mut().zip(top).zip(bottom) {
                    *r = t + (b - t) * wy;
                }
            };
            lerp_rows(&mean_a, &mut row_a);
            lerp_rows(&mean_b, &mut row_b);
            let guide = &self.guide[y * self.width..(y + 1) * self.width];
            for (&(x0, x1, wx), g) in self.x_taps.iter().zip(guide) {
                let a = row_a[x0] + (row_a[x1] - row_a[x0]) * wx;
                let b = row_b[x0] + (row_b[x1] - row_b[x0]) * wx;
                out.push((a * f64::from(*g) + b) as f32);
            }
        }
        out
    }
}

/// Inverse depth, 1/m, clamped to [0, 10] as the RTN encoding clamps it; invalid depth
/// (0, negative, NaN) is 0, i.e. as far as possible.
fn inverse_depth(depth_m: f32) -> f32 {
    if depth_m.is_finite() && depth_m > 0.0 {
        (1.0 / depth_m).min(10.0)
    } else {
        0.0
    }
}

/// Frame t's inverse depth prepared as the guide of its masks: the pose stage snaps two
/// masks of the same frame (the geometric check's start and the output), and the
/// guide's window statistics are computed once for both.
pub struct DepthGuide {
    cfg: DepthGuideConfig,
    width: usize,
    height: usize,
    /// The depth image's data matches its size (else every mask is refused).
    consistent: bool,
    /// `None` for an empty image or zero passes: masks pass through unchanged.
    filter: Option<GuidedFilter>,
}

impl DepthGuide {
    /// The guide of a frame with this depth image (metres; 0 or NaN = invalid).
    pub fn new(depth_m: &DepthImage, cfg: &DepthGuideConfig) -> Self {
        let (w, h) = (depth_m.width, depth_m.height);
        let consistent = depth_m.check_size((w, h)).is_ok();
        let filter = (cfg.passes > 0 && w * h > 0 && consistent).then(|| {
            let guide: Vec<f32> = depth_m.data.iter().map(|&d| inverse_depth(d)).collect();
            let factor = cfg.subsampling(w, h);
            GuidedFilter::new(guide, w, h, cfg.radius_px(w, h), cfg.eps_per_m2, factor)
        });
        Self {
            cfg: *cfg,
            width: w,
            height: h,
            consistent,
            filter,
        }
    }

    /// The binary rigidity mask (≥ 128 rigid) snapped to the depth edges: 255 = rigid,
    /// 0 = moving. `Err` gives the depth's `(width, height)` when it is not the mask's
    /// size.
    pub fn rigidity(&mut self, rigidity: &Mask) -> Result<Mask, (usize, usize)> {
        self.check(rigidity)?;
        let (w, h) = (self.width, self.height);
        let Some(filter) = self.filter.as_mut() else {
            return Ok(rigidity.clone());
        };
        let mut q = binary(rigidity);
        for _ in 0..self.cfg.passes {
            q = filter.apply(&q);
            for v in &mut q {
                *v = v.clamp(0.0, 1.0);
            }
        }
        let keep = small_moving_regions(rigidity, self.cfg.keep_regions_below_px(w, h));
        let mut out = rigidity.clone();
        for ((o, v), kept) in out.data.iter_mut().zip(&q).zip(&keep) {
            *o = if !kept && *v >= 0.5 { 255 } else { 0 };
        }
        Ok(out)
    }

    /// [`DepthGuide::rigidity`] at block precision: every pass at the filter's working
    /// resolution (the larger side at about 160 px), each block of pixels then taking its
    /// block's decision. For a mask whose pixels are decided again afterwards (the
    /// geometric check's start): the full-resolution output costs most of the filter.
    pub fn coarse_rigidity(&mut self, rigidity: &Mask) -> Result<Mask, (usize, usize)> {
        self.check(rigidity)?;
        let (w, h) = (self.width, self.height);
        let Some(filter) = self.filter.as_mut() else {
            return Ok(rigidity.clone());
        };
        let factor = filter.factor;
        let (mut q, lw) = rigid_fraction_per_block(rigidity, factor);
        for _ in 0..self.cfg.passes {
            q = filter.apply_low(&q);
            for v in &mut q {
                *v = v.clamp(0.0, 1.0);
            }
        }
        let keep = small_moving_regions(rigidity, self.cfg.keep_regions_below_px(w, h));
        let mut out = rigidity.clone();
        for (y, (row, kept)) in out.data.chunks_mut(w).zip(keep.chunks(w)).enumerate() {
            let low = &q[(y / factor) * lw..(y / factor + 1) * lw];
            let blocks = row.chunks_mut(factor).zip(kept.chunks(factor));
            for ((block, kept), &v) in blocks.zip(low) {
                for (o, &kept) in block.iter_mut().zip(kept) {
                    *o = if !kept && v >= 0.5 { 255 } else { 0 };
                }
            }
        }
        Ok(out)
    }

    /// `Err` with the depth's size unless `rigidity` is of that size and the depth image
    /// is consistent.
    fn check(&self, rigidity: &Mask) -> Result<(), (usize, usize)> {
        let size = (self.width, self.height);
        if self.consistent && rigidity.check_size(size).is_ok() {
            Ok(())
        } else {
            Err(size)
        }
    }
}

/// The fraction of rigid pixels in each `factor × factor` block (partial blocks at the
/// right and bottom), as [`downsample`] of [`binary`] gives it in one pass over the mask;
/// returns the blocks and their row length.
fn rigid_fraction_per_block(rigidity: &Mask, factor: usize) -> (Vec<f64>, usize) {
    let (w, h) = (rigidity.width, rigidity.height);
    let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
    let mut counts = vec![0u32; lw * lh];
    for (y, row) in rigidity.data.chunks(w).enumerate() {
        let out = &mut counts[(y / factor) * lw..(y / factor + 1) * lw];
        for (o, block) in out.iter_mut().zip(row.chunks(factor)) {
            *o += block.iter().filter(|&&v| is_rigid(v)).count() as u32;
        }
    }
    let mut fractions = Vec::with_capacity(counts.len());
    for (by, row) in counts.chunks(lw).enumerate() {
        let block_h = ((by + 1) * factor).min(h) - by * factor;
        for (bx, &c) in row.iter().enumerate() {
            let block_w = ((bx + 1) * factor).min(w) - bx * factor;
            fractions.push(f64::from(c) / (block_w * block_h) as f64);
        }
    }
    (fractions, lw)
}

/// A mask as the filter's input: 1 = rigid, 0 = moving.
fn binary(rigidity: &Mask) -> Vec<f32> {
    rigidity
        .data
        .iter()
        .map(|&v| if is_rigid(v) { 1.0 } else { 0.0 })
        .collect()
}

/// One mask snapped to the depth edges of its frame ([`DepthGuide::rigidity`] with a
/// guide made for it): 255 = rigid, 0 = moving. `Err` gives the depth's
/// `(width, height)` when it is not the mask's size.
pub fn depth_guided_rigidity(
    rigidity: &Mask,
    depth_m: &DepthImage,
    cfg: &DepthGuideConfig,
) -> Result<Mask, (usize, usize)> {
    DepthGuide::new(depth_m, cfg).rigidity(rigidity)
}

/// Per pixel: whether it belongs to a 4-connected moving region (< 128) of fewer than
/// `below_px` pixels.
fn small_moving_regions(rigidity: &Mask, below_px: usize) -> Vec<bool> {
    let regions = MovingRegions::new(rigidity);
    regions
        .label
        .iter()
        .map(|&l| l != NO_REGION && regions.area[l as usize] < below_px)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Window means by brute force, the border pixels repeated outwards, for comparison.
    fn brute_mean(values: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
        let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
        let r = r as isize;
        let mut out = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for dy in -r..=r {
                    for dx in -r..=r {
                        let (xx, yy) = (clamp(x as isize + dx, w), clamp(y as isize + dy, h));
                        s += values[yy * w + xx];
                    }
                }
                out[y * w + x] = s / ((2 * r + 1) * (2 * r + 1)) as f64;
            }
        }
        out
    }

    /// The small moving regions by a plain flood fill, for comparison.
    fn flood_fill_small_regions(m: &Mask, below: usize) -> Vec<bool> {
        let (w, h) = (m.width, m.height);
        let moving = |i: usize| m.data[i] < 128;
        let (mut seen, mut small) = (vec![false; w * h], vec![false; w * h]);
        for start in 0..w * h {
            if seen[start] || !moving(start) {
                continue;
            }
            seen[start] = true;
            let (mut stack, mut region) = (vec![start], vec![]);
            while let Some(i) = stack.pop() {
                region.push(i);
                let (x, y) = (i % w, i / w);
                let mut visit = |n: usize| {
                    if !seen[n] && moving(n) {
                        seen[n] = true;
                        stack.push(n);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            if region.len() < below {
                region.iter().for_each(|&i| small[i] = true);
            }
        }
        small
    }

    /// A deterministic pseudo-random image in [0, 1).
    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect()
    }

    /// Proves the running-sum means equal the brute-force window means, the padded
    /// windows at the border (and radii beyond the image) included, to rounding (1e-12 on
    /// values in [0, 1)).
    #[test]
    fn box_means_match_brute_force_at_every_pixel() {
        let (w, h) = (13, 9);
        let v = noise(w * h, 7);
        for r in [0, 1, 3, 20] {
            let got = BoxMean::new(w, h, r).mean(&v);
            for (g, want) in got.iter().zip(brute_mean(&v, w, h, r)) {
                assert!((g - want).abs() < 1e-12, "r {r}: {g} vs {want}");
            }
        }
    }

    /// Proves the filter against a direct evaluation of its formulas (brute-force means)
    /// on a random guide and input, to 1e-9.
    #[test]
    fn guided_filter_matches_its_definition() {
        let (w, h, r, eps) = (11, 8, 2, 1e-3);
        let guide32: Vec<f32> = noise(w * h, 3).iter().map(|&g| g as f32).collect();
        let guide: Vec<f64> = guide32.iter().map(|&g| f64::from(g)).collect();
        let p32: Vec<f32> = noise(w * h, 5).iter().map(|&v| v as f32).collect();
        let p: Vec<f64> = p32.iter().map(|&v| f64::from(v)).collect();
        let m = |v: &[f64]| brute_mean(v, w, h, r);
        let (mi, mp) = (m(&guide), m(&p));
        let ip: Vec<f64> = guide.iter().zip(&p).map(|(a, b)| a * b).collect();
        let ii: Vec<f64> = guide.iter().map(|a| a * a).collect();
        let (mip, mii) = (m(&ip), m(&ii));
        let a: Vec<f64> = (0..w * h)
            .map(|i| (mip[i] - mi[i] * mp[i]) / (mii[i] - mi[i] * mi[i] + eps))
            .collect();
        let b: Vec<f64> = (0..w * h).map(|i| mp[i] - a[i] * mi[i]).collect();
        let (ma, mb) = (m(&a), m(&b));
        // The output is f32: rounding of values near 1 is 6e-8.
        let got = GuidedFilter::new(guide32, w, h, r, eps, 1).apply(&p32);
        for i in 0..w * h {
            let (got, want) = (f64::from(got[i]), ma[i] * guide[i] + mb[i]);
            assert!((got - want).abs() < 1e-6, "pixel {i}: {got} vs {want}");
        }
    }

    /// A flat guide turns the filter into a plain blur (a = 0, so q is the window mean of
    /// the window means): the guide, not the filter, is what keeps edges.
    #[test]
    fn a_flat_guide_gives_a_plain_blur() {
        let (w, h, r) = (10, 6, 2);
        let p32: Vec<f32> = noise(w * h, 11).iter().map(|&v| v as f32).collect();
        let p: Vec<f64> = p32.iter().map(|&v| f64::from(v)).collect();
        let got = GuidedFilter::new(vec![0.5; w * h], w, h, r, 1e-3, 1).apply(&p32);
        let blurred = brute_mean(&brute_mean(&p, w, h, r), w, h, r);
        for (g, want) in got.iter().zip(blurred) {
            assert!((f64::from(*g) - want).abs() < 1e-6);
        }
    }

    /// A scene of a near object (1 m) in front of a wall (4 m): a mask that calls a
    /// 3-pixel halo around the object moving too (as the RTN's blurred boundary does)
    /// comes back exactly on the depth edge, and an all-rigid mask stays all rigid. At
    /// 64 × 48 the filter is exact; at 330 × 250 it is the fast one (subsampled by 2,
    /// with partial blocks at the right and bottom).
    #[test]
    fn a_blurred_mask_snaps_to_the_depth_edge() {
        for (w, h) in [(64, 48), (330, 250)] {
            let (ox, oy) = (w * 5 / 16, h * 5 / 16);
            let (ow, oh) = (w * 5 / 16, h * 5 / 12);
            let object =
                |x: usize, y: usize| (ox..ox + ow).contains(&x) && (oy..oy + oh).contains(&y);
            let halo = |x: usize, y: usize| {
                (ox - 3..ox + ow + 3).contains(&x) && (oy - 3..oy + oh + 3).contains(&y)
            };
            let mut depth = DepthImage::filled(w, h, 4.0);
            let mut mask = Mask::filled(w, h, 255);
            for y in 0..h {
                for x in 0..w {
                    if object(x, y) {
                        *depth.at_mut(x, y) = 1.0;
                    }
                    if halo(x, y) {
                        *mask.at_mut(x, y) = 0;
                    }
                }
            }
            let cfg = DepthGuideConfig::default();
            assert_eq!(cfg.subsampling(w, h), if w > 160 { 2 } else { 1 });
            let out = depth_guided_rigidity(&mask, &depth, &cfg).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let want = if object(x, y) { 0 } else { 255 };
                    assert_eq!(*out.at(x, y), want, "{w} × {h}: ({x}, {y})");
                }
            }
            let all_rigid = Mask::filled(w, h, 255);
            assert_eq!(
                depth_guided_rigidity(&all_rigid, &depth, &cfg),
                Ok(all_rigid.clone())
            );
            // One guide for both masks of a frame (as the pose stage uses it) gives each
            // exactly what a guide made for it alone gives, in either order.
            let mut shared = DepthGuide::new(&depth, &cfg);
            assert_eq!(shared.rigidity(&all_rigid), Ok(all_rigid.clone()));
            assert_eq!(shared.rigidity(&mask), Ok(out.clone()));
            assert_eq!(shared.rigidity(&all_rigid), Ok(all_rigid.clone()));
            // At block precision: the same mask where the filter is exact (64 × 48), and
            // at 330 × 250 the same everywhere but within a block of the depth edge.
            let coarse = shared.coarse_rigidity(&mask).unwrap();
            let f = cfg.subsampling(w, h);
            for y in 0..h {
                for x in 0..w {
                    let near_edge =
                        (x + f >= ox && x < ox + ow + f && y + f >= oy && y < oy + oh + f)
                            && !(x >= ox + f && x + f < ox + ow && y >= oy + f && y + f < oy + oh);
                    if f == 1 || !near_edge {
                        assert_eq!(coarse.at(x, y), out.at(x, y), "{w} × {h}: ({x}, {y})");
                    }
                }
            }
            assert_eq!(shared.coarse_rigidity(&all_rigid), Ok(all_rigid));
        }
    }

    /// A small moving blob in the middle of the window's depth range (as a small mover
    /// the network found is) stays moving, while a large blurred one is still cleaned:
    /// the filter alone hands the small one to the rigid scene around it. The run-based
    /// labelling agrees with a flood fill on random masks.
    #[test]
    fn small_moving_regions_are_kept() {
        let (w, h) = (64, 48);
        // A floor receding from 1 m (bottom) to 5 m (top), a small mover on it at the
        // depth of the floor behind it plus 0.3 m.
        let floor = |y: usize| 5.0 - 4.0 * y as f32 / (h - 1) as f32;
        let mut depth =
            DepthImage::from_vec(w, h, (0..w * h).map(|i| floor(i / w)).collect()).unwrap();
        let blob = |x: usize, y: usize| (30..34).contains(&x) && (22..26).contains(&y);
        let mut mask = Mask::filled(w, h, 255);
        for y in 22..26 {
            for x in 30..34 {
                *depth.at_mut(x, y) = floor(y) - 0.3;
                *mask.at_mut(x, y) = 0;
            }
        }
        let cfg = DepthGuideConfig::default();
        let keep_below = cfg.keep_regions_below_px(w, h);
        assert_eq!(keep_below, (21 * 21) / 3);
        let kept = depth_guided_rigidity(&mask, &depth, &cfg).unwrap();
        let unprotected = DepthGuideConfig {
            keep_regions_below_window_fraction: 0.0,
            ..cfg
        };
        let erased = depth_guided_rigidity(&mask, &depth, &unprotected).unwrap();
        for y in 0..h {
            for x in 0..w {
                let want = if blob(x, y) { 0 } else { 255 };
                assert_eq!(*kept.at(x, y), want, "({x}, {y})");
            }
        }
        assert!(erased.data.iter().filter(|&&v| v == 0).count() < 16);
        // Dense masks, and narrow sparse ones with empty rows between regions.
        let cases = [(23, 17, 0.45), (23, 17, 0.6), (4, 30, 0.3), (4, 30, 0.15)];
        for (seed, (w, h, p)) in (1..).zip(cases) {
            let data = noise(w * h, seed)
                .iter()
                .map(|&v| if v < p { 0 } else { 255 })
                .collect();
            let random = Mask::from_vec(w, h, data).unwrap();
            for below in [2, 5, 20, 1000] {
                assert_eq!(
                    small_moving_regions(&random, below),
                    flood_fill_small_regions(&random, below),
                    "seed {seed}, below {below}"
                );
            }
        }
        let regions = small_moving_regions(&mask, 17);
        assert_eq!(regions.iter().filter(|&&k| k).count(), 16);
        assert!(small_moving_regions(&mask, 16).iter().all(|&k| !k));
    }

    /// Counting rigid pixels per block gives the block means of the binary mask exactly,
    /// partial blocks included.
    #[test]
    fn rigid_fractions_are_block_means() {
        for (w, h, factor) in [(7, 5, 1), (7, 5, 2), (11, 9, 3), (17, 13, 4)] {
            let noise = noise(w * h, (w * h * factor) as u64);
            let mask = Mask {
                width: w,
                height: h,
                data: noise
                    .iter()
                    .map(|&v| if v > 0.5 { 255 } else { 0 })
                    .collect(),
            };
            let (want, lw, _) = downsample(&binary(&mask), w, h, factor);
            assert_eq!(rigid_fraction_per_block(&mask, factor), (want, lw));
        }
    }

    /// Invalid depth is a guide of 0 (far), never NaN in the output; the radius scales
    /// with the larger side; a depth of the wrong size is an error.
    #[test]
    fn invalid_depth_and_radius() {
        assert_eq!(inverse_depth(0.0), 0.0);
        assert_eq!(inverse_depth(f32::NAN), 0.0);
        assert_eq!(inverse_depth(0.01), 10.0);
        assert_eq!(inverse_depth(2.0), 0.5);
        let cfg = DepthGuideConfig::default();
        assert_eq!(cfg.radius_px(320, 240), 48);
        assert_eq!(cfg.radius_px(240, 320), 48);
        assert_eq!(cfg.radius_px(2, 2), 1);
        let mut depth = DepthImage::filled(8, 8, f32::NAN);
        *depth.at_mut(3, 3) = 1.0;
        let out = depth_guided_rigidity(&Mask::filled(8, 8, 0), &depth, &cfg).unwrap();
        assert!(out.data.iter().all(|&v| v == 0));
        // A depth image of another size is refused, not indexed out of bounds.
        let small = DepthImage::filled(4, 8, 1.0);
        assert_eq!(
            depth_guided_rigidity(&Mask::filled(8, 8, 0), &small, &cfg),
            Err((4, 8))
        );
        assert_eq!(
            DepthGuide::new(&small, &cfg).rigidity(&Mask::filled(8, 8, 0)),
            Err((4, 8))
        );
        // So is a depth image whose data does not match its size.
        let mut broken = DepthImage::filled(8, 8, 1.0);
        broken.data.pop();
        assert_eq!(
            DepthGuide::new(&broken, &cfg).rigidity(&Mask::filled(8, 8, 0)),
            Err((8, 8))
        );
    }
}
