//! Per-frame ray casting: the scene's primitives in camera coordinates, culled into
//! screen tiles by the projection of their bounding boxes (clipped at the near plane)
//! and sorted near to far, so that a pixel tests only the few primitives that can cover
//! it and stops once the nearest hit is closer than anything left.

use nalgebra::{Matrix3, Vector3};

use super::shape::{intersect, Face, Placement, ShapeKind};
use crate::camera::{Intrinsics, Se3};

/// Hits closer than this to the camera are ignored (a near clipping plane), metres.
pub(crate) const NEAR_M: f64 = 0.05;
/// Side of a culling tile, pixels.
pub(crate) const TILE: usize = 16;
/// Index of "no primitive" in id buffers.
pub(crate) const NO_HIT: u32 = u32::MAX;

/// A primitive in the camera coordinates of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CameraPrim {
    /// Canonical shape.
    pub kind: ShapeKind,
    /// Linear part of camera-from-canonical.
    pub cam_from_canon: Matrix3<f64>,
    /// Translation of camera-from-canonical (the centre in camera coordinates).
    pub center: Vector3<f64>,
    /// Inverse of `cam_from_canon`.
    pub canon_from_cam: Matrix3<f64>,
    /// The camera centre in canonical coordinates.
    pub origin_canon: Vector3<f64>,
    /// Lower bound of the depth of any of its points (at least `NEAR_M`).
    pub min_depth: f64,
}

/// A ray's first hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RayHit {
    /// Primitive index.
    pub prim: u32,
    /// Depth (the ray parameter for `d.z = 1`).
    pub t: f64,
    /// Face hit.
    pub face: Face,
    /// Hit point in the primitive's canonical coordinates.
    pub canonical: Vector3<f64>,
}

/// The scene as one camera sees it at one instant, ready for casting rays.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct FrameGeometry {
    width: usize,
    height: usize,
    intrinsics: Intrinsics,
    inv_fx: f64,
    inv_fy: f64,
    /// Primitives in camera coordinates, in scene order.
    pub prims: Vec<CameraPrim>,
    tiles_x: usize,
    tile_start: Vec<u32>,
    tile_items: Vec<u32>,
    background: usize,
}

impl FrameGeometry {
    /// Prepares `placements` (world) of primitives of shapes `kinds` for a camera at
    /// `world_from_camera`; primitive `background` (the room) is tested by every ray.
    pub(crate) fn new(
        placements: &[Placement],
        kinds: &[ShapeKind],
        background: usize,
        world_from_camera: &Se3,
        intrinsics: &Intrinsics,
        width: usize,
        height: usize,
    ) -> Self {
        let camera_from_world = world_from_camera.inverse();
        let r_cw = *camera_from_world.rotation.to_rotation_matrix().matrix();
        let t_cw = camera_from_world.translation.vector;
        let tiles_x = width.div_ceil(TILE);
        let tiles_y = height.div_ceil(TILE);
        let mut prims = Vec::with_capacity(placements.len());
        let mut rects: Vec<Option<[usize; 4]>> = Vec::with_capacity(placements.len());
        for (i, (p, &kind)) in placements.iter().zip(kinds).enumerate() {
            let rot = r_cw * p.rotation;
            let center = r_cw * p.translation + t_cw;
            let h = p.half_extents;
            let cam_from_canon = rot * Matrix3::from_diagonal(&h);
            let inv_h = Vector3::new(1.0 / h.x, 1.0 / h.y, 1.0 / h.z);
            let canon_from_cam = Matrix3::from_diagonal(&inv_h) * rot.transpose();
            let origin_canon = canon_from_cam * (-center);
            let (rect, min_depth) =
                screen_rect(&cam_from_canon, &center, intrinsics, width, height);
            prims.push(CameraPrim {
                kind,
                cam_from_canon,
                center,
                canon_from_cam,
                origin_canon,
                min_depth,
            });
            rects.push(if i == background { None } else { rect });
        }
        // Two passes: count per tile, then fill; then sort each tile near to far.
        let mut counts = vec![0u32; tiles_x * tiles_y];
        for r in rects.iter().flatten() {
            for ty in r[2]..=r[3] {
                for tx in r[0]..=r[1] {
                    counts[ty * tiles_x + tx] += 1;
                }
            }
        }
        let mut tile_start = Vec::with_capacity(counts.len() + 1);
        let mut acc = 0u32;
        tile_start.push(0);
        for c in &counts {
            acc += c;
            tile_start.push(acc);
        }
        let mut fill: Vec<u32> = tile_start[..counts.len()].to_vec();
        let mut tile_items = vec![0u32; acc as usize];
        for (i, r) in rects.iter().enumerate() {
            if let Some(r) = r {
                for ty in r[2]..=r[3] {
                    for tx in r[0]..=r[1] {
                        let t = ty * tiles_x + tx;
                        tile_items[fill[t] as usize] = i as u32;
                        fill[t] += 1;
                    }
                }
            }
        }
        for t in 0..counts.len() {
            let s = &mut tile_items[tile_start[t] as usize..tile_start[t + 1] as usize];
            s.sort_by(|&a, &b| {
                prims[a as usize]
                    .min_depth
                    .total_cmp(&prims[b as usize].min_depth)
                    .then(a.cmp(&b))
            });
        }
        Self {
            width,
            height,
            intrinsics: *intrinsics,
            inv_fx: 1.0 / intrinsics.fx,
            inv_fy: 1.0 / intrinsics.fy,
            prims,
            tiles_x,
            tile_start,
            tile_items,
            background,
        }
    }

