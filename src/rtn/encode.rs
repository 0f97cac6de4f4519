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
    // Sub-samples per axis for the colour area average (1 when upsampling).
    let nx = (1.0 / sx).ceil().max(1.0) as usize;
    let ny = (1.0 / sy).ceil().max(1.0) as usize;
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            data[i] = ((x as f64 - k.cx) / k.fx) as f32;
            data[plane + i] = ((y as f64 - k.cy) / k.fy) as f32;
            // Nearest source pixel of the network pixel's centre.
            let src_x = ((x as f64 + 0.5) / sx).floor().clamp(0.0, (w0 - 1) as f64) as usize;
            let src_y = ((y as f64 + 0.5) / sy).floor().clamp(0.0, (h0 - 1) as f64) as usize;
            data[2 * plane + i] = encoded_inverse_depth(*depth_m.at(src_x, src_y));
            let mut rgb = [0f64; 3];
            for j in 0..ny {
                for i2 in 0..nx {
                    // Source coordinates of the sub-sample centre (pixel-centre convention).
                    let fx = (x as f64 + (i2 as f64 + 0.5) / nx as f64) / sx - 0.5;
                    let fy = (y as f64 + (j as f64 + 0.5) / ny as f64) / sy - 0.5;
                    let c = bilinear_rgb(color, fx, fy);
                    for ch in 0..3 {
                        rgb[ch] += c[ch];
                    }
                }
            }
            let n = (nx * ny) as f64;
            for ch in 0..3 {
                let v = (rgb[ch] / n / 255.0) as f32;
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

/// Bilinear colour sample at source coordinates (clamped to the image).
fn bilinear_rgb(img: &ColorImage, x: f64, y: f64) -> [f64; 3] {
    let x = x.clamp(0.0, (img.width - 1) as f64);
    let y = y.clamp(0.0, (img.height - 1) as f64);
    let x0 = x.floor() as usize;
    let y0 = y.floor() as usize;
    let x1 = (x0 + 1).min(img.width - 1);
    let y1 = (y0 + 1).min(img.height - 1);
    let ax = x - x0 as f64;
    let ay = y - y0 as f64;
    let mut out = [0f64; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let p = |xx: usize, yy: usize| img.at(xx, yy)[ch] as f64;
        *o = (1.0 - ay) * ((1.0 - ax) * p(x0, y0) + ax * p(x1, y0))
            + ay * ((1.0 - ax) * p(x0, y1) + ax * p(x1, y1));
    }
    out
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
