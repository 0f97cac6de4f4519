//! Grayscale planes and the resampling and derivative filters the DIS pipeline is built
//! from, with the conventions of OpenCV's `cvtColor`, `resize` (INTER_AREA and
//! INTER_LINEAR), `spatialGradient` and `Sobel` that its `DISOpticalFlow` relies on, so
//! that our flow matches OpenCV's (Kroeger et al., ECCV 2016, section 2: image pyramid
//! and image gradients).

use super::par::{build_rows, use_parallel};
use crate::frame::{ColorImage, Plane};

/// 8-bit grayscale image.
pub(crate) type GrayImage = Plane<u8>;

/// BT.601 luma with 15-bit fixed-point weights (0.299, 0.587, 0.114), rounded to nearest:
/// bit-identical to OpenCV's `cvtColor(…, COLOR_RGB2GRAY)` on 8-bit input.
pub(crate) fn to_gray(image: &ColorImage) -> GrayImage {
    const R: u32 = 9798;
    const G: u32 = 19235;
    const B: u32 = 3735;
    const SHIFT: u32 = 15;
    let (w, h) = (image.width, image.height);
    let data = build_rows(h, w, use_parallel(w * h), |y, row| {
        for (out, &[r, g, b]) in row.iter_mut().zip(image.row(y)) {
            // The weights sum to 2^15, so the result fits a u8.
            *out = ((u32::from(r) * R + u32::from(g) * G + u32::from(b) * B + (1 << (SHIFT - 1)))
                >> SHIFT) as u8;
        }
    });
    Plane {
        width: w,
        height: h,
        data,
    }
}

/// `x.floor()` without a libm call (the baseline x86-64 target has no SSE4.1 `roundps`):
/// exact for |x| < 2^31; larger values saturate and NaN gives 0, as `as i32` does.
#[inline(always)]
pub(crate) fn floor_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// `round_ties_even(sum / area)` in integers (OpenCV's rounding of an exact mean).
#[inline(always)]
fn round_mean(sum: u32, area: u32) -> u8 {
    let (q, r) = (sum / area, sum % area);
    let up = 2 * r > area || (2 * r == area && q & 1 == 1);
    (q + u32::from(up)).min(255) as u8
}

