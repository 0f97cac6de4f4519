//! Procedural surface textures: functions of the object-local surface point, so a
//! texture moves with its object and brightness constancy holds for optical flow.
//!
//! Families: plaster (almost textureless, like real walls), checker, stripes / plaid,
//! fbm value noise ("stone"), wood planks, tiles and bricks, and random blobs. Every
//! family is band-limited by the pixel footprint (octaves shorter than about two pixels
//! fade out, square waves are box-filtered), so the images do not alias, which matters
//! for flow methods trained or tested on them. Value noise and fbm after Perlin
//! ("An image synthesizer", SIGGRAPH 1985) with an integer lattice hash.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Linear RGB in `[0, 1]`.
pub(crate) type Rgb = [f32; 3];

/// The texture families.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum TextureFamily {
    /// Base colour with faint large- and small-scale variation.
    Plaster,
    /// Two-colour checkerboard, modulated by noise.
    Checker,
    /// Stripes at an angle; `plaid` adds a crossing set (fabric).
    Stripes {
        /// Unit stripe direction `(cos, sin)`.
        dir: [f32; 2],
        /// Duty cycle of colour b.
        duty: f32,
        /// Whether a second, crossing set is woven in.
        plaid: bool,
    },
    /// Fractal value noise mapped between the two colours (stone, marble, carpet).
    Fbm {
        /// Marble-like veins instead of plain noise.
        veins: bool,
    },
    /// Wooden planks with rings and grain.
    Wood,
    /// Rectangular tiles or bricks with grout.
    Tiles {
        /// Offset every other row by half a tile.
        bricks: bool,
        /// Tile height over width.
        aspect: f32,
    },
    /// Discs of random colours on a noisy ground (posters, toys, clutter).
    Blobs,
}

/// A surface material: a texture family with its colours and scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Material {
    /// Texture family.
    pub family: TextureFamily,
    /// Primary colour.
    pub color_a: Rgb,
    /// Secondary colour.
    pub color_b: Rgb,
    /// Feature size in metres (checker period, tile width, noise wavelength ...).
    pub scale_m: f32,
    /// Decorrelates equal families.
    pub seed: u32,
}

#[inline]
fn hash2(ix: i32, iy: i32, seed: u32) -> u32 {
    let mut h =
        seed ^ (ix as u32).wrapping_mul(0x8da6_b343) ^ (iy as u32).wrapping_mul(0xd816_3841);
    h = (h ^ (h >> 15)).wrapping_mul(0x2c1b_3c6d);
    h = (h ^ (h >> 12)).wrapping_mul(0x297a_2d39);
    h ^ (h >> 15)
}

#[inline]
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// `x.floor()` without the libm call that baseline x86-64 makes of it (|x| < 2^62).
#[inline]
pub(crate) fn fast_floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Splits a coordinate into its lattice cell and the fraction inside it.
#[inline]
fn cell(x: f64) -> (i32, f32) {
    let f = fast_floor(x);
    (f as i64 as i32, (x - f) as f32)
}

/// A permutation of 0..256, twice (Perlin's table, drawn by a fixed LCG at compile time).
static PERM: [u8; 512] = {
    let mut p = [0u8; 512];
    let mut i = 0;
    while i < 256 {
        p[i] = i as u8;
        i += 1;
    }
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    let mut i = 255;
    while i > 0 {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let j = ((state >> 33) % (i as u64 + 1)) as usize;
        let t = p[i];
        p[i] = p[j];
        p[j] = t;
        i -= 1;
    }
    let mut i = 0;
    while i < 256 {
        p[256 + i] = p[i];
        i += 1;
    }
    p
};

/// Lattice value of cell `(ix, iy)` in `[0, 1]` (the table repeats every 256 cells).
#[inline]
fn lattice(ix: i32, iy: i32) -> f32 {
    let a = PERM[(ix & 255) as usize] as usize;
    f32::from(PERM[a + (iy & 255) as usize]) * (1.0 / 255.0)
}

/// Value noise in `[0, 1]` on the unit lattice, smoothstep interpolation; `seed`
/// shifts the lattice so that seeds give different patterns.
#[inline]
fn value_noise(x: f64, y: f64, seed: u32) -> f32 {
    let (ix, fx) = cell(x);
    let (iy, fy) = cell(y);
    let ix = ix.wrapping_add((seed & 0xffff) as i32);
    let iy = iy.wrapping_add((seed >> 16) as i32);
    let fade = |t: f32| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (fade(fx), fade(fy));
    let n00 = lattice(ix, iy);
    let n10 = lattice(ix.wrapping_add(1), iy);
    let n01 = lattice(ix, iy.wrapping_add(1));
    let n11 = lattice(ix.wrapping_add(1), iy.wrapping_add(1));
    let top = n00 + (n10 - n00) * sx;
    let bottom = n01 + (n11 - n01) * sx;
    top + (bottom - top) * sy
}

