//! Pure picture conversions for the recording: reduced-size copies of the planes
//! (`--viz-scale`), the rigidity as segmentation class ids, the flows as Middlebury
//! colour-wheel pictures (Baker et al., "A Database and Evaluation Methodology for Optical
//! Flow", IJCV 2011; `crate::flow::color_wheel`) and JPEG encoding (`--viz-jpeg`).
//!
//! Flow normalisation: the three flows of a pair (optical flow, ego-motion flow eq. 4,
//! projected scene flow eq. 5) share one scale, the largest known magnitude among them,
//! so that their colours compare directly (optical = ego + projected scene flow); a
//! pair's pictures are saturated at that magnitude. Unknown (NaN) flow is black.

use std::borrow::Cow;

use crate::camera::Intrinsics;
use crate::flow::color_wheel::{flow_to_color, UNKNOWN_FLOW_THRESHOLD};
use crate::frame::{ColorImage, FlowField, Mask, Plane};
use crate::refine::is_rigid;

/// Segmentation class of a pixel on something that moves independently.
pub const MOVING_CLASS: u8 = 1;
/// Segmentation class of a pixel of the static scene.
pub const RIGID_CLASS: u8 = 2;
/// The annotation classes: id, label, colour (RGB). Class 0 is left undefined (Rerun
/// draws it transparent), so every pixel has one of these two.
pub const RIGIDITY_CLASSES: [(u8, &str, [u8; 3]); 2] = [
    (MOVING_CLASS, "moving", [230, 60, 50]),
    (RIGID_CLASS, "rigid", [110, 150, 200]),
];

/// The size of a plane logged at 1/`scale` (at least one pixel each side).
pub fn scaled_size(width: usize, height: usize, scale: usize) -> (usize, usize) {
    let s = scale.max(1);
    ((width / s).max(1), (height / s).max(1))
}

/// The intrinsics of a picture reduced to [`scaled_size`]: pixel centres map as
/// [`Intrinsics::scaled`] says (blocks of `scale` pixels from the top-left corner).
pub fn scaled_intrinsics(k: &Intrinsics, scale: usize) -> Intrinsics {
    let s = 1.0 / scale.max(1) as f64;
    k.scaled(s, s)
}

/// One sample per `scale`×`scale` block (the pixel at the block's centre, rounded down
/// and right), for planes whose values must not be mixed (depth, masks, flows).
pub fn subsample<T: Copy>(plane: &Plane<T>, scale: usize) -> Cow<'_, Plane<T>> {
    let s = scale.max(1);
    if s == 1 || plane.is_empty() {
        // Full size: the plane itself, no copy.
        return Cow::Borrowed(plane);
    }
    let (w, h) = scaled_size(plane.width, plane.height, s);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let sy = (y * s + s / 2).min(plane.height - 1);
        for x in 0..w {
            let sx = (x * s + s / 2).min(plane.width - 1);
            data.push(*plane.at(sx, sy));
        }
    }
    Cow::Owned(Plane {
        width: w,
        height: h,
        data,
    })
}

/// Box-filtered colour: each output pixel is the rounded mean of its `scale`×`scale`
/// block (the part inside the image).
pub fn downscale_color(img: &ColorImage, scale: usize) -> Cow<'_, ColorImage> {
    let s = scale.max(1);
    if s == 1 || img.is_empty() {
        return Cow::Borrowed(img);
    }
    let (w, h) = scaled_size(img.width, img.height, s);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let y1 = ((y + 1) * s).min(img.height);
        for x in 0..w {
            let x1 = ((x + 1) * s).min(img.width);
            let mut sum = [0u32; 3];
            let mut n = 0u32;
            for yy in y * s..y1 {
                for px in &img.row(yy)[x * s..x1] {
                    for (acc, &c) in sum.iter_mut().zip(px) {
                        *acc += u32::from(c);
                    }
                    n += 1;
                }
            }
            let n = n.max(1);
            data.push(sum.map(|v| ((v + n / 2) / n) as u8));
        }
    }
    Cow::Owned(Plane {
        width: w,
        height: h,
        data,
    })
}

/// The rigidity mask (255 rigid, 0 moving; threshold [`crate::refine::is_rigid`]) as
/// segmentation class ids [`RIGID_CLASS`] / [`MOVING_CLASS`].
pub fn rigidity_classes(mask: &Mask) -> Plane<u8> {
    Plane {
        width: mask.width,
        height: mask.height,
        data: mask
            .data
            .iter()
            .map(|&v| {
                if is_rigid(v) {
                    RIGID_CLASS
                } else {
                    MOVING_CLASS
                }
            })
            .collect(),
    }
}

