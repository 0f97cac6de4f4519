//! Morphological clean-up of the refinement masks (paper section 4.2; the reference
//! implementation dilates the non-rigid mask with a 5×5 square and erodes the
//! flow-consistent region with a 10×10 square, so that correspondences on object and
//! occlusion boundaries are excluded).
//!
//! Both operations ask "is any marked pixel inside the square around p?", so each mask
//! becomes a summed-area table and is queried only at the pixels that are sampled, in
//! O(1) each. A square of side `s` covers the offsets `-(s/2) ..= s-1-s/2` around a pixel
//! (the usual convention for even sides; side 0 or 1 is the pixel itself). Pixels outside
//! the image are ignored, so the image border neither grows nor erodes a region.

use crate::frame::Mask;

/// Mask value from which a rigidity pixel counts as rigid (255 = rigid, 0 = moving).
pub const RIGID_FROM: u8 = 128;

/// True where a rigidity value means "rigid / static scene".
#[inline]
pub fn is_rigid(value: u8) -> bool {
    value >= RIGID_FROM
}

/// Summed-area table of a binary image: counts of marked pixels in any rectangle.
#[derive(Clone, Debug)]
pub struct SquareCounts {
    width: usize,
    height: usize,
    /// `(height + 1) × (width + 1)`: marked pixels in `[0, y) × [0, x)`.
    integral: Vec<u32>,
}

impl SquareCounts {
    /// The table of the `width × height` image whose pixel `i` (row-major) is marked
    /// when `marked(i)`.
    pub fn new(width: usize, height: usize, marked: impl Fn(usize) -> bool) -> Self {
        let stride = width + 1;
        let mut integral = vec![0u32; stride * (height + 1)];
        for y in 0..height {
            let mut row_sum = 0u32;
            for x in 0..width {
                row_sum += u32::from(marked(y * width + x));
                integral[(y + 1) * stride + x + 1] = integral[y * stride + x + 1] + row_sum;
            }
        }
        Self {
            width,
            height,
            integral,
        }
    }

    /// True when a marked pixel lies in the `side × side` square around `(x, y)`
    /// (clipped to the image), i.e. the dilation of the marked set at `(x, y)`.
    #[inline]
    pub fn any_near(&self, x: usize, y: usize, side: usize) -> bool {
        let side = side.max(1);
        let before = side / 2;
        let after = side - 1 - before;
        let (x0, y0) = (x.saturating_sub(before), y.saturating_sub(before));
        let x1 = (x + after + 1).min(self.width);
        let y1 = (y + after + 1).min(self.height);
        if x0 >= x1 || y0 >= y1 {
            return false;
        }
        let s = self.width + 1;
        let at = |xx: usize, yy: usize| self.integral[yy * s + xx];
        // Summed in an order that cannot underflow: (a + d) >= (b + c) for a table.
        at(x1, y1) + at(x0, y0) > at(x0, y1) + at(x1, y0)
    }
}

/// The cleaned masks of a pair, evaluated at single pixels: the non-rigid parts of the
/// rigidity masks dilated, and the flow-consistent region eroded.
#[derive(Clone, Debug)]
pub struct CleanedMasks {
    moving0: Option<SquareCounts>,
    moving1: Option<SquareCounts>,
    occluded: SquareCounts,
    dilation_side: usize,
    erosion_side: usize,
}

impl CleanedMasks {
    /// Masks of frame t (`rigidity0`, `occlusion`: non-zero = occluded) and optionally of
    /// frame t+1 (`rigidity1`), all of one size. No rigidity means every pixel is rigid
    /// (the "refine only" baseline).
    pub fn new(
        rigidity0: Option<&Mask>,
        rigidity1: Option<&Mask>,
        occlusion: &Mask,
        dilation_side: usize,
        erosion_side: usize,
    ) -> Self {
        let (w, h) = (occlusion.width, occlusion.height);
        let moving = |m: &Mask| SquareCounts::new(w, h, |i| !is_rigid(m.data[i]));
        Self {
            moving0: rigidity0.map(moving),
            moving1: rigidity1.map(moving),
            occluded: SquareCounts::new(w, h, |i| occlusion.data[i] != 0),
            dilation_side,
            erosion_side,
        }
    }

