//! Test scenes with analytic ground-truth flow: a band-limited procedural colour texture
//! (multi-octave value noise with quintic interpolation, seeded with ChaCha) rendered
//! before and after a known motion, so the true flow of every pixel is exact.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::frame::{ColorImage, FlowField, Plane};

/// A motion of the image plane, frame 0 → frame 1.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Motion {
    /// Every pixel moves by `(du, dv)` pixels.
    Translation { du: f32, dv: f32 },
    /// Rotation by `angle_deg` and scaling by `zoom` about the image centre.
    RotationZoom { angle_deg: f32, zoom: f32 },
}

impl Motion {
    /// Where pixel `(x, y)` of frame 0 is in frame 1, for a `w × h` image.
    fn forward(self, x: f32, y: f32, w: usize, h: usize) -> (f32, f32) {
        match self {
            Motion::Translation { du, dv } => (x + du, y + dv),
            Motion::RotationZoom { angle_deg, zoom } => {
                let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
                let (s, c) = angle_deg.to_radians().sin_cos();
                let (dx, dy) = (x - cx, y - cy);
                (cx + zoom * (c * dx - s * dy), cy + zoom * (s * dx + c * dy))
            }
        }
    }

    /// Where pixel `(x, y)` of frame 1 came from in frame 0.
    fn inverse(self, x: f32, y: f32, w: usize, h: usize) -> (f32, f32) {
        match self {
            Motion::Translation { du, dv } => (x - du, y - dv),
            Motion::RotationZoom { angle_deg, zoom } => {
                let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
                let (s, c) = angle_deg.to_radians().sin_cos();
                let (dx, dy) = ((x - cx) / zoom, (y - cy) / zoom);
                (cx + c * dx + s * dy, cy - s * dx + c * dy)
            }
        }
    }
}

/// Integer hash → [0, 1) (splitmix64 finaliser).
fn lattice(ix: i64, iy: i64, salt: u64) -> f32 {
    let mut z = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

/// One noise octave: lattice spacing, amplitude, salt and lattice offset.
#[derive(Clone, Copy, Debug)]
struct Octave {
    cell: f32,
    amplitude: f32,
    salt: u64,
    offset: (f32, f32),
}

/// A procedural RGB texture defined on the whole plane.
#[derive(Clone, Debug)]
pub(crate) struct Texture {
    channels: [Vec<Octave>; 3],
}

impl Texture {
    /// Value noise with octaves of 32, 16, 8 and 4 px cells per channel.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut octaves = || -> Vec<Octave> {
            [(32.0, 1.0), (16.0, 0.8), (8.0, 0.6), (4.0, 0.35)]
                .into_iter()
                .map(|(cell, amplitude)| Octave {
                    cell,
                    amplitude,
                    salt: rng.random(),
                    offset: (rng.random::<f32>() * 100.0, rng.random::<f32>() * 100.0),
                })
                .collect()
        };
        Self {
            channels: [octaves(), octaves(), octaves()],
        }
    }

    /// Colour at a continuous position, 0..255.
    pub fn sample(&self, x: f32, y: f32) -> [u8; 3] {
        let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
        let mut out = [0u8; 3];
        for (o, octaves) in out.iter_mut().zip(&self.channels) {
            let mut sum = 0.0;
            let mut total = 0.0;
            for oct in octaves {
                let u = x / oct.cell + oct.offset.0;
                let v = y / oct.cell + oct.offset.1;
                let (iu, iv) = (u.floor(), v.floor());
                let (fu, fv) = (fade(u - iu), fade(v - iv));
                let (iu, iv) = (iu as i64, iv as i64);
                let n = |a: i64, b: i64| lattice(iu + a, iv + b, oct.salt);
                let top = n(0, 0) * (1.0 - fu) + n(1, 0) * fu;
                let bottom = n(0, 1) * (1.0 - fu) + n(1, 1) * fu;
                sum += oct.amplitude * ((top * (1.0 - fv) + bottom * fv) - 0.5);
                total += oct.amplitude;
            }
            *o = (128.0 + 330.0 * sum / total).round().clamp(0.0, 255.0) as u8;
        }
        out
    }
}

