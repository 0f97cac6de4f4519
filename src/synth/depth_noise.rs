//! A structured-light depth sensor model (Kinect v1 / RealSense-like), applied to the
//! exact rendered depth when `SynthConfig::depth_noise` is on, so that networks trained
//! on synthetic data meet the holes and noise of real logs (the paper tests on TUM
//! Kinect sequences, section 6.2).
//!
//! - Axial noise `σ_z = 1.2 mm + 1.9 mm · (z − 0.4 m)²` (Nguyen, Izadi, Lovell,
//!   "Modeling Kinect sensor noise", 3DIMPVT 2012).
//! - Quantisation in disparity to 1/8 pixel for a 7.5 cm baseline and a 580 px focal
//!   length, so the depth step grows with depth² (about 1 cm at 2 m; Khoshelham and
//!   Elberink, "Accuracy and resolution of Kinect depth data", Sensors 2012).
//! - Holes: outside the working range, at grazing angles, in the projector's shadow
//!   beside foreground edges (width `f · b · (1/z_near − 1/z_far)` pixels), randomly at
//!   depth discontinuities, and a few random blobs and speckles.

use crate::frame::DepthImage;

/// Nearest measurable depth, metres.
pub(crate) const MIN_RANGE_M: f64 = 0.4;
/// Farthest measurable depth, metres.
pub(crate) const MAX_RANGE_M: f64 = 8.0;
/// Projector-camera baseline, metres (the projector sits at +x).
const BASELINE_M: f64 = 0.075;
/// Focal length of the sensor's own IR camera, pixels (quantisation is physical).
const SENSOR_FOCAL_PX: f64 = 580.0;
/// Disparity sub-pixel steps per pixel.
const SUBPIXEL: f64 = 8.0;
/// cos of the angle beyond which no depth is returned.
const COS_NO_RETURN: f64 = 0.087; // 85 degrees
/// cos of the angle beyond which returns start to drop out.
const COS_DROPOUT: f64 = 0.26; // 75 degrees
/// Relative depth jump that counts as a discontinuity.
const EDGE_JUMP: f64 = 0.04;

/// Axial standard deviation at depth `z`, metres.
pub(crate) fn axial_sigma_m(z: f64) -> f64 {
    0.0012 + 0.0019 * (z - MIN_RANGE_M).powi(2)
}

/// Depth `z` after quantisation in disparity.
pub(crate) fn quantise_m(z: f64) -> f64 {
    let bf = BASELINE_M * SENSOR_FOCAL_PX;
    let steps = (SUBPIXEL * bf / z).round().max(1.0);
    bf * SUBPIXEL / steps
}