    /// Rigid in frame t after dilating the moving part.
    #[inline]
    pub fn rigid0(&self, x: usize, y: usize) -> bool {
        self.moving0
            .as_ref()
            .is_none_or(|m| !m.any_near(x, y, self.dilation_side))
    }

    /// Rigid in frame t+1 after dilating the moving part (true without a mask).
    #[inline]
    pub fn rigid1(&self, x: usize, y: usize) -> bool {
        self.moving1
            .as_ref()
            .is_none_or(|m| !m.any_near(x, y, self.dilation_side))
    }

    /// Inside the eroded flow-consistent region of frame t.
    #[inline]
    pub fn consistent(&self, x: usize, y: usize) -> bool {
        !self.occluded.any_near(x, y, self.erosion_side)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force dilation at one pixel, the reference for the summed-area table.
    fn any_near_naive(set: &[bool], w: usize, h: usize, x: usize, y: usize, side: usize) -> bool {
        let side = side.max(1) as isize;
        let before = side / 2;
        let after = side - 1 - before;
        let mut any = false;
        for dy in -before..=after {
            for dx in -before..=after {
                let (xx, yy) = (x as isize + dx, y as isize + dy);
                if xx >= 0 && yy >= 0 && xx < w as isize && yy < h as isize {
                    any |= set[yy as usize * w + xx as usize];
                }
            }
        }
        any
    }

    #[test]
    fn summed_area_queries_match_brute_force_for_odd_and_even_sides() {
        // Proves the table implements the square footprint exactly at every pixel,
        // including the asymmetric even-side window and the clipped image border.
        let (w, h) = (23, 17);
        let set: Vec<bool> = (0..w * h).map(|i| (i * 7919) % 37 == 0).collect();
        let counts = SquareCounts::new(w, h, |i| set[i]);
        for side in [0, 1, 2, 3, 5, 10, 40] {
            for y in 0..h {
                for x in 0..w {
                    assert_eq!(
                        counts.any_near(x, y, side),
                        any_near_naive(&set, w, h, x, y, side),
                        "side {side} at ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn even_square_reaches_five_before_and_four_after() {
        // Proves the documented offsets of a side-10 square: -5 ..= 4.
        let counts = SquareCounts::new(20, 1, |i| i == 10);
        let covered: Vec<usize> = (0..20).filter(|&x| counts.any_near(x, 0, 10)).collect();
        // (x, 0) sees pixel 10 when x - 5 <= 10 <= x + 4, i.e. x in 6..=15.
        assert_eq!(covered, (6..=15).collect::<Vec<_>>());
    }

    #[test]
    fn rigid_region_shrinks_by_the_dilation_of_the_moving_part() {
        // Proves that the moving mask grows by the square (side 5 = two pixels each way)
        // and that no rigidity means every pixel is rigid.
        let (w, h) = (12, 12);
        let mut rigidity = Mask::filled(w, h, 255);
        *rigidity.at_mut(6, 6) = 0;
        let occlusion = Mask::filled(w, h, 0);
        let masks = CleanedMasks::new(Some(&rigidity), None, &occlusion, 5, 10);
        for y in 0..h {
            for x in 0..w {
                let near = (x as isize - 6).abs() <= 2 && (y as isize - 6).abs() <= 2;
                assert_eq!(masks.rigid0(x, y), !near, "({x}, {y})");
                assert!(masks.rigid1(x, y) && masks.consistent(x, y));
            }
        }
    }

    #[test]
    fn consistent_region_excludes_the_neighbourhood_of_occlusions() {
        // Proves the erosion of the consistent region: a single occluded pixel removes
        // its whole 3×3 neighbourhood for side 3, and nothing farther.
        let mut occ = Mask::filled(8, 8, 0);
        *occ.at_mut(3, 3) = 255;
        let masks = CleanedMasks::new(None, None, &occ, 5, 3);
        assert!(!masks.consistent(2, 2) && !masks.consistent(4, 4) && !masks.consistent(3, 3));
        assert!(masks.consistent(5, 5) && masks.consistent(3, 5));
        assert!(masks.rigid0(3, 3));
    }
}
