//! Pictures of a pair for image viewers, as JPEG `CompressedImage`s: the rigidity mask
//! over frame t's colour image, and the flows of equations 4-5 (and the optical flow) on
//! the Middlebury colour wheel that the `.rrd` recording uses, at one scale per pair so
//! the three flows compare.

use crate::frame::{ColorImage, FlowField, Mask, Plane};
use crate::refine::is_rigid;
use crate::viz::images::{encode_jpeg, FlowColorTable};

/// JPEG quality of the renderings.
pub const JPEG_QUALITY: u8 = 85;

/// Colour of moving pixels in the overlay.
const MOVING_RGB: [u16; 3] = [255, 40, 40];

/// Frame t's colour image with moving pixels tinted red (60 %) and static ones as they
/// are; a mask of another size is an error saying so.
pub fn rigidity_overlay(color: &ColorImage, rigidity: &Mask) -> Result<ColorImage, String> {
    if (color.width, color.height) != (rigidity.width, rigidity.height) {
        return Err(format!(
            "the mask is {}×{} but the colour image {}×{}",
            rigidity.width, rigidity.height, color.width, color.height
        ));
    }
    let data = color
        .data
        .iter()
        .zip(&rigidity.data)
        .map(|(c, &m)| {
            if is_rigid(m) {
                *c
            } else {
                std::array::from_fn(|i| ((c[i] as u16 * 2 + MOVING_RGB[i] * 3) / 5) as u8)
            }
        })
        .collect();
    Ok(Plane {
        width: color.width,
        height: color.height,
        data,
    })
}

/// `flow` on the colour wheel saturating at `scale_px` (the pair's
/// [`crate::viz::images::flow_scale`], so its flows compare).
pub fn flow_picture(flow: &FlowField, scale_px: f32) -> ColorImage {
    FlowColorTable::shared().picture(flow, scale_px)
}

/// A picture as JPEG bytes.
pub fn jpeg(img: &ColorImage) -> Result<Vec<u8>, String> {
    encode_jpeg(img, JPEG_QUALITY)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Moving pixels turn red, static ones keep their colour.
    #[test]
    fn overlay_tints_moving_pixels() {
        let color = Plane::from_vec(2, 1, vec![[10, 20, 30], [10, 20, 30]]).unwrap();
        let mask = Plane::from_vec(2, 1, vec![255, 0]).unwrap();
        let o = rigidity_overlay(&color, &mask).unwrap();
        assert_eq!(o.data[0], [10, 20, 30]);
        assert!(
            o.data[1][0] > 150 && o.data[1][1] < 40 && o.data[1][2] < 40,
            "{:?}",
            o.data[1]
        );
        let small = Plane::from_vec(1, 1, vec![255]).unwrap();
        assert!(rigidity_overlay(&color, &small).is_err());
    }
}