/// Weight of a feature of `wavelength_m` under a pixel footprint of `footprint_m`:
/// 1 above four pixels, fading to 0 at two pixels (the Nyquist limit).
#[inline]
fn band_weight(wavelength_m: f64, footprint_m: f64) -> f32 {
    (((wavelength_m / footprint_m.max(1e-9)) - 2.0) * 0.5).clamp(0.0, 1.0) as f32
}

/// Band-limited fractal noise around 0.5 (roughly `[0, 1]`), `octaves` at most, the
/// first of wavelength `wavelength_m`.
#[inline]
fn fbm(x: f64, y: f64, wavelength_m: f64, footprint_m: f64, octaves: u32, seed: u32) -> f32 {
    let mut sum = 0.0f32;
    let mut amp = 0.5f32;
    let mut freq = 1.0 / wavelength_m;
    // Wavelength in pixels of the current octave.
    let mut wl_px = wavelength_m / footprint_m.max(1e-9);
    for o in 0..octaves {
        let w = ((wl_px - 2.0) * 0.5).clamp(0.0, 1.0) as f32;
        if w <= 0.0 {
            break;
        }
        let n = value_noise(
            x * freq,
            y * freq,
            seed.wrapping_add(o.wrapping_mul(0x9e37_79b9)),
        );
        sum += amp * w * (n - 0.5);
        amp *= 0.5;
        freq *= 2.03;
        wl_px *= 1.0 / 2.03;
    }
    0.5 + sum
}

/// Box-filtered pulse train of period 1 that is 1 on `[0, duty)`, averaged over a
/// window of `width` periods centred at `x`.
#[inline]
fn filtered_pulse(x: f64, duty: f64, width: f64) -> f32 {
    let integral = |x: f64| {
        let f = fast_floor(x);
        f * duty + (x - f).min(duty)
    };
    if width >= 1.0 {
        return duty as f32;
    }
    if width < 1e-6 {
        return f32::from(x - fast_floor(x) < duty);
    }
    ((integral(x + 0.5 * width) - integral(x - 0.5 * width)) / width) as f32
}