/// Area-weighted downsampling (OpenCV's INTER_AREA for a shrinking resize): each output
/// pixel is the mean of the source area it covers, partial pixels weighted by overlap.
/// Integer ratios use integer sums with OpenCV's rounding (2x2: `(s + 2) >> 2`; other
/// integer ratios: round-half-even of `s / area`).
pub(crate) fn resize_area(src: &GrayImage, width: usize, height: usize) -> GrayImage {
    let (sw, sh) = (src.width, src.height);
    if (sw, sh) == (width, height) {
        return src.clone();
    }
    let parallel = use_parallel(sw * sh);
    let data = if width > 0 && height > 0 && sw % width == 0 && sh % height == 0 {
        let (kx, ky) = (sw / width, sh / height);
        let area = (kx * ky) as u32;
        build_rows(height, width, parallel, |y, out_row| {
            let block = &src.data[y * ky * sw..(y + 1) * ky * sw];
            let put = |out_row: &mut [u8], sums: &mut dyn Iterator<Item = u32>| {
                for (out, sum) in out_row.iter_mut().zip(sums) {
                    *out = if area == 4 {
                        ((sum + 2) >> 2) as u8
                    } else {
                        round_mean(sum, area)
                    };
                }
            };
            if ky <= 256 {
                // Column sums fit 16 bits (<= 256 * 255): eight lanes per vector.
                let mut column_sums = vec![0u16; sw];
                for row in block.chunks_exact(sw) {
                    for (s, &v) in column_sums.iter_mut().zip(row) {
                        *s += u16::from(v);
                    }
                }
                let mut sums = column_sums
                    .chunks_exact(kx)
                    .map(|c| c.iter().map(|&v| u32::from(v)).sum());
                put(out_row, &mut sums);
            } else {
                let mut column_sums = vec![0u32; sw];
                for row in block.chunks_exact(sw) {
                    for (s, &v) in column_sums.iter_mut().zip(row) {
                        *s += u32::from(v);
                    }
                }
                let mut sums = column_sums.chunks_exact(kx).map(|c| c.iter().sum());
                put(out_row, &mut sums);
            }
        })
    } else {
        let mut data = vec![0u8; width * height];
        let taps_x = area_taps(sw, width);
        let taps_y = area_taps(sh, height);
        let mut rows = vec![0f32; sh * width];
        for (src_row, out_row) in src.data.chunks(sw).zip(rows.chunks_mut(width)) {
            for (out, taps) in out_row.iter_mut().zip(&taps_x) {
                *out = taps.iter().map(|&(s, w)| w * f32::from(src_row[s])).sum();
            }
        }
        for (out_row, taps) in data.chunks_mut(width).zip(&taps_y) {
            for (x, out) in out_row.iter_mut().enumerate() {
                let v: f32 = taps.iter().map(|&(s, w)| w * rows[s * width + x]).sum();
                *out = v.round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
        data
    };
    Plane {
        width,
        height,
        data,
    }
}

/// For each of `dst` output samples along an axis of `src` samples: the source indices
/// it covers and their weights (overlap / scale, summing to 1).
fn area_taps(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let start = d as f64 * scale;
            let end = ((d + 1) as f64 * scale).min(src as f64);
            let mut taps = Vec::new();
            let mut s = start.floor() as usize;
            while (s as f64) < end && s < src {
                let overlap = (end.min((s + 1) as f64) - start.max(s as f64)).max(0.0);
                if overlap > 1e-9 {
                    taps.push((s, (overlap / scale) as f32));
                }
                s += 1;
            }
            taps
        })
        .collect()
}

/// One output sample of a linear resize: the two source indices and the weight of the
/// second one.
#[derive(Clone, Copy)]
struct LinearTap {
    s0: usize,
    s1: usize,
    a: f32,
}

/// Linear-interpolation taps with OpenCV's INTER_LINEAR pixel-centre mapping
/// `s = (d + 0.5) * src / dst - 0.5`, clamped to the image.
fn linear_taps(src: usize, dst: usize) -> Vec<LinearTap> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor();
            let mut a = f - s;
            if s < 0.0 {
                s = 0.0;
                a = 0.0;
            }
            let mut s0 = s as usize;
            if s0 + 1 >= src {
                s0 = src - 1;
                a = 0.0;
            }
            LinearTap {
                s0,
                s1: (s0 + 1).min(src - 1),
                a,
            }
        })
        .collect()
}

/// Bilinear resize of a flow plane (row-major `sw × sh`) to `dw × dh`, as OpenCV's
/// INTER_LINEAR does it, each component multiplied by `gain` (the scale change of a
/// pyramid step). Source rows are resized horizontally once, then blended per output
/// row.
pub(crate) fn resize_flow(
    src: &[[f32; 2]],
    (sw, sh): (usize, usize),
    (dw, dh): (usize, usize),
    gain: f32,
) -> Vec<[f32; 2]> {
    if (sw, sh) == (dw, dh) {
        return src.iter().map(|f| [f[0] * gain, f[1] * gain]).collect();
    }
    let parallel = use_parallel(dw * dh);
    let tx = linear_taps(sw, dw);
    let ty = linear_taps(sh, dh);
    // Every source row resized horizontally.
    let wide = build_rows(sh, dw, parallel, |y, out| {
        let r = &src[y * sw..(y + 1) * sw];
        for (o, t) in out.iter_mut().zip(&tx) {
            let (a, b) = (r[t.s0], r[t.s1]);
            *o = [
                a[0] * (1.0 - t.a) + b[0] * t.a,
                a[1] * (1.0 - t.a) + b[1] * t.a,
            ];
        }
    });
    build_rows(dh, dw, parallel, |y, row| {
        let t = ty[y];
        let top = wide[t.s0 * dw..(t.s0 + 1) * dw].as_flattened();
        let bottom = wide[t.s1 * dw..(t.s1 + 1) * dw].as_flattened();
        for ((o, &a), &b) in row.as_flattened_mut().iter_mut().zip(top).zip(bottom) {
            *o = (a * (1.0 - t.a) + b * t.a) * gain;
        }
    })
}

