//! Analytic two-frame scenes for the tests of refine/ and motion.rs: planar patches
//! ray-cast into frames t and t+1, with exact depth, forward and backward flow, rigidity
//! and the id of the surface seen at each pixel. One patch can move with its own rigid
//! motion (given in frame-t camera coordinates) while the camera moves by C1.

use nalgebra::{Point3, Vector3};
use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::camera::{Intrinsics, Se3};
use crate::frame::{ColorImage, DepthImage, FlowField, Mask, Plane};

/// A planar patch: centre, two orthonormal in-plane axes and half extents (∞ = a plane).
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    /// Centre, frame-t camera coordinates at time t.
    pub center: Point3<f64>,
    /// First in-plane unit axis.
    pub axis_u: Vector3<f64>,
    /// Second in-plane unit axis, orthogonal to the first.
    pub axis_v: Vector3<f64>,
    /// Half extent along `axis_u`, metres.
    pub half_u: f64,
    /// Half extent along `axis_v`, metres.
    pub half_v: f64,
    /// Moves with the scene's object motion.
    pub moving: bool,
}

impl Surface {
    fn new(center: [f64; 3], u: [f64; 3], v: [f64; 3], half: (f64, f64), moving: bool) -> Self {
        let axis_u = Vector3::from(u).normalize();
        let v = Vector3::from(v);
        let axis_v = (v - axis_u * axis_u.dot(&v)).normalize();
        Self {
            center: Point3::from(center),
            axis_u,
            axis_v,
            half_u: half.0,
            half_v: half.1,
            moving,
        }
    }

    fn moved(&self, m: &Se3) -> Self {
        Self {
            center: m * self.center,
            axis_u: m * self.axis_u,
            axis_v: m * self.axis_v,
            ..*self
        }
    }

    /// Ray parameter of the hit of `origin + t dir`, `t > 0`, inside the patch.
    fn hit(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let n = self.axis_u.cross(&self.axis_v);
        let denom = n.dot(dir);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = n.dot(&(self.center - origin)) / denom;
        let x = origin + dir * t - self.center;
        (t > 1e-9
            && x.dot(&self.axis_u).abs() <= self.half_u
            && x.dot(&self.axis_v).abs() <= self.half_v)
            .then_some(t)
    }
}

/// A two-frame scene.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Camera of both frames.
    pub intrinsics: Intrinsics,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// What the scene is made of.
    pub surfaces: Vec<Surface>,
    /// Camera motion C1.
    pub cam1_from_cam0: Se3,
    /// Motion of the moving surfaces from t to t+1, frame-t camera coordinates.
    pub object_motion: Se3,
}

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Depth, metres, 0 where nothing is seen.
    pub depth: DepthImage,
    /// Colour: a smooth procedural texture fixed to each surface (grey where nothing is
    /// seen), so that brightness is constant along the motion.
    pub color: ColorImage,
    /// Exact flow to the other frame (forward for t, backward for t+1).
    pub flow: FlowField,
    /// 255 on static surfaces, 0 on moving ones (and where nothing is seen).
    pub rigidity: Mask,
    /// Index into `surfaces` of what each pixel sees, -1 for nothing.
    pub surface: Plane<i32>,
}