/// A smooth periodic wave of period 1 in `[0, 1]`, 0 at integers, 1 at half-integers;
/// close to `0.5 - 0.5 cos(2π x)` without the libm call.
#[inline]
fn wave(x: f64) -> f32 {
    let tri = 1.0 - (2.0 * (x - fast_floor(x)) - 1.0).abs();
    let t = tri as f32;
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale(c: Rgb, k: f32) -> Rgb {
    [c[0] * k, c[1] * k, c[2] * k]
}

/// Albedo of `mat` at the planar texture coordinates `(s, t)` (metres) of surface
/// `layer` (faces of one primitive get decorrelated patterns), for a pixel footprint
/// of `footprint_m` metres.
pub(crate) fn albedo(mat: &Material, s: f64, t: f64, layer: u32, footprint_m: f64) -> Rgb {
    let seed = mat.seed ^ layer.wrapping_mul(0x85eb_ca6b);
    let p = f64::from(mat.scale_m);
    let fp = footprint_m;
    match mat.family {
        TextureFamily::Plaster => {
            let n = fbm(s, t, 0.6, fp, 2, seed) - 0.5;
            let g = fbm(s, t, 0.02, fp, 2, seed ^ 0x51) - 0.5;
            scale(mat.color_a, 1.0 + 0.25 * n + 0.2 * g)
        }
        TextureFamily::Checker => {
            let w = fp / p;
            let a = filtered_pulse(s / p, 0.5, w);
            let b = filtered_pulse(t / p, 0.5, w);
            let c = a * b + (1.0 - a) * (1.0 - b);
            let n = fbm(s, t, 2.0 * p, fp, 3, seed);
            scale(mix(mat.color_a, mat.color_b, c), 0.75 + 0.5 * n)
        }
        TextureFamily::Stripes { dir, duty, plaid } => {
            let (cs, sn) = (f64::from(dir[0]), f64::from(dir[1]));
            let u = s * cs + t * sn;
            let v = -s * sn + t * cs;
            let w = fp / p;
            let mut c = filtered_pulse(u / p, f64::from(duty), w);
            if plaid {
                let c2 = filtered_pulse(v / (1.7 * p), f64::from(duty) * 0.6, w / 1.7);
                c = (c + c2 - c * c2) * 0.85;
            }
            let n = fbm(s, t, 0.7 * p, fp, 3, seed);
            scale(mix(mat.color_a, mat.color_b, c), 0.8 + 0.4 * n)
        }
        TextureFamily::Fbm { veins } => {
            let n = fbm(s, t, p, fp, 5, seed);
            let k = if veins {
                // Thin veins where a warped wave peaks.
                let v = wave((s / p * 2.3 + 6.0 * f64::from(n)) * 0.5);
                v.powi(6) * band_weight(p * 0.3, fp) + 0.2 * n
            } else {
                ((n - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0)
            };
            mix(mat.color_a, mat.color_b, k.clamp(0.0, 1.0))
        }
        TextureFamily::Wood => {
            // Planks of width p along s, length 6-12 p, each with its own shade and rings.
            let (row, fv) = cell(t / p);
            let plank_len = 8.0 * p;
            let offset = f64::from(unit(hash2(row, 17, seed))) * plank_len;
            let (col, _) = cell((s + offset) / plank_len);
            let h = hash2(col, row, seed);
            let shade = 0.8 + 0.35 * unit(h);
            let warp = fbm(s, t, 0.5, fp, 3, seed ^ 0x77);
            let ring_phase =
                f64::from(fv) * 3.0 + f64::from(warp) * 4.0 + f64::from(unit(h >> 3)) * 9.0;
            let rings = wave(ring_phase) * band_weight(p / 3.0, fp);
            let grain =
                (value_noise(s * 3.0, t * 140.0, seed ^ 0x33) - 0.5) * band_weight(1.0 / 140.0, fp);
            let seam = 1.0 - 0.6 * (1.0 - filtered_pulse(t / p, 0.96, fp / p));
            let k = (0.35 * rings + 0.5 * grain + 0.3).clamp(0.0, 1.0);
            scale(mix(mat.color_a, mat.color_b, k), shade * seam)
        }
        TextureFamily::Tiles { bricks, aspect } => {
            let th = p * f64::from(aspect);
            let (row, _) = cell(t / th);
            let shift = if bricks && row % 2 != 0 { 0.5 } else { 0.0 };
            let (col, _) = cell(s / p + shift);
            let grout = 0.06;
            let gx = filtered_pulse(s / p + shift + 0.5 * grout, 1.0 - grout, fp / p);
            let gy = filtered_pulse(t / th + 0.5 * grout, 1.0 - grout, fp / th);
            let inside = gx * gy;
            let h = hash2(col, row, seed);
            let tile = mix(mat.color_a, mat.color_b, 0.35 * unit(h));
            let n = fbm(s, t, 0.3 * p, fp, 3, seed);
            let tile = scale(tile, 0.85 + 0.3 * n + 0.15 * unit(h >> 5));
            let grout_c = scale(mat.color_b, 0.45);
            mix(grout_c, tile, inside)
        }
        TextureFamily::Blobs => {
            let (cx, fx) = cell(s / p);
            let (cy, fy) = cell(t / p);
            let (fx, fy) = (f64::from(fx), f64::from(fy));
            let ground = scale(mat.color_a, 0.8 + 0.4 * fbm(s, t, 0.5 * p, fp, 3, seed));
            // The disc reaching farthest over the point among the 3×3 nearby cells;
            // discs that cannot reach it (even blurred by the footprint) are skipped
            // before the square root.
            let edge = (fp / p).max(1e-6);
            let mut best: Option<(f64, u32)> = None;
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let h = hash2(cx.wrapping_add(dx), cy.wrapping_add(dy), seed);
                    let px = f64::from(dx) + f64::from(unit(h)) - fx;
                    let py = f64::from(dy) + f64::from(unit(h.rotate_left(11))) - fy;
                    let r = 0.2 + 0.35 * f64::from(unit(h.rotate_left(22)));
                    let reach = r + 0.5 * edge;
                    let d2 = px * px + py * py;
                    if d2 >= reach * reach {
                        continue;
                    }
                    let dist = d2.sqrt() - r;
                    if best.is_none_or(|(bd, _)| dist < bd) {
                        best = Some((dist, h));
                    }
                }
            }
            let Some((dist, h)) = best else {
                return ground;
            };
            let cover = (0.5 - dist / edge).clamp(0.0, 1.0) as f32;
            let hue = unit(h.rotate_left(5));
            let disc = blob_color(mat.color_b, hue);
            mix(ground, disc, cover)
        }
    }
}