/// 3x3 Sobel derivatives `(d/dx, d/dy)` of an 8-bit image with reflect-101 borders, as
/// OpenCV's `spatialGradient` (unnormalised: 8 × the central-difference slope). Stored
/// as `f32` (exact) for the patch-search inner loops, and as `i32` for exact sums.
pub(crate) fn sobel3(src: &GrayImage) -> (Vec<i32>, Vec<i32>) {
    let (w, h) = (src.width, src.height);
    let mut gx = vec![0i32; w * h];
    let mut gy = vec![0i32; w * h];
    let reflect = |i: isize, n: usize| -> usize {
        if n == 1 {
            0
        } else if i < 0 {
            (-i) as usize
        } else if i as usize >= n {
            2 * n - 2 - i as usize
        } else {
            i as usize
        }
    };
    let cols: Vec<[usize; 3]> = (0..w as isize)
        .map(|x| [reflect(x - 1, w), x as usize, reflect(x + 1, w)])
        .collect();
    for y in 0..h {
        let yi = y as isize;
        let rm = src.row(reflect(yi - 1, h));
        let r0 = src.row(y);
        let rp = src.row(reflect(yi + 1, h));
        let p = |r: &[u8], i: usize| i32::from(r[i]);
        for (x, &[l, c, r]) in cols.iter().enumerate() {
            gx[y * w + x] =
                (p(rm, r) - p(rm, l)) + 2 * (p(r0, r) - p(r0, l)) + (p(rp, r) - p(rp, l));
            gy[y * w + x] =
                (p(rp, l) - p(rm, l)) + 2 * (p(rp, c) - p(rm, c)) + (p(rp, r) - p(rm, r));
        }
    }
    (gx, gy)
}

/// The image as `f32`, surrounded by `border` replicated pixels on every side
/// (OpenCV's `copyMakeBorder(…, BORDER_REPLICATE)`); returns the data and its width.
pub(crate) fn pad_replicate(src: &GrayImage, border: usize) -> (Vec<f32>, usize) {
    let (w, h) = (src.width, src.height);
    let pw = w + 2 * border;
    let mut out = Vec::with_capacity(pw * (h + 2 * border));
    for py in 0..h + 2 * border {
        let row = src.row(py.saturating_sub(border).min(h - 1));
        let (first, last) = (f32::from(row[0]), f32::from(row[w - 1]));
        out.extend(std::iter::repeat_n(first, border));
        out.extend(row.iter().map(|&v| f32::from(v)));
        out.extend(std::iter::repeat_n(last, border));
    }
    (out, pw)
}

/// Frames 0 and 1 of one pyramid scale as the patch search and the densification read
/// them: frame 0 as `f32`, frame 1 as `f32` with a replicated border.
pub(crate) struct ScaleFrames {
    /// Columns.
    pub w: usize,
    /// Rows.
    pub h: usize,
    /// Frame 0, row-major `w × h`.
    pub i0: Vec<f32>,
    /// Frame 1 with `border` replicated pixels on every side.
    pub i1: Vec<f32>,
    /// Row length of `i1`.
    pub i1_width: usize,
    /// Border of `i1`, pixels.
    pub border: usize,
}

impl ScaleFrames {
    /// Converts a frame pair of one scale (same size).
    pub fn new(i0: &GrayImage, i1: &GrayImage, border: usize) -> Self {
        let (data, i1_width) = pad_replicate(i1, border);
        Self {
            w: i0.width,
            h: i0.height,
            i0: i0.data.iter().map(|&v| f32::from(v)).collect(),
            i1: data,
            i1_width,
            border,
        }
    }