#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Uniform in `[0, 1)` for pixel `i`, stream `s` of the frame seeded by `seed`.
#[inline]
pub(crate) fn uniform(seed: u64, i: usize, s: u64) -> f64 {
    let h = mix64(seed ^ mix64((i as u64) << 3 ^ s));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal for pixel `i` (Box-Muller).
#[inline]
pub(crate) fn standard_normal(seed: u64, i: usize) -> f64 {
    let u1 = uniform(seed, i, 1).max(1e-300);
    let u2 = uniform(seed, i, 2);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Smooth random field in `[0, 1]` on the image (value noise of cell `cell_px`).
fn blob_field(seed: u64, x: usize, y: usize, cell_px: f64) -> f64 {
    let (fx, fy) = (x as f64 / cell_px, y as f64 / cell_px);
    let (ix, iy) = (
        super::texture::fast_floor(fx),
        super::texture::fast_floor(fy),
    );
    let (tx, ty) = (fx - ix, fy - iy);
    let corner = |cx: f64, cy: f64| {
        let key = ((cx as i64 as u64) << 32) ^ (cy as i64 as u64);
        (mix64(seed ^ 0x5bd1_e995 ^ mix64(key)) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    };
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(tx), s(ty));
    let top = corner(ix, iy) * (1.0 - sx) + corner(ix + 1.0, iy) * sx;
    let bottom = corner(ix, iy + 1.0) * (1.0 - sx) + corner(ix + 1.0, iy + 1.0) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// The sensor's view of the exact depth `depth_m` (0 = nothing) with camera-frame
/// unit normals `normal`, for an image whose horizontal focal length is `fx` and whose
/// ray directions (z = 1) are given by `ray`. `seed` fixes the noise of this frame.
pub(crate) fn noisy_depth(
    depth_m: &[f64],
    normal: &[[f32; 3]],
    width: usize,
    height: usize,
    fx: f64,
    ray: impl Fn(usize, usize) -> [f64; 3],
    seed: u64,
) -> DepthImage {
    let mut valid = vec![true; width * height];
    // Projector shadows left of foreground edges, and random edge dropout.
    for y in 0..height {
        let row = &depth_m[y * width..(y + 1) * width];
        for x in 0..width.saturating_sub(1) {
            let (zb, zf) = (row[x], row[x + 1]);
            if zb > 0.0 && zf > 0.0 && zf < zb * (1.0 - EDGE_JUMP) {
                let shadow_px = fx * BASELINE_M * (1.0 / zf - 1.0 / zb);
                let n = shadow_px.ceil() as usize;
                for s in 0..n.min(x + 1) {
                    let xs = x - s;
                    if row[xs] <= zf * (1.0 + EDGE_JUMP) {
                        break;
                    }
                    valid[y * width + xs] = false;
                }
            }
        }
    }
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let z = depth_m[i];
            let mut jump = false;
            for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                    continue;
                }
                let zn = depth_m[ny as usize * width + nx as usize];
                if (zn - z).abs() > EDGE_JUMP * z.max(zn) {
                    jump = true;
                }
            }
            if jump && uniform(seed, i, 3) < 0.5 {
                valid[i] = false;
            }
        }
    }
    let mut out = DepthImage::filled(width, height, 0.0);
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let z = depth_m[i];
            if !valid[i] || !(MIN_RANGE_M..=MAX_RANGE_M).contains(&z) {
                continue;
            }
            let d = ray(x, y);
            let dn = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let [nx, ny, nz] = normal[i];
            let cos =
                ((f64::from(nx) * d[0] + f64::from(ny) * d[1] + f64::from(nz) * d[2]) / dn).abs();
            if cos < COS_NO_RETURN {
                continue;
            }
            if cos < COS_DROPOUT {
                let p_drop = ((COS_DROPOUT - cos) / (COS_DROPOUT - COS_NO_RETURN)).powi(2);
                if uniform(seed, i, 4) < p_drop {
                    continue;
                }
            }
            if uniform(seed, i, 5) < 0.002 || blob_field(seed, x, y, 9.0) > 0.93 {
                continue;
            }
            let noisy = z + axial_sigma_m(z) * standard_normal(seed, i);
            out.data[i] = quantise_m(noisy.max(MIN_RANGE_M)) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(width: usize, height: usize, z: f64) -> (Vec<f64>, Vec<[f32; 3]>) {
        (
            vec![z; width * height],
            vec![[0.0, 0.0, -1.0]; width * height],
        )
    }

    fn ray(x: usize, y: usize) -> [f64; 3] {
        [(x as f64 - 39.5) / 60.0, (y as f64 - 29.5) / 60.0, 1.0]
    }

    #[test]
    fn noise_and_quantisation_grow_with_depth_squared() {
        // Proves the error statistics follow the model: the spread at 4 m is several
        // times that at 1 m, errors stay near the model's sigma plus half a step, and
        // readings sit on the 1/8-pixel disparity grid.
        let mut spread = Vec::new();
        for z in [1.0, 4.0] {
            let (d, n) = flat(80, 60, z);
            let out = noisy_depth(&d, &n, 80, 60, 60.0, ray, 42);
            let vals: Vec<f64> = out
                .data
                .iter()
                .filter(|&&v| v > 0.0)
                .map(|&v| f64::from(v))
                .collect();
            assert!(
                vals.len() > 80 * 60 * 8 / 10,
                "too many holes at {z} m: {}",
                vals.len()
            );
            let rms =
                (vals.iter().map(|v| (v - z).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
            let step = z * z / (BASELINE_M * SENSOR_FOCAL_PX * SUBPIXEL);
            assert!(rms < 2.0 * axial_sigma_m(z) + step, "rms {rms} at {z}");
            let bf8 = BASELINE_M * SENSOR_FOCAL_PX * SUBPIXEL;
            for v in &vals {
                let steps = bf8 / v;
                assert!(
                    (steps - steps.round()).abs() < 1e-3,
                    "{v} off the disparity grid"
                );
            }
            spread.push(rms);
        }
        assert!(spread[1] > 4.0 * spread[0], "{spread:?}");
    }

    #[test]
    fn holes_appear_at_range_limits_grazing_angles_and_in_projector_shadow() {
        // Proves each hole mechanism: too near / too far, a grazing surface, and the
        // shadow to the left of a foreground block of the predicted width.
        let (mut d, mut n) = flat(80, 60, 2.0);
        d[0] = 0.2;
        d[1] = 9.0;
        // Rows 25..30 look along a surface whose normal is the image's y axis.
        for v in n.iter_mut().take(80 * 30).skip(80 * 25) {
            *v = [0.0, 1.0, 0.0];
        }
        // A foreground block at 1 m from column 40 on, rows 40..50.
        for y in 40..50 {
            for x in 40..80 {
                d[y * 80 + x] = 1.0;
            }
        }
        let out = noisy_depth(&d, &n, 80, 60, 60.0, ray, 7);
        assert_eq!(out.data[0], 0.0);
        assert_eq!(out.data[1], 0.0);
        assert!(out.data[80 * 25..80 * 30].iter().all(|&v| v == 0.0));
        // Shadow width: 60 · 0.075 · (1 − 0.5) = 2.25 → 3 pixels left of the edge.
        for y in 40..50 {
            for x in 37..40 {
                assert_eq!(out.data[y * 80 + x], 0.0, "({x},{y}) not in shadow");
            }
        }
        // Deterministic.
        assert_eq!(out, noisy_depth(&d, &n, 80, 60, 60.0, ray, 7));
        assert_ne!(out, noisy_depth(&d, &n, 80, 60, 60.0, ray, 8));
    }
}