/// A frame pair and its true forward flow.
pub(crate) struct Scene {
    pub frame0: ColorImage,
    pub frame1: ColorImage,
    pub gt: FlowField,
}

impl Scene {
    /// Texture `seed` seen before and after `motion`, `w × h` pixels.
    pub fn new(w: usize, h: usize, seed: u64, motion: Motion) -> Self {
        let tex = Texture::new(seed);
        let render = |map: &dyn Fn(f32, f32) -> (f32, f32)| -> ColorImage {
            let data = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x as f32, y as f32)))
                .map(|(x, y)| {
                    let (sx, sy) = map(x, y);
                    tex.sample(sx, sy)
                })
                .collect();
            Plane {
                width: w,
                height: h,
                data,
            }
        };
        let frame0 = render(&|x, y| (x, y));
        let frame1 = render(&|x, y| motion.inverse(x, y, w, h));
        let gt_data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x as f32, y as f32)))
            .map(|(x, y)| {
                let (fx, fy) = motion.forward(x, y, w, h);
                [fx - x, fy - y]
            })
            .collect();
        Self {
            frame0,
            frame1,
            gt: Plane {
                width: w,
                height: h,
                data: gt_data,
            },
        }
    }

    /// Mean endpoint error of `flow` over the pixels that stay inside frame 1.
    pub fn epe(&self, flow: &FlowField) -> f32 {
        epe_inside(flow, &self.gt)
    }
}

/// Mean endpoint error of `flow` against `gt` over the pixels whose true target lies
/// inside the image (the others have no correspondence to find).
pub(crate) fn epe_inside(flow: &FlowField, gt: &FlowField) -> f32 {
    let (w, h) = (gt.width as f32, gt.height as f32);
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for (i, (f, g)) in flow.data.iter().zip(&gt.data).enumerate() {
        let (x, y) = ((i % gt.width) as f32, (i / gt.width) as f32);
        let (tx, ty) = (x + g[0], y + g[1]);
        if tx >= 0.0 && ty >= 0.0 && tx <= w - 1.0 && ty <= h - 1.0 {
            sum += f64::from(((f[0] - g[0]).powi(2) + (f[1] - g[1]).powi(2)).sqrt());
            n += 1;
        }
    }
    (sum / n.max(1) as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motions_invert_each_other() {
        // Proves inverse(forward(p)) = p for both motions, so the GT flow is exact.
        for m in [
            Motion::Translation { du: 3.5, dv: -1.0 },
            Motion::RotationZoom {
                angle_deg: 4.0,
                zoom: 1.05,
            },
        ] {
            let (fx, fy) = m.forward(10.0, 70.0, 128, 96);
            let (x, y) = m.inverse(fx, fy, 128, 96);
            assert!((x - 10.0).abs() < 1e-3 && (y - 70.0).abs() < 1e-3, "{m:?}");
        }
    }

    #[test]
    fn texture_is_deterministic_and_textured() {
        // Proves same seed → same image, and enough contrast for flow (std > 20).
        let a = Scene::new(64, 48, 3, Motion::Translation { du: 1.0, dv: 0.0 });
        let b = Scene::new(64, 48, 3, Motion::Translation { du: 1.0, dv: 0.0 });
        assert_eq!(a.frame0, b.frame0);
        let g: Vec<f32> = a.frame0.data.iter().map(|p| f32::from(p[1])).collect();
        let mean = g.iter().sum::<f32>() / g.len() as f32;
        let var = g.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / g.len() as f32;
        assert!(var.sqrt() > 20.0, "std {}", var.sqrt());
        // Frame 1 of an integer translation is frame 0 shifted.
        assert_eq!(a.frame1.at(10, 5), a.frame0.at(9, 5));
    }
}
