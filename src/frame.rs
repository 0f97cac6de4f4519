//! Image planes and the RGB-D frame that every stage consumes.
//!
//! A [`Plane`] is a dense row-major image of one pixel type; the pipeline's planes are
//! colour (`[u8; 3]`), depth in metres (`f32`, 0 = invalid), flow (`[f32; 2]`, pixels)
//! and masks (`u8`). The source of ARCHITECTURE.md "The pipeline" produces
//! [`RgbdFrame`].

use crate::camera::Intrinsics;

/// A dense, row-major image whose pixels are `T`, with no row padding.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane<T> {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` pixels, row after row.
    pub data: Vec<T>,
}

impl<T: Clone> Plane<T> {
    /// A plane of `width × height` pixels, all set to `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }
}

impl<T> Plane<T> {
    /// Wraps `data`; `None` when its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Option<Self> {
        (data.len() == width.checked_mul(height)?).then_some(Self {
            width,
            height,
            data,
        })
    }

    /// The pixel at column `x`, row `y` (panics out of bounds, like slice indexing).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> &T {
        &self.data[y * self.width + x]
    }

    /// Mutable access to the pixel at column `x`, row `y`.
    #[inline]
    pub fn at_mut(&mut self, x: usize, y: usize) -> &mut T {
        &mut self.data[y * self.width + x]
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True for a plane with no pixels.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// `Ok` when the plane is `expected` = `(width, height)` and holds that many pixels;
    /// otherwise the `(width, height)` it declares, for the caller's size error.
    pub fn check_size(&self, expected: (usize, usize)) -> Result<(), (usize, usize)> {
        let found = (self.width, self.height);
        if found == expected && self.data.len() == found.0 * found.1 {
            Ok(())
        } else {
            Err(found)
        }
    }

    /// Row `y` as a slice.
    pub fn row(&self, y: usize) -> &[T] {
        &self.data[y * self.width..(y + 1) * self.width]
    }
}

/// 8-bit RGB colour image.
pub type ColorImage = Plane<[u8; 3]>;
/// Depth in metres; 0 marks an invalid pixel (NaN, inf, negative and 0 in the input).
pub type DepthImage = Plane<f32>;
/// Dense 2D flow in pixels: `(du, dv)` from a pixel of frame t to frame t+1.
pub type FlowField = Plane<[f32; 2]>;
/// A byte mask (the meaning of 0 and 255 is given where it is used).
pub type Mask = Plane<u8>;

/// One colour frame with its registered depth, as the decode stage delivers it.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdFrame {
    /// Header stamp of the colour image, nanoseconds.
    pub stamp_ns: u64,
    /// Position of this frame in the stream, from 0.
    pub seq: u64,
    /// Colour, RGB8.
    pub color: ColorImage,
    /// Depth in metres registered to colour, invalid = 0.
    pub depth_m: DepthImage,
    /// Pinhole intrinsics of the colour camera.
    pub intrinsics: Intrinsics,
}

/// Maps a raw depth reading in metres to the frame convention: NaN, ±inf, negative
/// and zero all become 0 ("invalid").
#[inline]
pub fn sanitize_depth_m(depth_m: f32) -> f32 {
    if depth_m.is_finite() && depth_m > 0.0 {
        depth_m
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sanitize_depth_maps_every_invalid_reading_to_zero() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 0.0, -0.0] {
            assert_eq!(sanitize_depth_m(bad), 0.0, "{bad}");
        }
        assert_eq!(sanitize_depth_m(1.25), 1.25);
    }

    #[test]
    fn from_vec_checks_length() {
        assert!(Plane::from_vec(2, 3, vec![0u8; 6]).is_some());
        assert!(Plane::from_vec(2, 3, vec![0u8; 5]).is_none());
        assert!(Plane::<u8>::from_vec(usize::MAX, 2, vec![]).is_none());
    }
}
