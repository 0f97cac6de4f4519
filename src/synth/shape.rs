//! Analytic primitives in their canonical frame and exact ray intersection with them.
//!
//! Every primitive is a canonical shape (cube `[-1, 1]^3`, unit sphere, unit cylinder
//! along z with `|z| <= 1`, or the cube seen from inside for the room) mapped into the
//! world by an affine map (rotation × per-axis half extents + translation). An affine map
//! keeps the ray parameter, so a ray `o + t d` with `d.z = 1` in camera coordinates hits
//! at `t` = depth exactly, in canonical coordinates as in the camera's.
//! Only front faces count (a ray that starts inside a solid does not see it), which keeps
//! every visible surface point the unique first hit of its ray: the property the exact
//! visibility test of `ground_truth` relies on.

use nalgebra::{Matrix3, Vector3};

/// The canonical shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ShapeKind {
    /// The cube `[-1, 1]^3`, seen from outside.
    Cuboid,
    /// The unit sphere (an ellipsoid once mapped).
    Ellipsoid,
    /// `x² + y² <= 1`, `|z| <= 1`, capped.
    Cylinder,
    /// The cube `[-1, 1]^3` seen from inside (the room's walls, floor and ceiling).
    RoomInterior,
}

/// Face index of a hit: for cuboids and rooms `2 * axis + (coordinate > 0)`, for
/// cylinders 0 = mantle, 1 = bottom cap, 2 = top cap, for ellipsoids always 0.
pub(crate) type Face = u8;

/// Where a canonical primitive is at one instant: world point = `rotation ·
/// diag(half_extents) · c + translation` for a canonical point `c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Placement {
    /// Orientation (orthonormal).
    pub rotation: Matrix3<f64>,
    /// Centre in the world, metres.
    pub translation: Vector3<f64>,
    /// Half extents (semi-axes), metres.
    pub half_extents: Vector3<f64>,
}

impl Placement {
    /// An axis-aligned placement.
    pub(crate) fn axis_aligned(center: Vector3<f64>, half_extents: Vector3<f64>) -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: center,
            half_extents,
        }
    }
}

/// A ray hit in canonical coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CanonicalHit {
    /// Ray parameter (the depth when the camera ray has `d.z = 1`).
    pub t: f64,
    /// Which face was hit.
    pub face: Face,
}

/// Slab of one axis of a cube entered from outside: `(t_enter, t_exit)`, or `None` when
/// the ray runs parallel to the slab outside it.
#[inline]
fn slab(o: f64, d: f64) -> Option<(f64, f64)> {
    if d == 0.0 {
        return if o.abs() <= 1.0 {
            Some((f64::NEG_INFINITY, f64::INFINITY))
        } else {
            None
        };
    }
    let inv = 1.0 / d;
    let (a, b) = ((-1.0 - o) * inv, (1.0 - o) * inv);
    Some(if a < b { (a, b) } else { (b, a) })
}

/// First front-face hit of the ray `o + t d` with the canonical shape for `t` in
/// `(t_min, t_max)`.
#[inline(always)]
pub(crate) fn intersect(
    kind: ShapeKind,
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    t_min: f64,
    t_max: f64,
) -> Option<CanonicalHit> {
    match kind {
        ShapeKind::Cuboid => {
            let mut t_enter = f64::NEG_INFINITY;
            let mut t_exit = f64::INFINITY;
            let mut face = 0u8;
            for axis in 0..3 {
                let (a, b) = slab(o[axis], d[axis])?;
                if a > t_enter {
                    t_enter = a;
                    face = 2 * axis as u8 + u8::from(d[axis] < 0.0);
                }
                t_exit = t_exit.min(b);
            }
            (t_enter <= t_exit && t_enter > t_min && t_enter < t_max)
                .then_some(CanonicalHit { t: t_enter, face })
        }
        ShapeKind::RoomInterior => {
            // The exit of the cube from an origin inside it.
            if o.x.abs() > 1.0 || o.y.abs() > 1.0 || o.z.abs() > 1.0 {
                return None;
            }
            let mut t_exit = f64::INFINITY;
            let mut face = 0u8;
            for axis in 0..3 {
                if d[axis] == 0.0 {
                    continue;
                }
                let wall = if d[axis] > 0.0 { 1.0 } else { -1.0 };
                let t = (wall - o[axis]) / d[axis];
                if t < t_exit {
                    t_exit = t;
                    face = 2 * axis as u8 + u8::from(d[axis] > 0.0);
                }
            }
            (t_exit > t_min && t_exit < t_max).then_some(CanonicalHit { t: t_exit, face })
        }
        ShapeKind::Ellipsoid => {
            let a = d.dot(d);
            let b = o.dot(d);
            let c = o.dot(o) - 1.0;
            if c <= 0.0 || b >= 0.0 {
                // Inside, or the sphere lies behind the origin.
                return None;
            }
            let disc = b * b - a * c;
            if disc < 0.0 {
                return None;
            }
            // Numerically stable near root: t = c / (-b + sqrt(disc)).
            let t = c / (-b + disc.sqrt());
            (t > t_min && t < t_max).then_some(CanonicalHit { t, face: 0 })
        }
        ShapeKind::Cylinder => {
            let (tz0, tz1) = slab(o.z, d.z)?;
            let a = d.x * d.x + d.y * d.y;
            let b = o.x * d.x + o.y * d.y;
            let c = o.x * o.x + o.y * o.y - 1.0;
            let (tc0, tc1) = if a == 0.0 {
                if c > 0.0 {
                    return None;
                }
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                ((-b - s) / a, (-b + s) / a)
            };
            let (t_enter, face) = if tc0 > tz0 {
                (tc0, 0u8)
            } else {
                (tz0, if d.z > 0.0 { 1 } else { 2 })
            };
            let t_exit = tc1.min(tz1);
            (t_enter <= t_exit && t_enter > t_min && t_enter < t_max)
                .then_some(CanonicalHit { t: t_enter, face })
        }
    }
}

