//! The moving regions of a rigidity mask: its 4-connected sets of moving pixels (< 128),
//! labelled by runs and union-find, so the work per pixel is one comparison. The depth
//! guide keeps small regions as they are (`refine::depth_guide`); the calibrated output
//! decision judges each region as a whole (`refine::explained`).

use crate::frame::{DepthImage, Mask};
use crate::motion::valid_depth;
use crate::refine::is_rigid;

/// The label of a rigid pixel in [`MovingRegions::label`].
pub const NO_REGION: u32 = u32::MAX;

/// The moving regions of a mask.
#[derive(Clone, Debug)]
pub struct MovingRegions {
    /// Per pixel (row-major): its region, `0..count`, or [`NO_REGION`] where rigid.
    pub label: Vec<u32>,
    /// Pixels in each region.
    pub area: Vec<usize>,
}

impl MovingRegions {
    /// Labels the 4-connected moving regions of `rigidity`, in raster order of their
    /// first pixel.
    pub fn new(rigidity: &Mask) -> Self {
        Self::label(rigidity, |_, _| true)
    }

    /// Labels the moving regions of `rigidity` whose neighbouring pixels also lie on one
    /// surface of `depth_m`: two valid depths within `ratio` of each other, or both
    /// invalid. A mask that spills from a person onto the floor behind them becomes two
    /// regions, split at the depth edge. `depth_m` must have the mask's size.
    pub fn on_surfaces(rigidity: &Mask, depth_m: &DepthImage, ratio: f32) -> Self {
        let d = &depth_m.data;
        Self::label(rigidity, |i, j| match (d.get(i), d.get(j)) {
            (Some(&a), Some(&b)) => {
                let (va, vb) = (valid_depth(a), valid_depth(b));
                if va && vb {
                    a.max(b) <= a.min(b) * ratio
                } else {
                    !va && !vb
                }
            }
            _ => false,
        })
    }

    /// Labels the moving regions whose 4-neighbours `i`, `j` (pixel indices) are joined
    /// when `joined(i, j)`.
    fn label(rigidity: &Mask, joined: impl Fn(usize, usize) -> bool) -> Self {
        let w = rigidity.width;
        // Runs (row, x0, x1) of joined moving pixels, in raster order.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for (y, row) in rigidity.data.chunks(w.max(1)).enumerate() {
            let mut x = 0;
            while x < row.len() {
                if is_rigid(row[x]) {
                    x += 1;
                    continue;
                }
                let x0 = x;
                x += 1;
                while x < row.len() && !is_rigid(row[x]) && joined(y * w + x - 1, y * w + x) {
                    x += 1;
                }
                runs.push((y, x0, x));
            }
        }
        let mut parent: Vec<usize> = (0..runs.len()).collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        // `above`: the runs of row y - 1, as a range of `runs`; `row_start`: row y's first.
        let (mut above, mut row_start) = (0..0, 0);
        for i in 0..runs.len() {
            let (y, x0, x1) = runs[i];
            if i > 0 && runs[i - 1].0 != y {
                // Run i starts a row; the row just finished touches it only if adjacent.
                above = if runs[i - 1].0 + 1 == y {
                    row_start..i
                } else {
                    i..i
                };
                row_start = i;
            }
            for j in above.clone() {
                let (_, a0, a1) = runs[j];
                let touching = (a0.max(x0)..a1.min(x1)).any(|x| joined((y - 1) * w + x, y * w + x));
                if touching {
                    let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                    parent[ri.max(rj)] = ri.min(rj);
                }
            }
        }
        // Compact labels: a root's label is given when its first run is met (roots are
        // the smallest run index of their set, so labels follow the raster order).
        let mut compact = vec![NO_REGION; runs.len()];
        let mut area = Vec::new();
        let mut label = vec![NO_REGION; rigidity.len()];
        for (i, &(y, x0, x1)) in runs.iter().enumerate() {
            let r = root(&mut parent, i);
            if compact[r] == NO_REGION {
                compact[r] = area.len() as u32;
                area.push(0);
            }
            let l = compact[r];
            area[l as usize] += x1 - x0;
            label[y * w + x0..y * w + x1].fill(l);
        }
        Self { label, area }
    }

    /// Number of regions.
    pub fn count(&self) -> usize {
        self.area.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    /// Two moving blobs joined only diagonally are two regions (4-connectivity); a
    /// U-shape whose arms meet only in a later row is one; rigid pixels have no label.
    #[test]
    fn regions_are_four_connected() {
        #[rustfmt::skip]
        let m = Plane::from_vec(6, 4, vec![
            0, 255, 255, 0, 255, 0,
            255, 0, 255, 0, 255, 0,
            255, 255, 255, 0, 0, 0,
            255, 255, 255, 255, 255, 255,
        ]).unwrap();
        let r = MovingRegions::new(&m);
        assert_eq!(r.count(), 3);
        assert_eq!(r.area, vec![1, 7, 1]);
        assert_eq!(r.label[0], 0);
        assert_eq!(r.label[3], 1);
        assert_eq!(r.label[5], 1, "the U's right arm joins in row 2");
        assert_eq!(r.label[7], 2, "diagonal to pixel 0: its own region");
        assert_eq!(r.label[1], NO_REGION);
    }

    /// A moving run that crosses a depth edge is two regions on surfaces; rows join
    /// only where a column continues the surface; invalid depth joins invalid depth.
    #[test]
    fn surfaces_split_at_depth_edges() {
        let m = Plane::filled(4, 2, 0u8);
        #[rustfmt::skip]
        let depth = Plane::from_vec(4, 2, vec![
            1.0, 1.05, 3.0, 0.0,
            2.0, 1.0, 3.1, 0.0,
        ]).unwrap();
        let r = MovingRegions::on_surfaces(&m, &depth, 1.1);
        // Row 0: {1.0, 1.05}, {3.0}, {hole}; row 1: {2.0}, {1.0}, {3.1}, {hole}.
        assert_eq!(r.label[0], r.label[1]);
        assert_eq!(r.label[5], r.label[1], "1.0 under 1.05");
        assert_ne!(r.label[4], r.label[0], "2.0 under 1.0: another surface");
        assert_eq!(r.label[6], r.label[2]);
        assert_eq!(r.label[7], r.label[3], "holes join holes");
        assert_ne!(r.label[3], r.label[2]);
        assert_eq!(r.count(), 4);
        assert_eq!(MovingRegions::new(&m).count(), 1);
    }
}
