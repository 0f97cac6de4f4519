//! The RTN input encoding (paper section 4.1): each RGB-D frame becomes six channels
//! `[(u−cx)/fx, (v−cy)/fy, 1/d, r, g, b]` at the network's input size, and a pair is the
//! 12-channel concatenation (frame t first).
//!
//! - The images are resized to the network size (colour: area average of bilinear
//!   samples; depth: nearest sample, so invalid pixels never blend with valid ones) and
//!   the intrinsics are scaled with the same pixel-centre convention
//!   ([`Intrinsics::scaled`]), so u, v are the network pixel's coordinates.
//! - `1/d` is clamped to [1e-4, 10] (1/m); invalid depth (0) gives 1/0 = ∞ → 10, as the
//!   authors' code does by clamping the raw inverse.
//! - Colour is normalised as in the authors' `run_inference.py`: `(c/255 − mean)/std`
//!   with mean (0.4914, 0.4822, 0.4465) and std (0.2023, 0.1994, 0.2010) for r, g, b.

use candle_core::{Device, Tensor};

use super::RtnError;
use crate::camera::Intrinsics;
use crate::frame::{ColorImage, DepthImage};

/// Smallest inverse depth of the encoding, 1/m.
pub const MIN_INVERSE_DEPTH: f32 = 1e-4;
/// Largest inverse depth of the encoding (also used for invalid depth), 1/m.
pub const MAX_INVERSE_DEPTH: f32 = 10.0;
/// Per-channel colour mean (of c/255) subtracted by the encoding.
pub const RGB_MEAN: [f32; 3] = [0.4914, 0.4822, 0.4465];
/// Per-channel colour standard deviation the encoding divides by.
pub const RGB_STD: [f32; 3] = [0.2023, 0.1994, 0.2010];
/// Channels per frame.
pub const FRAME_CHANNELS: usize = 6;

/// One frame's six encoded channels, channel-major (`[c][y][x]`), at the network size.
#[derive(Clone, Debug, PartialEq)]
pub struct EncodedFrame {
    /// Network width.
    pub width: usize,
    /// Network height.
    pub height: usize,
    /// `6 * width * height` values.
    pub data: Vec<f32>,
}

/// A pair's 12 channels as a `[1, 12, height, width]` tensor, frame t first.
#[derive(Clone, Debug)]
pub struct EncodedPair {
    /// The input tensor.
    pub input: Tensor,
}

/// Inverse depth of the encoding for a depth in metres (0 = invalid → the clamp max).
#[inline]
pub fn encoded_inverse_depth(depth_m: f32) -> f32 {
    if depth_m > 0.0 && depth_m.is_finite() {
        (1.0 / depth_m).clamp(MIN_INVERSE_DEPTH, MAX_INVERSE_DEPTH)
    } else {
        MAX_INVERSE_DEPTH
    }
}

/// Encodes one frame at `width × height` (intrinsics given at the image's own size).
pub fn encode_frame(
    color: &ColorImage,
    depth_m: &DepthImage,
    intrinsics: &Intrinsics,
    width: usize,
    height: usize,
) -> Result<EncodedFrame, RtnError> {
    let (w0, h0) = (color.width, color.height);
    if w0 == 0 || h0 == 0 || color.data.len() != w0 * h0 {
        return Err(RtnError::InvalidInput(
            "empty or malformed colour image".into(),
        ));
    }
    if depth_m.width != w0 || depth_m.height != h0 || depth_m.data.len() != w0 * h0 {
        return Err(RtnError::InvalidInput(format!(
            "depth {}x{} does not match colour {w0}x{h0}",
            depth_m.width, depth_m.height
        )));
    }
    if width == 0 || height == 0 {
        return Err(RtnError::InvalidInput("zero network size".into()));
    }
    if !intrinsics.is_valid() {
        return Err(RtnError::InvalidInput("invalid intrinsics".into()));
    }
    let sx = width as f64 / w0 as f64;
    let sy = height as f64 / h0 as f64;
    let k = intrinsics.scaled(sx, sy);
    let plane = width * height;
    let mut data = vec![0f32; FRAME_CHANNELS * plane];
    // The colour area average of bilinear samples is separable: per network column (and
    // row) a short list of source columns (rows) with weights. A vertical pass gives one
    // row of column sums, a horizontal pass the network row.
    let col_taps = area_taps(width, w0);
    let row_taps = area_taps(height, h0);
    let mut vertical = vec![[0f64; 3]; w0];
    for (y, taps) in row_taps.iter().enumerate() {
        vertical.fill([0.0; 3]);
        for &(src_y, wy) in taps {
            for (acc, px) in vertical.iter_mut().zip(color.row(src_y)) {
                for ch in 0..3 {
                    acc[ch] += wy * px[ch] as f64;
                }
            }
        }
        let depth_row = depth_m.row(nearest_source(y, sy, h0));
        for x in 0..width {
            let i = y * width + x;
            data[i] = ((x as f64 - k.cx) / k.fx) as f32;
            data[plane + i] = ((y as f64 - k.cy) / k.fy) as f32;
            data[2 * plane + i] = encoded_inverse_depth(depth_row[nearest_source(x, sx, w0)]);
            let mut rgb = [0f64; 3];
            for &(src_x, wx) in &col_taps[x] {
                for ch in 0..3 {
                    rgb[ch] += wx * vertical[src_x][ch];
                }
            }
            for ch in 0..3 {
                let v = (rgb[ch] / 255.0) as f32;
                data[(3 + ch) * plane + i] = (v - RGB_MEAN[ch]) / RGB_STD[ch];
            }
        }
    }
    Ok(EncodedFrame {
        width,
        height,
        data,
    })
}