    /// Image width.
    pub(crate) fn width(&self) -> usize {
        self.width
    }

    /// Image height.
    pub(crate) fn height(&self) -> usize {
        self.height
    }

    /// Camera ray direction (z = 1) through pixel position `(u, v)`.
    #[inline]
    pub(crate) fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let k = &self.intrinsics;
        Vector3::new((u - k.cx) * self.inv_fx, (v - k.cy) * self.inv_fy, 1.0)
    }

    /// First hit of the ray through pixel position `(u, v)` (any real position whose
    /// nearest pixel lies in the image).
    #[inline]
    pub(crate) fn cast(&self, u: f64, v: f64) -> Option<RayHit> {
        // Nearest pixel, clamped into the image (`as` saturates negatives to 0).
        let px = ((u + 0.5).max(0.0) as usize).min(self.width - 1);
        let py = ((v + 0.5).max(0.0) as usize).min(self.height - 1);
        let tile = (py / TILE) * self.tiles_x + px / TILE;
        self.cast_in_tile(tile, &self.ray(u, v))
    }

    /// First hit of ray `d` among the background and the primitives of `tile`. Every
    /// primitive lies inside the room, so the room is tested only when no primitive
    /// was hit.
    #[inline]
    fn cast_in_tile(&self, tile: usize, d: &Vector3<f64>) -> Option<RayHit> {
        let mut best_t = f64::INFINITY;
        let mut best: Option<(u32, Face, Vector3<f64>)> = None;
        let items =
            &self.tile_items[self.tile_start[tile] as usize..self.tile_start[tile + 1] as usize];
        for &i in items {
            let p = &self.prims[i as usize];
            if p.min_depth >= best_t {
                break;
            }
            let dc = p.canon_from_cam * d;
            if let Some(h) = intersect(p.kind, &p.origin_canon, &dc, NEAR_M, best_t) {
                best_t = h.t;
                best = Some((i, h.face, dc));
            }
        }
        if best.is_none() {
            let bg = &self.prims[self.background];
            let dc = bg.canon_from_cam * d;
            if let Some(h) = intersect(bg.kind, &bg.origin_canon, &dc, NEAR_M, best_t) {
                best_t = h.t;
                best = Some((self.background as u32, h.face, dc));
            }
        }
        best.map(|(prim, face, dc)| RayHit {
            prim,
            t: best_t,
            face,
            canonical: self.prims[prim as usize].origin_canon + dc * best_t,
        })
    }

    /// Casts the ray of every pixel, row by row, calling `f(x, y, d, hit)`.
    pub(crate) fn for_each_pixel(
        &self,
        mut f: impl FnMut(usize, usize, &Vector3<f64>, Option<RayHit>),
    ) {
        for y in 0..self.height {
            let row_tile = (y / TILE) * self.tiles_x;
            for x in 0..self.width {
                let d = self.ray(x as f64, y as f64);
                let hit = self.cast_in_tile(row_tile + x / TILE, &d);
                f(x, y, &d, hit);
            }
        }
    }
}