    /// Row `y` of frame 1, without the border.
    #[inline]
    pub fn i1_row(&self, y: usize) -> &[f32] {
        let start = (y + self.border) * self.i1_width + self.border;
        &self.i1[start..start + self.w]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_matches_std_and_rounding_is_half_even() {
        // Proves the libm-free floor and the integer round-half-even mean.
        for x in [-2.5f32, -1.0, -0.25, 0.0, 0.75, 3.0, 1e6 + 0.5] {
            assert_eq!(floor_f32(x), x.floor(), "{x}");
        }
        assert_eq!(
            (round_mean(24, 16), round_mean(40, 16), round_mean(41, 16)),
            (2, 2, 3)
        );
        assert_eq!(round_mean(8, 16), 0);
    }

    #[test]
    fn gray_uses_bt601_weights() {
        // Proves the weights and rounding: pure channels map to round(255 * weight).
        let img = Plane::from_vec(
            4,
            1,
            vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]],
        )
        .unwrap();
        assert_eq!(to_gray(&img).data, vec![76, 150, 29, 255]);
    }

    #[test]
    fn area_resize_averages_boxes_and_fractional_areas() {
        // Proves the 2x2 box mean with OpenCV's rounding, and that a non-integer ratio
        // keeps a constant image constant and weights partial pixels by overlap.
        let src = Plane::from_vec(4, 2, vec![0, 1, 10, 20, 1, 1, 30, 40]).unwrap();
        let half = resize_area(&src, 2, 1);
        assert_eq!(half.data, vec![1, 25]); // (0+1+1+1+2)>>2 = 1, (100+2)>>2 = 25
        let flat = Plane::filled(5, 5, 77u8);
        assert!(resize_area(&flat, 2, 2).data.iter().all(|&v| v == 77));
        // 3 -> 2: output 0 covers src 0 fully and half of src 1.
        let ramp = Plane::from_vec(3, 1, vec![0, 90, 180]).unwrap();
        assert_eq!(resize_area(&ramp, 2, 1).data, vec![30, 150]);
    }

    #[test]
    fn linear_resize_doubles_with_pixel_centre_mapping() {
        // Proves the (d + 0.5) * s - 0.5 mapping: doubling [0, 4] gives 0, 1, 3, 4
        // (times the gain 2 here).
        // The gain scales both components.
        let out = resize_flow(&[[0.0, 1.0], [4.0, 1.0]], (2, 1), (4, 1), 2.0);
        let u: Vec<f32> = out.iter().map(|f| f[0]).collect();
        assert_eq!(u, vec![0.0, 2.0, 6.0, 8.0]);
        assert!(out.iter().all(|f| f[1] == 2.0));
        let same = resize_flow(&[[1.0, 2.0]; 3], (3, 1), (3, 1), 1.0);
        assert_eq!(same, vec![[1.0, 2.0]; 3]);
    }

    #[test]
    fn sobel_of_a_ramp_is_eight_times_its_slope() {
        // Proves the unnormalised 3x3 Sobel scale and the reflect-101 border (zero
        // derivative across the border of a ramp's end column).
        let data: Vec<u8> = (0..5).flat_map(|_| (0..6).map(|x| 3 * x as u8)).collect();
        let img = Plane::from_vec(6, 5, data).unwrap();
        let (gx, gy) = sobel3(&img);
        assert_eq!(gx[2 * 6 + 2], 24);
        assert_eq!(gx[2 * 6], 0);
        assert!(gy.iter().all(|&v| v == 0));
    }

    #[test]
    fn replicate_padding_copies_edge_pixels() {
        // Proves the border repeats the nearest edge pixel.
        let img = Plane::from_vec(2, 1, vec![5u8, 9]).unwrap();
        let (p, pw) = pad_replicate(&img, 2);
        assert_eq!(pw, 6);
        assert_eq!(&p[..6], &[5.0, 5.0, 5.0, 9.0, 9.0, 9.0]);
        assert_eq!(p.len(), 6 * 5);
    }
}