/// The source pixel (of `n0`) nearest the centre of network pixel `i` at scale `s`.
fn nearest_source(i: usize, s: f64, n0: usize) -> usize {
    ((i as f64 + 0.5) / s).floor().clamp(0.0, (n0 - 1) as f64) as usize
}

/// Per network pixel along one axis (`n` of them over `n0` source pixels), the source
/// pixels and weights of the mean of `ceil(n0 / n)` bilinear samples spread evenly over
/// its footprint (pixel-centre convention; one sample when upsampling). Weights sum to 1.
fn area_taps(n: usize, n0: usize) -> Vec<Vec<(usize, f64)>> {
    let s = n as f64 / n0 as f64;
    let samples = (1.0 / s).ceil().max(1.0) as usize;
    (0..n)
        .map(|i| {
            let mut taps: Vec<(usize, f64)> = Vec::with_capacity(samples + 1);
            let mut add = |j: usize, w: f64| match taps.iter_mut().find(|t| t.0 == j) {
                Some(t) => t.1 += w,
                None => taps.push((j, w)),
            };
            for k in 0..samples {
                let f = ((i as f64 + (k as f64 + 0.5) / samples as f64) / s - 0.5)
                    .clamp(0.0, (n0 - 1) as f64);
                let j0 = f.floor() as usize;
                let a = f - j0 as f64;
                add(j0, (1.0 - a) / samples as f64);
                if a > 0.0 {
                    add((j0 + 1).min(n0 - 1), a / samples as f64);
                }
            }
            taps
        })
        .collect()
}

/// Concatenates encoded frames pairwise (`first`, `second`) into a `[B, 12, H, W]`
/// tensor; every frame must have the same size.
pub fn stack_pairs(pairs: &[(&EncodedFrame, &EncodedFrame)]) -> Result<Tensor, RtnError> {
    let Some((f, _)) = pairs.first() else {
        return Err(RtnError::InvalidInput("no pairs to stack".into()));
    };
    let (w, h) = (f.width, f.height);
    let mut data = Vec::with_capacity(pairs.len() * 2 * FRAME_CHANNELS * w * h);
    for (a, b) in pairs {
        for e in [a, b] {
            if e.width != w || e.height != h || e.data.len() != FRAME_CHANNELS * w * h {
                return Err(RtnError::InvalidInput(
                    "encoded frames differ in size".into(),
                ));
            }
            data.extend_from_slice(&e.data);
        }
    }
    Ok(Tensor::from_vec(
        data,
        (pairs.len(), 2 * FRAME_CHANNELS, h, w),
        &Device::Cpu,
    )?)
}