/// A saturated colour of hue `hue` in `[0, 1)`, tinted towards `tint`.
fn blob_color(tint: Rgb, hue: f32) -> Rgb {
    let h6 = hue * 6.0;
    let x = 1.0 - ((h6 % 2.0) - 1.0).abs();
    let c = match h6 as u32 {
        0 => [1.0, x, 0.0],
        1 => [x, 1.0, 0.0],
        2 => [0.0, 1.0, x],
        3 => [0.0, x, 1.0],
        4 => [x, 0.0, 1.0],
        _ => [1.0, 0.0, x],
    };
    mix(c, tint, 0.35)
}

/// What a material is for; picks plausible families and colours.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MaterialUse {
    /// Walls and ceilings.
    Wall,
    /// Floors.
    Floor,
    /// Furniture and large static boxes.
    Furniture,
    /// Small clutter, posters and toys.
    Clutter,
    /// Clothing of figures.
    Clothing,
    /// Skin of figures.
    Skin,
}

fn jitter(rng: &mut ChaCha8Rng, c: Rgb, amount: f32) -> Rgb {
    let mut o = c;
    for v in &mut o {
        *v = (*v * (1.0 + rng.random_range(-amount..amount))).clamp(0.02, 1.0);
    }
    o
}

fn random_color(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> Rgb {
    [
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
    ]
}

/// A random material for `usage`.
pub(crate) fn random_material(rng: &mut ChaCha8Rng, usage: MaterialUse) -> Material {
    let seed: u32 = rng.random();
    let (sn, cs) = rng.random_range(0.0f32..std::f32::consts::PI).sin_cos();
    let angle = [cs, sn];
    let pick = rng.random_range(0.0f32..1.0);
    let (family, color_a, color_b, scale_m) = match usage {
        MaterialUse::Wall => {
            let base = jitter(rng, [0.85, 0.82, 0.76], 0.15);
            if pick < 0.35 {
                (TextureFamily::Plaster, base, base, 1.0)
            } else if pick < 0.55 {
                let c = random_color(rng, 0.3, 0.9);
                let b = jitter(rng, c, 0.1);
                let duty = rng.random_range(0.2..0.6);
                (
                    TextureFamily::Stripes {
                        dir: if rng.random_bool(0.7) {
                            [0.0, 1.0]
                        } else {
                            angle
                        },
                        duty,
                        plaid: false,
                    },
                    base,
                    b,
                    rng.random_range(0.04..0.25),
                )
            } else if pick < 0.75 {
                let a = jitter(rng, [0.62, 0.3, 0.22], 0.25);
                let b = jitter(rng, [0.85, 0.8, 0.75], 0.1);
                (
                    TextureFamily::Tiles {
                        bricks: true,
                        aspect: 0.45,
                    },
                    a,
                    b,
                    rng.random_range(0.18..0.3),
                )
            } else if pick < 0.9 {
                let b = jitter(rng, base, 0.3);
                (
                    TextureFamily::Fbm { veins: false },
                    base,
                    scale(b, 0.7),
                    rng.random_range(0.1..0.6),
                )
            } else {
                let b = random_color(rng, 0.2, 0.9);
                (TextureFamily::Blobs, base, b, rng.random_range(0.08..0.3))
            }
        }
        MaterialUse::Floor => {
            if pick < 0.4 {
                let a = jitter(rng, [0.55, 0.36, 0.2], 0.3);
                let b = jitter(rng, [0.3, 0.18, 0.09], 0.3);
                (TextureFamily::Wood, a, b, rng.random_range(0.1..0.2))
            } else if pick < 0.65 {
                let a = random_color(rng, 0.4, 0.9);
                let b = jitter(rng, a, 0.4);
                (
                    TextureFamily::Tiles {
                        bricks: false,
                        aspect: 1.0,
                    },
                    a,
                    b,
                    rng.random_range(0.2..0.6),
                )
            } else if pick < 0.85 {
                let a = random_color(rng, 0.2, 0.7);
                let b = scale(a, 0.5);
                (
                    TextureFamily::Fbm { veins: false },
                    a,
                    b,
                    rng.random_range(0.03..0.15),
                )
            } else {
                let a = random_color(rng, 0.6, 0.95);
                let b = random_color(rng, 0.05, 0.4);
                (TextureFamily::Checker, a, b, rng.random_range(0.2..0.5))
            }
        }
        MaterialUse::Furniture => {
            if pick < 0.35 {
                let a = jitter(rng, [0.6, 0.42, 0.25], 0.35);
                let b = scale(a, 0.5);
                (TextureFamily::Wood, a, b, rng.random_range(0.06..0.2))
            } else if pick < 0.55 {
                let a = random_color(rng, 0.15, 0.9);
                let b = jitter(rng, a, 0.5);
                (
                    TextureFamily::Fbm {
                        veins: rng.random_bool(0.4),
                    },
                    a,
                    b,
                    rng.random_range(0.05..0.4),
                )
            } else if pick < 0.7 {
                let a = random_color(rng, 0.2, 0.9);
                let b = random_color(rng, 0.1, 0.9);
                let duty = rng.random_range(0.3..0.7);
                (
                    TextureFamily::Stripes {
                        dir: angle,
                        duty,
                        plaid: rng.random_bool(0.5),
                    },
                    a,
                    b,
                    rng.random_range(0.02..0.12),
                )
            } else if pick < 0.85 {
                let a = random_color(rng, 0.3, 0.95);
                let b = random_color(rng, 0.05, 0.6);
                (TextureFamily::Checker, a, b, rng.random_range(0.04..0.2))
            } else {
                let a = random_color(rng, 0.3, 0.9);
                (TextureFamily::Plaster, a, a, 1.0)
            }
        }
        MaterialUse::Clutter => {
            let a = random_color(rng, 0.1, 0.95);
            let b = random_color(rng, 0.1, 0.95);
            let family = match (pick * 4.0) as u32 {
                0 => TextureFamily::Blobs,
                1 => TextureFamily::Checker,
                2 => TextureFamily::Stripes {
                    dir: angle,
                    duty: 0.5,
                    plaid: false,
                },
                _ => TextureFamily::Fbm { veins: false },
            };
            (family, a, b, rng.random_range(0.02..0.1))
        }
        MaterialUse::Clothing => {
            let a = random_color(rng, 0.05, 0.9);
            let c = random_color(rng, 0.05, 0.9);
            let b = jitter(rng, c, 0.2);
            let family = if pick < 0.3 {
                TextureFamily::Stripes {
                    dir: angle,
                    duty: rng.random_range(0.3..0.7),
                    plaid: rng.random_bool(0.5),
                }
            } else if pick < 0.6 {
                TextureFamily::Fbm { veins: false }
            } else if pick < 0.8 {
                TextureFamily::Blobs
            } else {
                TextureFamily::Checker
            };
            (family, a, b, rng.random_range(0.015..0.08))
        }
        MaterialUse::Skin => {
            let tone = rng.random_range(0.25f32..1.0);
            let a = [0.35 + 0.55 * tone, 0.22 + 0.45 * tone, 0.15 + 0.4 * tone];
            let b = scale(a, 0.8);
            (TextureFamily::Fbm { veins: false }, a, b, 0.05)
        }
    };
    Material {
        family,
        color_a,
        color_b,
        scale_m,
        seed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn value_noise_is_continuous_and_in_range() {
        // Proves the lattice interpolation: bounded and continuous across cell borders.
        for i in 0..2000 {
            let x = -20.0 + i as f64 * 0.0173;
            let n = value_noise(x, 0.37 * x, 7);
            assert!((0.0..=1.0).contains(&n));
            let m = value_noise(x + 1e-7, 0.37 * (x + 1e-7), 7);
            assert!((n - m).abs() < 1e-4, "jump at {x}");
        }
    }

    #[test]
    fn filtered_pulse_averages_to_the_duty_cycle() {
        // Proves the box filter: exact samples when the window is tiny, the mean when wide.
        assert_eq!(filtered_pulse(0.2, 0.5, 0.0), 1.0);
        assert_eq!(filtered_pulse(0.7, 0.5, 0.0), 0.0);
        assert!((filtered_pulse(0.5, 0.5, 0.2) - 0.5).abs() < 1e-6);
        assert!((filtered_pulse(3.3, 0.3, 1.5) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn every_family_has_texture_for_flow() {
        // Proves that every family used on furniture, floors, clutter and clothing
        // carries detail at pixel scale (variance over 2 mm pixels), finite and >= 0.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for usage in [
            MaterialUse::Floor,
            MaterialUse::Furniture,
            MaterialUse::Clutter,
            MaterialUse::Clothing,
        ] {
            for _ in 0..8 {
                let mat = random_material(&mut rng, usage);
                let lum = |s: f64, fp: f64| {
                    let c = albedo(&mat, s, 0.31 * s + 0.05, 1, fp);
                    (c[0] + c[1] + c[2]) / 3.0
                };
                let fine: Vec<f32> = (0..400).map(|i| lum(i as f64 * 0.002, 0.002)).collect();
                let mean = fine.iter().sum::<f32>() / 400.0;
                let var = fine.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 400.0;
                assert!(var > 1e-5, "{:?} too flat: {var}", mat.family);
                for v in fine {
                    assert!(v.is_finite() && v >= 0.0);
                }
            }
        }
    }
}