/// Tile rectangle `[tx0, tx1, ty0, ty1]` (inclusive) covered by the projection of the
/// canonical cube `[-1, 1]^3` mapped by `(a, b)`, grown by one pixel, and the smallest
/// depth of the cube; `None` when it is behind the near plane or off screen.
fn screen_rect(
    a: &Matrix3<f64>,
    b: &Vector3<f64>,
    k: &Intrinsics,
    width: usize,
    height: usize,
) -> (Option<[usize; 4]>, f64) {
    let mut corners = [Vector3::zeros(); 8];
    for (i, c) in corners.iter_mut().enumerate() {
        let s = Vector3::new(
            if i & 1 == 0 { -1.0 } else { 1.0 },
            if i & 2 == 0 { -1.0 } else { 1.0 },
            if i & 4 == 0 { -1.0 } else { 1.0 },
        );
        *c = a * s + b;
    }
    let min_z = corners.iter().map(|c| c.z).fold(f64::INFINITY, f64::min);
    let min_depth = min_z.max(NEAR_M);
    let mut bounds = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut any = false;
    let mut add = |p: &Vector3<f64>| {
        let u = k.fx * p.x / p.z + k.cx;
        let v = k.fy * p.y / p.z + k.cy;
        bounds[0] = bounds[0].min(u);
        bounds[1] = bounds[1].max(u);
        bounds[2] = bounds[2].min(v);
        bounds[3] = bounds[3].max(v);
        any = true;
    };
    for c in &corners {
        if c.z >= NEAR_M {
            add(c);
        }
    }
    if min_z < NEAR_M {
        // Clip the 12 edges at the near plane.
        for i in 0..8usize {
            for bit in [1usize, 2, 4] {
                let j = i | bit;
                if j == i {
                    continue;
                }
                let (p, q) = (corners[i], corners[j]);
                if (p.z - NEAR_M) * (q.z - NEAR_M) < 0.0 {
                    let s = (NEAR_M - p.z) / (q.z - p.z);
                    let mut x = p + (q - p) * s;
                    x.z = NEAR_M;
                    add(&x);
                }
            }
        }
    }
    if !any {
        return (None, min_depth);
    }
    let (w, h) = (width as f64, height as f64);
    let u0 = bounds[0] - 1.0;
    let u1 = bounds[1] + 1.0;
    let v0 = bounds[2] - 1.0;
    let v1 = bounds[3] + 1.0;
    if u1 < 0.0 || v1 < 0.0 || u0 > w - 1.0 || v0 > h - 1.0 || !(u0.is_finite() && v0.is_finite()) {
        return (None, min_depth);
    }
    let tx0 = (u0.max(0.0).floor() as usize) / TILE;
    let tx1 = ((u1.min(w - 1.0).ceil()) as usize).min(width - 1) / TILE;
    let ty0 = (v0.max(0.0).floor() as usize) / TILE;
    let ty1 = ((v1.min(h - 1.0).ceil()) as usize).min(height - 1) / TILE;
    (Some([tx0, tx1, ty0, ty1]), min_depth)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3, UnitQuaternion};

    #[test]
    fn tiled_casting_matches_brute_force() {
        // Proves culling never drops a primitive that a ray hits: every pixel's hit
        // equals the nearest hit over all primitives tested without tiles.
        let k = Intrinsics::new(60.0, 60.0, 39.5, 29.5);
        let mut placements = vec![Placement::axis_aligned(
            Vector3::new(0.0, 0.0, 1.5),
            Vector3::new(3.0, 4.0, 1.5),
        )];
        let mut kinds = vec![ShapeKind::RoomInterior];
        for i in 0..30 {
            let f = i as f64;
            let rot = *Rotation3::from_euler_angles(0.3 * f, 0.7 * f, 1.1 * f).matrix();
            placements.push(Placement {
                rotation: rot,
                translation: Vector3::new(
                    (f * 0.37).sin() * 2.0,
                    0.1 * f - 1.0,
                    0.3 + (f * 0.21).cos().abs(),
                ),
                half_extents: Vector3::new(0.1 + 0.01 * f, 0.2, 0.05 + 0.02 * (f % 5.0)),
            });
            kinds.push([ShapeKind::Cuboid, ShapeKind::Ellipsoid, ShapeKind::Cylinder][i % 3]);
        }
        let rot = UnitQuaternion::from_euler_angles(-1.4, 0.0, 0.2);
        let pose = Se3::from_parts(Translation3::new(0.2, -3.0, 1.2), rot);
        let g = FrameGeometry::new(&placements, &kinds, 0, &pose, &k, 80, 60);
        let mut checked = 0;
        g.for_each_pixel(|x, y, d, hit| {
            let mut best: Option<(u32, f64)> = None;
            for (i, p) in g.prims.iter().enumerate() {
                let dc = p.canon_from_cam * d;
                let t_max = best.map_or(f64::INFINITY, |b| b.1);
                if let Some(h) = intersect(p.kind, &p.origin_canon, &dc, NEAR_M, t_max) {
                    best = Some((i as u32, h.t));
                }
            }
            let got = hit.map(|h| (h.prim, h.t));
            assert_eq!(got, best, "pixel {x},{y}");
            checked += 1;
        });
        assert_eq!(checked, 80 * 60);
        // cast() at a pixel centre equals the row-wise pass.
        let h = g.cast(40.0, 30.0).unwrap();
        let p = g.prims[h.prim as usize];
        let point = p.cam_from_canon * h.canonical + p.center;
        assert!((point - g.ray(40.0, 30.0) * h.t).norm() < 1e-9);
    }
}