/// The paper's 12-channel input `[1, 12, height, width]` of a pair (frame t first),
/// resized to `width × height` with the intrinsics scaled to match.
pub fn encode_input(
    color0: &ColorImage,
    depth0_m: &DepthImage,
    color1: &ColorImage,
    depth1_m: &DepthImage,
    intrinsics: &Intrinsics,
    width: usize,
    height: usize,
) -> Result<Tensor, RtnError> {
    if (color0.width, color0.height) != (color1.width, color1.height) {
        return Err(RtnError::InvalidInput(
            "the two frames differ in size".into(),
        ));
    }
    let e0 = encode_frame(color0, depth0_m, intrinsics, width, height)?;
    let e1 = encode_frame(color1, depth1_m, intrinsics, width, height)?;
    stack_pairs(&[(&e0, &e1)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    #[test]
    fn encoding_values_on_a_hand_made_frame() {
        // Proves the channel layout and values at native size: normalised pixel
        // coordinates, clamped inverse depth (invalid → 10, far → 1e-4), normalised rgb.
        let k = Intrinsics::new(2.0, 4.0, 1.0, 0.5);
        let color = Plane::from_vec(
            2,
            2,
            vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]],
        )
        .unwrap();
        let depth = Plane::from_vec(2, 2, vec![2.0, 0.0, 0.05, 1e5]).unwrap();
        let t = encode_input(&color, &depth, &color, &depth, &k, 2, 2).unwrap();
        assert_eq!(t.dims(), &[1, 12, 2, 2]);
        let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        let ch = |c: usize| &v[c * 4..c * 4 + 4];
        assert_eq!(ch(0), &[-0.5, 0.0, -0.5, 0.0]); // (u − 1)/2
        assert_eq!(ch(1), &[-0.125, -0.125, 0.125, 0.125]); // (v − 0.5)/4
        assert_eq!(ch(2), &[0.5, 10.0, 10.0, 1e-4]); // 1/d clamped, invalid → 10
        let r_of_red = (1.0 - RGB_MEAN[0]) / RGB_STD[0];
        assert!((ch(3)[0] - r_of_red).abs() < 1e-6);
        let g_of_red = (0.0 - RGB_MEAN[1]) / RGB_STD[1];
        assert!((ch(4)[0] - g_of_red).abs() < 1e-6);
        // Frame t+1 repeats the layout in channels 6..12.
        assert_eq!(&v[..24], &v[24..]);
    }

    #[test]
    fn resized_coordinates_follow_scaled_intrinsics() {
        // Proves that halving the size keeps the normalised coordinates of the network
        // pixel consistent with the original camera: the network pixel x' covers source
        // pixels 2x', 2x'+1, whose centre is 2x'+0.5 in source pixels.
        let k = Intrinsics::new(100.0, 100.0, 3.5, 1.5);
        let color = Plane::filled(8, 4, [10u8, 20, 30]);
        let depth = Plane::filled(8, 4, 4.0f32);
        let e = encode_frame(&color, &depth, &k, 4, 2).unwrap();
        for x in 0..4 {
            let expected = ((2 * x) as f64 + 0.5 - 3.5) / 100.0;
            assert!((e.data[x] as f64 - expected).abs() < 1e-6, "{x}");
        }
        assert!(e.data[16..24].iter().all(|&d| (d - 0.25).abs() < 1e-7));
        let r = (10.0 / 255.0 - RGB_MEAN[0]) / RGB_STD[0];
        assert!((e.data[24] - r).abs() < 1e-5);
    }

    /// The colour encoding written out directly: the mean of `nx × ny` bilinear samples
    /// per network pixel, as the training code and the paper's resize define it.
    fn direct_rgb(color: &ColorImage, x: usize, y: usize, width: usize, height: usize) -> [f64; 3] {
        let (w0, h0) = (color.width, color.height);
        let (sx, sy) = (width as f64 / w0 as f64, height as f64 / h0 as f64);
        let nx = (1.0 / sx).ceil().max(1.0) as usize;
        let ny = (1.0 / sy).ceil().max(1.0) as usize;
        let mut rgb = [0f64; 3];
        for j in 0..ny {
            for i in 0..nx {
                let fx = ((x as f64 + (i as f64 + 0.5) / nx as f64) / sx - 0.5)
                    .clamp(0.0, (w0 - 1) as f64);
                let fy = ((y as f64 + (j as f64 + 0.5) / ny as f64) / sy - 0.5)
                    .clamp(0.0, (h0 - 1) as f64);
                let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w0 - 1), (y0 + 1).min(h0 - 1));
                let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
                for (ch, v) in rgb.iter_mut().enumerate() {
                    let p = |xx: usize, yy: usize| color.at(xx, yy)[ch] as f64;
                    *v += (1.0 - ay) * ((1.0 - ax) * p(x0, y0) + ax * p(x1, y0))
                        + ay * ((1.0 - ax) * p(x0, y1) + ax * p(x1, y1));
                }
            }
        }
        rgb.map(|v| v / (nx * ny) as f64)
    }

    #[test]
    fn separable_resize_equals_the_mean_of_bilinear_samples() {
        // Proves the fast separable colour resize computes the definition (the mean of
        // bilinear samples over each network pixel's footprint) for an integer ratio
        // (640→128), a fractional one (50→16) and upsampling (10→16), to 1e-4 of a
        // normalised unit (0.005 of a grey level).
        let k = Intrinsics::new(100.0, 100.0, 20.0, 15.0);
        for (w0, h0, w, h) in [(640, 480, 128, 96), (50, 37, 16, 12), (10, 6, 16, 12)] {
            let mut color = Plane::filled(w0, h0, [0u8; 3]);
            for y in 0..h0 {
                for x in 0..w0 {
                    *color.at_mut(x, y) = [
                        (x * 37 % 251) as u8,
                        (y * 53 % 241) as u8,
                        ((x * y) % 239) as u8,
                    ];
                }
            }
            let depth = Plane::filled(w0, h0, 2.0f32);
            let e = encode_frame(&color, &depth, &k, w, h).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let rgb = direct_rgb(&color, x, y, w, h);
                    for ch in 0..3 {
                        let want = ((rgb[ch] / 255.0) as f32 - RGB_MEAN[ch]) / RGB_STD[ch];
                        let got = e.data[(3 + ch) * w * h + y * w + x];
                        assert!((got - want).abs() < 1e-4, "{w0}->{w} ({x},{y}) ch {ch}");
                    }
                }
            }
        }
    }

    #[test]
    fn mismatched_inputs_are_errors() {
        // Proves bad sizes are reported, not panics.
        let k = Intrinsics::new(1.0, 1.0, 0.0, 0.0);
        let c = Plane::filled(4, 4, [0u8; 3]);
        let d = Plane::filled(3, 4, 1.0f32);
        assert!(encode_frame(&c, &d, &k, 4, 4).is_err());
        let d = Plane::filled(4, 4, 1.0f32);
        assert!(encode_frame(&c, &d, &k, 0, 4).is_err());
    }
}
