//! A contact sheet of one frame and its pair ground truth, so a person can look at
//! what the generator made: colour, depth, rigidity over colour / forward flow,
//! occlusion, backward flow.

use super::config::SynthError;
use super::sequence::{SynthFrame, SynthPairGt};
use crate::frame::{ColorImage, FlowField, Mask};

/// Colour coding of a flow field (the caller passes e.g. a Middlebury colour wheel).
pub type FlowToColor = fn(&FlowField) -> ColorImage;

fn check_size(width: usize, height: usize, got_w: usize, got_h: usize) -> Result<(), SynthError> {
    if (got_w, got_h) == (width, height) {
        Ok(())
    } else {
        Err(SynthError::PlaneSizeMismatch {
            width,
            height,
            got_width: got_w,
            got_height: got_h,
        })
    }
}

/// Near = warm and bright, far = dark blue; holes black. Scaled to the frame's range.
fn depth_to_color(depth: &[f32]) -> Vec<[u8; 3]> {
    let valid = depth.iter().copied().filter(|&z| z > 0.0);
    let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(lo, hi), z| {
        (lo.min(z), hi.max(z))
    });
    let span = (hi - lo).max(1e-3);
    const STOPS: [[f32; 3]; 5] = [
        [255.0, 250.0, 200.0],
        [250.0, 170.0, 40.0],
        [200.0, 50.0, 80.0],
        [80.0, 30.0, 140.0],
        [10.0, 10.0, 60.0],
    ];
    depth
        .iter()
        .map(|&z| {
            if z <= 0.0 {
                return [0, 0, 0];
            }
            let s = ((z - lo) / span).clamp(0.0, 1.0) * 4.0;
            let i = (s.floor() as usize).min(3);
            let f = s - i as f32;
            let mut c = [0u8; 3];
            for (k, v) in c.iter_mut().enumerate() {
                *v = (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f) as u8;
            }
            c
        })
        .collect()
}

fn rigidity_overlay(color: &ColorImage, rigidity: &Mask) -> Vec<[u8; 3]> {
    color
        .data
        .iter()
        .zip(&rigidity.data)
        .map(|(c, &r)| {
            let g = ((u16::from(c[0]) + u16::from(c[1]) + u16::from(c[2])) / 6) as u8;
            if r == 0 {
                [g.saturating_add(140), g / 2, g / 2]
            } else {
                [g, g, g]
            }
        })
        .collect()
}

fn mask_to_color(mask: &Mask) -> Vec<[u8; 3]> {
    mask.data
        .iter()
        .map(|&m| {
            if m != 0 {
                [255, 255, 255]
            } else {
                [20, 20, 20]
            }
        })
        .collect()
}

/// A 3×2 sheet of `frame`-sized tiles: colour, depth (as the sensor reports it),
/// rigidity over colour (red = moving) in the top row; forward flow, occlusion
/// (white = not visible in t+1) and backward flow in the bottom row, coloured by
/// `flow_to_color`. Without `gt` the bottom row is black.
pub fn contact_sheet(
    frame: &SynthFrame,
    gt: Option<&SynthPairGt>,
    flow_to_color: FlowToColor,
) -> Result<ColorImage, SynthError> {
    let (w, h) = (frame.color.width, frame.color.height);
    check_size(w, h, frame.depth_m.width, frame.depth_m.height)?;
    check_size(w, h, frame.rigidity.width, frame.rigidity.height)?;
    let mut tiles: Vec<Vec<[u8; 3]>> = vec![
        frame.color.data.clone(),
        depth_to_color(&frame.depth_m.data),
        rigidity_overlay(&frame.color, &frame.rigidity),
    ];
    match gt {
        Some(gt) => {
            check_size(w, h, gt.optical_flow.width, gt.optical_flow.height)?;
            check_size(w, h, gt.occlusion.width, gt.occlusion.height)?;
            check_size(
                w,
                h,
                gt.optical_flow_backward.width,
                gt.optical_flow_backward.height,
            )?;
            for img in [
                flow_to_color(&gt.optical_flow),
                ColorImage {
                    width: w,
                    height: h,
                    data: mask_to_color(&gt.occlusion),
                },
                flow_to_color(&gt.optical_flow_backward),
            ] {
                check_size(w, h, img.width, img.height)?;
                tiles.push(img.data);
            }
        }
        None => tiles.extend(std::iter::repeat_n(vec![[0u8; 3]; w * h], 3)),
    }
    let mut sheet = ColorImage::filled(3 * w, 2 * h, [0, 0, 0]);
    for (n, tile) in tiles.iter().enumerate() {
        let (ox, oy) = ((n % 3) * w, (n / 3) * h);
        for y in 0..h {
            let dst = (oy + y) * 3 * w + ox;
            sheet.data[dst..dst + w].copy_from_slice(&tile[y * w..(y + 1) * w]);
        }
    }
    Ok(sheet)
}
