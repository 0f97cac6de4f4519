//! The colour of a consumer RGB-D camera, applied to the rendered image when
//! `Realism::sensor_colour` is on, so that a network trained on synthetic pairs meets
//! the photometric changes of real logs between the two frames of a pair (the paper
//! tests on TUM Kinect sequences, section 6.2):
//!
//! - auto exposure and white balance that drift smoothly with time (a few percent within
//!   a second, so the two frames of a pair differ a little), per sequence;
//! - vignetting: a radial fall-off of 10-35 % in the corners, per sequence;
//! - sensor noise: Gaussian, σ 1-4 grey levels of 255, fresh every frame.
//!
//! Everything is a function of the sequence seed, the frame's time and the pixel, so a
//! frame renders the same whatever else is rendered.

use std::f64::consts::TAU;

use super::depth_noise::{standard_normal, uniform};
use crate::frame::ColorImage;

/// A smooth drift `1 + amp · sin(2π f τ + φ)` drawn from stream `s` of `seed`.
fn drift(seed: u64, s: u64, amp: f64, time_s: f64) -> f64 {
    let a = amp * uniform(seed, 0, s);
    let f = 0.1 + 0.5 * uniform(seed, 1, s);
    let phase = TAU * uniform(seed, 2, s);
    1.0 + a * (TAU * f * time_s + phase).sin()
}

/// Applies exposure, white balance, vignetting and noise to `color` of the frame at
/// `time_s` of the sequence seeded by `seed`.
pub(crate) fn sensor_colour(color: &mut ColorImage, seed: u64, time_s: f64) {
    let exposure = drift(seed, 10, 0.12, time_s);
    let balance = [
        drift(seed, 11, 0.05, time_s),
        1.0,
        drift(seed, 12, 0.05, time_s),
    ];
    let gain = balance.map(|b| exposure * b);
    let vignette = 0.1 + 0.25 * uniform(seed, 3, 13);
    let sigma = 1.0 + 3.0 * uniform(seed, 4, 14);
    let frame_seed = seed ^ (time_s * 1e6).round() as u64;
    let (w, h) = (color.width, color.height);
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let r2_corner = (cx * cx + cy * cy).max(1.0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let r2 = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)) / r2_corner;
            let fall_off = 1.0 - vignette * r2;
            let px = &mut color.data[i];
            for (c, v) in px.iter_mut().enumerate() {
                let noise = sigma * standard_normal(frame_seed ^ (c as u64) << 60, i);
                let out = f64::from(*v) * gain[c] * fall_off + noise;
                *v = out.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_differ_a_little_and_corners_are_darker() {
        // Proves the model's effects and their size: two frames 1/30 s apart differ by
        // a few grey levels on average (exposure drift + noise, not a new image), the
        // corners come out darker than the centre, and the result is deterministic.
        let grey = ColorImage::filled(64, 48, [128, 128, 128]);
        let (mut a, mut b, mut a2) = (grey.clone(), grey.clone(), grey.clone());
        sensor_colour(&mut a, 7, 1.0);
        sensor_colour(&mut b, 7, 1.0 + 1.0 / 30.0);
        sensor_colour(&mut a2, 7, 1.0);
        assert_eq!(a, a2);
        let diff: f64 = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(p, q)| (f64::from(p[1]) - f64::from(q[1])).abs())
            .sum::<f64>()
            / a.data.len() as f64;
        assert!((0.3..12.0).contains(&diff), "mean difference {diff}");
        let mean = |img: &ColorImage, x0: usize, y0: usize| {
            let mut s = 0.0;
            for y in y0..y0 + 6 {
                for x in x0..x0 + 6 {
                    s += f64::from(img.data[y * 64 + x][1]);
                }
            }
            s / 36.0
        };
        assert!(mean(&a, 0, 0) < mean(&a, 29, 21) - 5.0);
    }
}