/// Outward (for the room: into the room) surface normal of the canonical shape at the
/// canonical point `p` on face `face`; not normalised.
#[inline]
pub(crate) fn canonical_normal(kind: ShapeKind, p: &Vector3<f64>, face: Face) -> Vector3<f64> {
    match kind {
        ShapeKind::Cuboid => {
            let axis = (face / 2) as usize;
            let mut n = Vector3::zeros();
            n[axis] = if face % 2 == 1 { 1.0 } else { -1.0 };
            n
        }
        ShapeKind::RoomInterior => {
            let axis = (face / 2) as usize;
            let mut n = Vector3::zeros();
            n[axis] = if face % 2 == 1 { -1.0 } else { 1.0 };
            n
        }
        ShapeKind::Ellipsoid => *p,
        ShapeKind::Cylinder => match face {
            0 => Vector3::new(p.x, p.y, 0.0),
            1 => Vector3::new(0.0, 0.0, -1.0),
            _ => Vector3::new(0.0, 0.0, 1.0),
        },
    }
}

/// True for the planar faces whose texture is a 2D function of the two other
/// coordinates: cuboid and room faces and cylinder caps. Returns the face's normal axis.
#[inline]
pub(crate) fn planar_axis(kind: ShapeKind, face: Face) -> Option<usize> {
    match kind {
        ShapeKind::Cuboid | ShapeKind::RoomInterior => Some((face / 2) as usize),
        ShapeKind::Cylinder if face != 0 => Some(2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn cuboid_hit_is_the_entry_face_and_inside_origins_see_nothing() {
        // Proves slab entry distance and face numbering, and front-face-only culling.
        let hit = intersect(
            ShapeKind::Cuboid,
            &v(0.2, 0.1, -5.0),
            &v(0.0, 0.0, 1.0),
            0.0,
            1e9,
        )
        .unwrap();
        assert!((hit.t - 4.0).abs() < 1e-12);
        assert_eq!(hit.face, 4); // z axis, entered at z = -1
        assert!(intersect(
            ShapeKind::Cuboid,
            &v(0.0, 0.0, 0.0),
            &v(0.0, 0.0, 1.0),
            0.0,
            1e9
        )
        .is_none());
        assert!(intersect(
            ShapeKind::Cuboid,
            &v(3.0, 0.0, -5.0),
            &v(0.0, 0.0, 1.0),
            0.0,
            1e9
        )
        .is_none());
        // t_max culls hits farther than the current nearest.
        assert!(intersect(
            ShapeKind::Cuboid,
            &v(0.2, 0.1, -5.0),
            &v(0.0, 0.0, 1.0),
            0.0,
            3.9
        )
        .is_none());
    }

    #[test]
    fn room_is_seen_from_inside_with_inward_normals() {
        // Proves the exit-face hit of the room and that its normal points into the room.
        let o = v(0.0, 0.5, 0.0);
        let d = v(0.3, 0.0, 1.0);
        let hit = intersect(ShapeKind::RoomInterior, &o, &d, 0.0, 1e9).unwrap();
        assert!((hit.t - 1.0).abs() < 1e-12);
        let p = o + d * hit.t;
        let n = canonical_normal(ShapeKind::RoomInterior, &p, hit.face);
        assert!(n.dot(&d) < 0.0 && (n - v(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn sphere_and_cylinder_hits_lie_on_their_surfaces() {
        // Proves the quadric roots: hit points satisfy the implicit surface equations.
        let o = v(0.3, -0.2, -4.0);
        let d = v(0.01, 0.02, 1.0);
        let s = intersect(ShapeKind::Ellipsoid, &o, &d, 0.0, 1e9).unwrap();
        assert!(((o + d * s.t).norm() - 1.0).abs() < 1e-12);
        let c = intersect(
            ShapeKind::Cylinder,
            &v(-4.0, 0.1, 0.2),
            &v(1.0, 0.0, 0.05),
            0.0,
            1e9,
        )
        .unwrap();
        let p = v(-4.0, 0.1, 0.2) + v(1.0, 0.0, 0.05) * c.t;
        assert_eq!(c.face, 0);
        assert!((p.x * p.x + p.y * p.y - 1.0).abs() < 1e-12);
        let cap = intersect(
            ShapeKind::Cylinder,
            &v(0.1, 0.2, -3.0),
            &v(0.0, 0.0, 1.0),
            0.0,
            1e9,
        )
        .unwrap();
        assert_eq!((cap.face, cap.t), (1, 2.0));
        // Inside the sphere nothing is seen.
        assert!(intersect(ShapeKind::Ellipsoid, &v(0.0, 0.0, 0.5), &d, 0.0, 1e9).is_none());
    }
}
