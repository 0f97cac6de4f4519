//! The Middlebury flow colour coding (Baker et al., "A Database and Evaluation
//! Methodology for Optical Flow", IJCV 2011): hue = flow direction on a 55-colour wheel
//! (red → yellow → green → cyan → blue → magenta, with 15, 6, 4, 11, 13 and 6 steps),
//! saturation = magnitude relative to a maximum; unknown flow is black.

use crate::frame::{ColorImage, FlowField, Plane};

/// Steps between the six primary hues: RY, YG, GC, CB, BM, MR.
const SEGMENTS: [usize; 6] = [15, 6, 4, 11, 13, 6];
/// Number of wheel colours (55).
pub const WHEEL_COLORS: usize = 15 + 6 + 4 + 11 + 13 + 6;
/// Components with a magnitude above this are "unknown" (Middlebury's convention).
pub const UNKNOWN_FLOW_THRESHOLD: f32 = 1e9;

/// The 55 wheel colours, RGB, as integer steps between the primaries.
pub fn color_wheel() -> [[u8; 3]; WHEEL_COLORS] {
    let mut wheel = [[0u8; 3]; WHEEL_COLORS];
    let mut k = 0;
    // Each segment moves one channel between 0 and 255 while the others stay fixed:
    // (channel that changes, rising?, base colour).
    let segments: [(usize, bool, [u8; 3]); 6] = [
        (1, true, [255, 0, 0]),
        (0, false, [255, 255, 0]),
        (2, true, [0, 255, 0]),
        (1, false, [0, 255, 255]),
        (0, true, [0, 0, 255]),
        (2, false, [255, 0, 255]),
    ];
    for (&n, (channel, rising, base)) in SEGMENTS.iter().zip(segments) {
        for i in 0..n {
            let step = (255 * i / n) as u8;
            let mut c = base;
            c[channel] = if rising { step } else { 255 - step };
            wheel[k] = c;
            k += 1;
        }
    }
    wheel
}

/// Colour image of `flow`: direction as hue, magnitude / `max_magnitude` as
/// saturation (white = no motion), beyond the maximum darkened by 25 %. Without a
/// maximum (or with a non-positive / non-finite one), the largest known magnitude in
/// the field is used. NaN, infinite and "unknown" (> 1e9) flow is black.
pub fn flow_to_color(flow: &FlowField, max_magnitude: Option<f32>) -> ColorImage {
    let known = |f: &[f32; 2]| {
        f[0].is_finite()
            && f[1].is_finite()
            && f[0].abs() <= UNKNOWN_FLOW_THRESHOLD
            && f[1].abs() <= UNKNOWN_FLOW_THRESHOLD
    };
    let max = match max_magnitude {
        Some(m) if m.is_finite() && m > 0.0 => m,
        _ => {
            let m = flow
                .data
                .iter()
                .filter(|f| known(f))
                .map(|f| f[0].hypot(f[1]))
                .fold(0.0f32, f32::max);
            if m > 0.0 {
                m
            } else {
                1.0
            }
        }
    };
    let wheel = color_wheel();
    let data = flow
        .data
        .iter()
        .map(|f| {
            if known(f) {
                wheel_color(&wheel, f[0] / max, f[1] / max)
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    Plane {
        width: flow.width,
        height: flow.height,
        data,
    }
}

/// Colour of a normalised flow vector (radius 1 = full saturation).
fn wheel_color(wheel: &[[u8; 3]; WHEEL_COLORS], fx: f32, fy: f32) -> [u8; 3] {
    let rad = fx.hypot(fy);
    let a = (-fy).atan2(-fx) / std::f32::consts::PI;
    let fk = (a + 1.0) / 2.0 * (WHEEL_COLORS - 1) as f32;
    let k0 = (fk as usize).min(WHEEL_COLORS - 1);
    let k1 = (k0 + 1) % WHEEL_COLORS;
    let f = fk - k0 as f32;
    let mut out = [0u8; 3];
    for (b, o) in out.iter_mut().enumerate() {
        let c0 = f32::from(wheel[k0][b]) / 255.0;
        let c1 = f32::from(wheel[k1][b]) / 255.0;
        let mut col = (1.0 - f) * c0 + f * c1;
        if rad <= 1.0 {
            col = 1.0 - rad * (1.0 - col);
        } else {
            col *= 0.75;
        }
        *o = (255.0 * col) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wheel_has_55_colours_through_the_primaries() {
        // Proves the segment lengths: primaries at 0, 15, 21, 25, 36, 49.
        let w = color_wheel();
        assert_eq!(w.len(), 55);
        assert_eq!(w[0], [255, 0, 0]);
        assert_eq!(w[15], [255, 255, 0]);
        assert_eq!(w[21], [0, 255, 0]);
        assert_eq!(w[25], [0, 255, 255]);
        assert_eq!(w[36], [0, 0, 255]);
        assert_eq!(w[49], [255, 0, 255]);
        assert_eq!(w[54], [255, 0, 255 - 212]); // 255 - 255 * 5 / 6
    }

    #[test]
    fn directions_and_magnitudes_map_as_middlebury() {
        // Proves: rightward motion at the maximum is pure red, leftward is on the
        // cyan-blue segment, zero motion is white, beyond the maximum is darkened, and
        // unknown flow is black.
        let data = vec![
            [2.0, 0.0],
            [-2.0, 0.0],
            [0.0, 0.0],
            [4.0, 0.0],
            [f32::NAN, 0.0],
            [2e9, 0.0],
        ];
        let flow = FlowField::from_vec(6, 1, data).unwrap();
        let c = flow_to_color(&flow, Some(2.0));
        assert_eq!(c.data[0], [255, 0, 0]);
        assert_eq!(c.data[1], [0, 209, 255]); // wheel[27] = CB step 2
        assert_eq!(c.data[2], [255, 255, 255]);
        assert_eq!(c.data[3], [191, 0, 0]);
        assert_eq!(c.data[4], [0, 0, 0]);
        assert_eq!(c.data[5], [0, 0, 0]);
        // Automatic maximum: the largest known magnitude (4) → (2, 0) is half-saturated.
        let auto = flow_to_color(&flow, None);
        assert_eq!(auto.data[3], [255, 0, 0]);
        assert_eq!(auto.data[0], [255, 127, 127]);
    }
}