/// A vector the colour wheel draws (finite, not Middlebury's "unknown" marker).
#[inline]
fn is_known(f: &[f32; 2]) -> bool {
    // `!(a > t)` is false for NaN too, so this also rejects NaN and infinities.
    f[0].abs() <= UNKNOWN_FLOW_THRESHOLD && f[1].abs() <= UNKNOWN_FLOW_THRESHOLD
}

/// The shared colour-wheel scale of a pair's flows: the largest known magnitude among
/// them, pixels (1 when every vector is zero or unknown). Compares squared magnitudes
/// and takes one square root (this runs over every pixel of three flows a pair), with
/// [`LANES`] running maxima written as compare-and-select, which the compiler turns into
/// vector instructions (`f32::max` keeps NaN rules that stop it from doing so).
pub fn flow_scale(flows: &[&FlowField]) -> f32 {
    // Known as in `is_known`, with `&` rather than `&&`: no branch in the loop.
    let squared = |v: &[f32; 2]| {
        let known = (v[0].abs() <= UNKNOWN_FLOW_THRESHOLD) & (v[1].abs() <= UNKNOWN_FLOW_THRESHOLD);
        let s = v[0] * v[0] + v[1] * v[1];
        if known {
            s
        } else {
            0.0
        }
    };
    let mut lanes = [0.0f32; LANES];
    for f in flows {
        let chunks = f.data.chunks_exact(LANES);
        let rest = chunks.remainder();
        for chunk in chunks {
            for (m2, v) in lanes.iter_mut().zip(chunk) {
                let s = squared(v);
                *m2 = if s > *m2 { s } else { *m2 };
            }
        }
        for (m2, v) in lanes.iter_mut().zip(rest) {
            let s = squared(v);
            *m2 = if s > *m2 { s } else { *m2 };
        }
    }
    let m = lanes
        .iter()
        .fold(0.0f32, |a, &b| if b > a { b } else { a })
        .sqrt();
    if m > 0.0 && m.is_finite() {
        m
    } else {
        1.0
    }
}

/// Running maxima [`flow_scale`] keeps side by side.
const LANES: usize = 16;

/// A flow as a colour-wheel picture saturating at `max_magnitude_px` (exact, per pixel).
pub fn flow_picture(flow: &FlowField, max_magnitude_px: f32) -> ColorImage {
    flow_to_color(flow, Some(max_magnitude_px))
}

/// The colour wheel sampled once on a grid of normalised flow vectors, so that a picture
/// costs a table look-up per pixel instead of an `atan2` (the exact path costs ~25 ms per
/// 640×480 flow, three per pair). The table is made by `flow_to_color` itself, so the
/// colours are the Middlebury wheel's to the grid's resolution: normalised vectors are
/// rounded to 1/256, i.e. a colour error of at most ~2 levels of 255 (tested), except
/// within 1/256 of the wheel's own discontinuities (radius 1, and the seam of pure
/// rightward flow where the Middlebury wheel jumps by 43 levels of blue).
pub struct FlowColorTable {
    colors: Vec<[u8; 3]>,
}

/// Grid cells per unit of normalised flow; the table spans [-RANGE, RANGE]².
const CELLS_PER_UNIT: f32 = 256.0;
/// Beyond radius 1 the wheel depends on the direction only, so [-1.25, 1.25] suffices:
/// longer vectors are shortened to radius [`LONGEST`] along their direction.
const RANGE: f32 = 1.25;
/// The radius longer vectors are shortened to (beyond the rim's rounding, inside RANGE).
const LONGEST: f32 = 1.2;
const SIDE: usize = (2.0 * RANGE * CELLS_PER_UNIT) as usize + 1;

impl Default for FlowColorTable {
    fn default() -> Self {
        Self::new()
    }
}