impl Scene {
    /// A room (tilted back wall at ~4.5 m, floor, left wall, a static box face at 1.6 m)
    /// with a moving panel at ~2.3 m covering about 40 % of the image (`panel_half` in
    /// metres), `width` × `height` pixels (4:3), camera motion of a few cm and degrees.
    pub fn room(width: usize, height: usize, panel_half: (f64, f64), object_motion: Se3) -> Self {
        let f = width as f64 * 0.9375;
        let intrinsics = Intrinsics::new(
            f,
            f,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        );
        let inf = f64::INFINITY;
        let surfaces = vec![
            Surface::new(
                [0.0, 0.0, 4.5],
                [1.0, 0.0, 0.12],
                [0.0, 1.0, 0.05],
                (inf, inf),
                false,
            ),
            Surface::new(
                [0.0, 1.2, 3.0],
                [1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0],
                (inf, inf),
                false,
            ),
            Surface::new(
                [-1.8, 0.0, 3.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                (inf, inf),
                false,
            ),
            Surface::new(
                [-0.5, 0.3, 1.6],
                [1.0, 0.0, 0.3],
                [0.0, 1.0, 0.0],
                (0.25, 0.25),
                false,
            ),
            Surface::new(
                [0.45, -0.05, 2.3],
                [1.0, 0.0, -0.2],
                [0.1, 1.0, 0.0],
                panel_half,
                true,
            ),
        ];
        Self {
            intrinsics,
            width,
            height,
            surfaces,
            cam1_from_cam0: Se3::new(
                Vector3::new(0.04, -0.015, 0.06),
                Vector3::new(0.02, -0.035, 0.012),
            ),
            object_motion,
        }
    }

    fn placed(&self, time: usize) -> Vec<Surface> {
        self.surfaces
            .iter()
            .map(|s| {
                if s.moving && time == 1 {
                    s.moved(&self.object_motion)
                } else {
                    *s
                }
            })
            .collect()
    }

    /// Renders frame `time` (0 = t, 1 = t+1).
    pub fn render(&self, time: usize) -> Frame {
        let (w, h) = (self.width, self.height);
        let k = &self.intrinsics;
        let surfaces = self.placed(time);
        // Camera of this frame in frame-t coordinates, and the map to the other frame.
        let cam_from_0 = if time == 0 {
            Se3::identity()
        } else {
            self.cam1_from_cam0
        };
        let zero_from_cam = cam_from_0.inverse();
        let other_from_0 = if time == 0 {
            self.cam1_from_cam0
        } else {
            Se3::identity()
        };
        let to_other_time = if time == 0 {
            self.object_motion
        } else {
            self.object_motion.inverse()
        };
        let mut frame = Frame {
            depth: DepthImage::filled(w, h, 0.0),
            color: ColorImage::filled(w, h, [128; 3]),
            flow: FlowField::filled(w, h, [f32::NAN; 2]),
            rigidity: Mask::filled(w, h, 0),
            surface: Plane::filled(w, h, -1),
        };
        let origin = zero_from_cam * Point3::origin();
        for y in 0..h {
            for x in 0..w {
                let ray = Vector3::new((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0);
                let dir = zero_from_cam * ray;
                let hit = surfaces
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| s.hit(&origin, &dir).map(|t| (t, i)))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                let Some((t, i)) = hit else { continue };
                let p = origin + dir * t; // frame-t coordinates, at this frame's time
                let z = (cam_from_0 * p).z;
                *frame.depth.at_mut(x, y) = z as f32;
                *frame.surface.at_mut(x, y) = i as i32;
                let moving = surfaces[i].moving;
                *frame.rigidity.at_mut(x, y) = if moving { 0 } else { 255 };
                let p_other = if moving { to_other_time * p } else { p };
                // The texture is a function of the point where it sits at time t.
                let p_t = if moving && time == 1 { p_other } else { p };
                *frame.color.at_mut(x, y) = texture(&p_t);
                if let Some(uv) = k.project(&(other_from_0 * p_other)) {
                    *frame.flow.at_mut(x, y) = [(uv.x - x as f64) as f32, (uv.y - y as f64) as f32];
                }
            }
        }
        frame
    }
}

/// A smooth procedural colour at a point (sinusoids of 0.15-0.6 m wavelength).
fn texture(p: &Point3<f64>) -> [u8; 3] {
    let g = 128.0
        + 45.0 * (11.0 * p.x + 3.0 * p.z).sin() * (9.0 * p.y - 2.0 * p.z).cos()
        + 30.0 * (23.0 * p.y + 17.0 * p.x).sin()
        + 20.0 * (31.0 * p.z - 13.0 * p.y).cos();
    let v = g.clamp(0.0, 255.0) as u8;
    [v, v.saturating_add(10), v.saturating_sub(10)]
}

/// Adds seeded, spatially smooth Gaussian noise to a flow field: independent normal
/// samples of standard deviation `1.5 · rms_px` on a grid of `cell_px` spacing,
/// interpolated bilinearly (which scales the per-pixel deviation by 2/3 on average, so
/// the RMS per component is about `rms_px`). Flow estimators err smoothly, not per pixel,
/// and independent per-pixel noise would fail most forward-backward checks.
pub fn add_flow_noise(flow: &mut FlowField, rms_px: f64, cell_px: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = move || ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let (gw, gh) = (flow.width / cell_px + 2, flow.height / cell_px + 2);
    let sigma = 1.5 * rms_px;
    let nodes: Vec<[f64; 2]> = (0..gw * gh)
        .map(|_| {
            let (a, b) = (uniform(), uniform());
            let r = (-2.0 * a.ln()).sqrt() * sigma;
            let phi = std::f64::consts::TAU * b;
            [r * phi.cos(), r * phi.sin()]
        })
        .collect();
    for y in 0..flow.height {
        for x in 0..flow.width {
            let (gx, gy) = (x as f64 / cell_px as f64, y as f64 / cell_px as f64);
            let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
            let (ax, ay) = (gx - x0 as f64, gy - y0 as f64);
            let n = |i: usize, j: usize, c: usize| nodes[j * gw + i][c];
            let f = flow.at_mut(x, y);
            for (c, v) in f.iter_mut().enumerate() {
                let top = n(x0, y0, c) * (1.0 - ax) + n(x0 + 1, y0, c) * ax;
                let bottom = n(x0, y0 + 1, c) * (1.0 - ax) + n(x0 + 1, y0 + 1, c) * ax;
                *v += (top * (1.0 - ay) + bottom * ay) as f32;
            }
        }
    }
}

/// Translation error (m) and rotation error (rad) of `estimate` against `truth`.
pub fn pose_error(estimate: &Se3, truth: &Se3) -> (f64, f64) {
    let e = truth.inverse() * estimate;
    (e.translation.vector.norm(), e.rotation.angle())
}
