//! Pinhole intrinsics and rigid transforms (paper section 3: the camera model behind
//! equations 3-5).
//!
//! Camera coordinates are the optical frame: x right, y down, z forward, metres.
//! Rigid motions are `nalgebra::Isometry3<f64>` named by what they map, e.g.
//! `cam1_from_cam0 * p0` takes a point in frame-t camera coordinates to frame t+1.

use nalgebra::{Isometry3, Point2, Point3};

/// A rigid transform in 3D (SE(3)).
pub type Se3 = Isometry3<f64>;

/// Pinhole intrinsics of a camera without distortion, in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at integer coordinates).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// Intrinsics from focal lengths and principal point.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { fx, fy, cx, cy }
    }

    /// True when the focal lengths are positive and everything is finite.
    pub fn is_valid(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.cx.is_finite()
            && self.cy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<Point2<f64>> {
        (p_cam.z > 0.0).then(|| {
            Point2::new(
                self.fx * p_cam.x / p_cam.z + self.cx,
                self.fy * p_cam.y / p_cam.z + self.cy,
            )
        })
    }

    /// Back-projects pixel `(u, v)` at depth `depth_m` (along z) to a camera-frame point.
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, depth_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) / self.fx * depth_m,
            (v - self.cy) / self.fy * depth_m,
            depth_m,
        )
    }

    /// The same camera seen at a resolution scaled by `sx` horizontally and `sy`
    /// vertically (pixel-centre convention: `c' = (c + 0.5) s - 0.5`).
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_unproject() {
        let k = Intrinsics::new(525.0, 520.0, 319.5, 239.5);
        let p = k.unproject(100.25, 300.5, 2.5);
        let uv = k.project(&p).expect("in front");
        assert!((uv.x - 100.25).abs() < 1e-12 && (uv.y - 300.5).abs() < 1e-12);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn scaling_keeps_the_ray_of_a_pixel_centre() {
        let k = Intrinsics::new(500.0, 500.0, 319.5, 239.5);
        let half = k.scaled(0.5, 0.5);
        // The centre of full-res pixel (1.5-0.5 ...) maps to the half-res image centre.
        assert!((half.cx - 159.5).abs() < 1e-12 && (half.fx - 250.0).abs() < 1e-12);
    }
}