impl FlowColorTable {
    /// The table of this process, built on first use by the thread that first needs it
    /// (the recording thread builds it before its first pair).
    pub fn shared() -> &'static FlowColorTable {
        static TABLE: std::sync::OnceLock<FlowColorTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(FlowColorTable::new)
    }

    /// Builds the table (about 400 000 wheel evaluations, ~20 ms, once). On the calling
    /// thread alone, so that a recording thread at the lowest priority builds it in time
    /// the run leaves idle.
    pub fn new() -> Self {
        let grid: Vec<[f32; 2]> = (0..SIDE * SIDE)
            .map(|i| {
                let (x, y) = (i % SIDE, i / SIDE);
                let v = [
                    x as f32 / CELLS_PER_UNIT - RANGE,
                    y as f32 / CELLS_PER_UNIT - RANGE,
                ];
                // The wheel darkens abruptly beyond radius 1; cells just outside the
                // circle take the rim's colour, so that vectors of length <= 1 (all of
                // them at a pair's own scale) rounded outwards are not darkened.
                let r = v[0].hypot(v[1]);
                if r > 1.0 && r < 1.0 + 2.0 / CELLS_PER_UNIT {
                    [v[0] / r, v[1] / r]
                } else {
                    v
                }
            })
            .collect();
        let grid = Plane {
            width: SIDE,
            height: SIDE,
            data: grid,
        };
        Self {
            colors: flow_to_color(&grid, Some(1.0)).data,
        }
    }

    #[inline]
    fn color(&self, f: &[f32; 2], inv_max: f32) -> [u8; 3] {
        if !is_known(f) {
            return [0, 0, 0];
        }
        let (mut x, mut y) = (f[0] * inv_max, f[1] * inv_max);
        if x.abs() > LONGEST || y.abs() > LONGEST {
            let r = x.hypot(y);
            if r > LONGEST {
                x *= LONGEST / r;
                y *= LONGEST / r;
            }
        }
        // Both are ≥ 0 here (|x|, |y| ≤ LONGEST < RANGE): + 0.5 and truncation round.
        let ix = ((x + RANGE) * CELLS_PER_UNIT + 0.5) as usize;
        let iy = ((y + RANGE) * CELLS_PER_UNIT + 0.5) as usize;
        self.colors[iy.min(SIDE - 1) * SIDE + ix.min(SIDE - 1)]
    }

    /// A flow as a colour-wheel picture saturating at `max_magnitude_px`.
    pub fn picture(&self, flow: &FlowField, max_magnitude_px: f32) -> ColorImage {
        let inv_max = if max_magnitude_px.is_finite() && max_magnitude_px > 0.0 {
            1.0 / max_magnitude_px
        } else {
            1.0
        };
        // One pass into a buffer sized up front.
        let mut data = vec![[0u8; 3]; flow.data.len()];
        for (out, f) in data.iter_mut().zip(&flow.data) {
            *out = self.color(f, inv_max);
        }
        Plane {
            width: flow.width,
            height: flow.height,
            data,
        }
    }
}

/// The RGB bytes of an owned colour image, row-major, in its own allocation (no copy).
pub fn into_rgb_bytes(img: ColorImage) -> Vec<u8> {
    bytemuck::allocation::cast_vec(img.data)
}

/// The RGB bytes of a colour image, row-major (one copy).
pub fn rgb_bytes(img: &ColorImage) -> Vec<u8> {
    img.data.as_flattened().to_vec()
}

/// JPEG of a colour image at `quality` (1-100), baseline, chroma at full resolution
/// (4:4:4: the overlay's red and blue edges stay where the mask's are). jpeg-encoder's
/// scalar code: 5.8 ms for a 640×480 frame where `image`'s encoder took 9.0 ms, the same
/// size and quantisation; its SIMD path is not used, as it gives other bytes on a CPU
/// without AVX2 and the output must be the same everywhere.
pub fn encode_jpeg(img: &ColorImage, quality: u8) -> Result<Vec<u8>, String> {
    let too_big = || format!("{}×{} is too large for JPEG", img.width, img.height);
    let w = u16::try_from(img.width).map_err(|_| too_big())?;
    let h = u16::try_from(img.height).map_err(|_| too_big())?;
    let mut out = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_4_4);
    encoder
        .encode(img.data.as_flattened(), w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigidity_maps_to_two_defined_classes() {
        // Every mask value must land on one of the two annotated classes, split at the
        // same threshold the refinement uses.
        let mask = Mask::from_vec(4, 1, vec![0, 127, 128, 255]).unwrap();
        let c = rigidity_classes(&mask);
        assert_eq!(
            c.data,
            vec![MOVING_CLASS, MOVING_CLASS, RIGID_CLASS, RIGID_CLASS]
        );
        let ids: Vec<u8> = RIGIDITY_CLASSES.iter().map(|c| c.0).collect();
        assert_eq!(ids, vec![MOVING_CLASS, RIGID_CLASS]);
        assert!(!ids.contains(&0), "class 0 is drawn transparent by Rerun");
    }

    #[test]
    fn the_three_flows_share_the_largest_magnitude() {
        // One scale per pair: the largest known vector of any of the flows, ignoring NaN
        // and the Middlebury "unknown" marker.
        let a = FlowField::from_vec(2, 1, vec![[3.0, 4.0], [f32::NAN, 0.0]]).unwrap();
        let b = FlowField::from_vec(2, 1, vec![[0.0, 6.0], [2e9, 0.0]]).unwrap();
        assert_eq!(flow_scale(&[&a, &b]), 6.0);
        let zero = FlowField::filled(2, 2, [0.0, 0.0]);
        assert_eq!(flow_scale(&[&zero]), 1.0);
        // A flow longer than the running maxima, its largest vector in the vectorised part
        // and unknown ones around it, and one in the remainder.
        let mut long = FlowField::filled(7, 5, [1.0, 1.0]);
        long.data[3] = [f32::NAN, 50.0];
        long.data[4] = [0.0, -7.0];
        long.data[5] = [f32::INFINITY, 0.0];
        assert_eq!(flow_scale(&[&long]), 7.0);
        long.data[34] = [-8.0, 0.0];
        assert_eq!(flow_scale(&[&long]), 8.0);
        // At that scale a 6 px rightward vector is the wheel's pure red; 3 px is half-way
        // to white.
        let p = flow_picture(
            &FlowField::from_vec(2, 1, vec![[6.0, 0.0], [3.0, 0.0]]).unwrap(),
            6.0,
        );
        assert_eq!(p.data[0], [255, 0, 0]);
        assert_eq!(p.data[1], [255, 127, 127]);
    }

    #[test]
    fn the_table_gives_the_wheel_colours_within_two_levels() {
        // Vectors from the centre to far outside the unit circle, at every angle, plus
        // NaN: the table's colour is the exact wheel colour within 2 levels per channel
        // (except just outside radius 1, which a pair's own scale never produces).
        let mut data = Vec::new();
        for i in 0..4000 {
            let a = i as f32 * 0.0157;
            let r = (i % 97) as f32 * 0.05; // 0 .. 4.8 × the scale
            let v = [r * a.cos(), r * a.sin()];
            // Two discontinuities of the wheel itself, where rounding may cross them:
            // the darkening at radius 1 and the seam of pure rightward flow.
            let seam = v[0] > 0.0 && v[1].abs() < 1.0 / 256.0;
            if (r > 0.999 && r < 1.02) || seam {
                continue;
            }
            data.push([v[0] * 3.0, v[1] * 3.0]);
        }
        data.push([f32::NAN, 1.0]);
        let flow = FlowField::from_vec(data.len(), 1, data).unwrap();
        let exact = flow_picture(&flow, 3.0);
        let fast = FlowColorTable::new().picture(&flow, 3.0);
        let worst = exact
            .data
            .iter()
            .zip(&fast.data)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)))
            .max()
            .unwrap();
        assert!(worst <= 2, "worst channel difference {worst}");
        assert_eq!(*fast.data.last().unwrap(), [0, 0, 0]);
    }

    #[test]
    fn subsampling_takes_block_centres_and_keeps_values() {
        // Depth and masks are sampled, never averaged (no depth between a foreground and
        // a background pixel); a 5×3 plane at scale 2 is 2×1, from pixels (1,1) and (3,1).
        let p = Plane::from_vec(5, 3, (0..15u8).collect()).unwrap();
        let s = subsample(&p, 2);
        assert_eq!((s.width, s.height), (2, 1));
        assert_eq!(s.data, vec![6, 8]);
        // At full size the plane itself is used, not a copy.
        assert!(matches!(subsample(&p, 1), Cow::Borrowed(b) if std::ptr::eq(b, &p)));
        assert_eq!(scaled_size(3, 2, 8), (1, 1));
    }

    #[test]
    fn colour_downscaling_averages_blocks() {
        // A 2×2 block of 0 and 255 halves averages to the rounded mean 128.
        let img = ColorImage::from_vec(
            2,
            2,
            vec![[0, 0, 0], [255, 255, 255], [0, 10, 20], [255, 255, 255]],
        )
        .unwrap();
        let d = downscale_color(&img, 2);
        assert_eq!((d.width, d.height), (1, 1));
        assert_eq!(d.data[0], [128, 130, 133]);
    }

    #[test]
    fn scaled_intrinsics_follow_the_pixel_grid() {
        // Halving 640×480 with the centre at 319.5 puts it at 159.5 of 320×240.
        let k = scaled_intrinsics(&Intrinsics::new(525.0, 525.0, 319.5, 239.5), 2);
        assert!((k.fx - 262.5).abs() < 1e-12 && (k.cx - 159.5).abs() < 1e-12);
        assert!((k.cy - 119.5).abs() < 1e-12);
    }

    #[test]
    fn jpeg_round_trips_closely() {
        // A smooth gradient encoded at quality 90 decodes within a few levels.
        let data = (0..16 * 16)
            .map(|i| [(i % 16 * 16) as u8, (i / 16 * 16) as u8, 128])
            .collect();
        let img = ColorImage::from_vec(16, 16, data).unwrap();
        let bytes = encode_jpeg(&img, 90).unwrap();
        assert_eq!(&bytes[..2], &[0xFF, 0xD8], "JPEG SOI marker");
        let back = image::load_from_memory(&bytes).unwrap().to_rgb8();
        let worst = back
            .pixels()
            .zip(&img.data)
            .flat_map(|(a, b)| a.0.iter().zip(b).map(|(x, y)| x.abs_diff(*y)))
            .max()
            .unwrap();
        assert!(worst <= 12, "worst error {worst}");
    }
}
