//! Renders one frame by ray casting: per pixel the primitive hit, the exact depth, the
//! surface normal and a shaded colour (procedural albedo × Lambertian light from an
//! ambient term, a distant light and a ceiling lamp). The id and depth buffers are the
//! basis of the exact ground truth in `ground_truth`.

use nalgebra::Vector3;

use super::raycast::{FrameGeometry, NO_HIT};
use super::scene::Scene;
use super::shape::{canonical_normal, planar_axis};
use super::texture::{albedo, Rgb};
use crate::camera::{Intrinsics, Se3};
use crate::frame::ColorImage;

/// Everything rendering one frame produces.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct RenderBuffers {
    /// Primitive hit per pixel (`NO_HIT` where nothing was hit).
    pub prim: Vec<u32>,
    /// Exact depth per pixel, metres (0 where nothing was hit).
    pub depth_m: Vec<f64>,
    /// Unit surface normal in camera coordinates per pixel.
    pub normal: Vec<[f32; 3]>,
}

/// Lights in the camera coordinates of one frame.
struct CameraLights {
    ambient: f32,
    sun_dir: Vector3<f64>,
    sun: f32,
    lamp_pos: Vector3<f64>,
    lamp: f32,
    tint: Rgb,
}

/// Renders `geometry` (the scene at one instant seen from `world_from_camera`): the
/// buffers and the shaded colour image.
pub(crate) fn render(
    scene: &Scene,
    geometry: &FrameGeometry,
    world_from_camera: &Se3,
    intrinsics: &Intrinsics,
) -> (RenderBuffers, ColorImage) {
    let (w, h) = (geometry.width(), geometry.height());
    let n = w * h;
    let camera_from_world = world_from_camera.inverse();
    let l = &scene.lighting;
    let lights = CameraLights {
        ambient: l.ambient,
        sun_dir: camera_from_world.rotation * l.sun_dir,
        sun: l.sun,
        lamp_pos: (camera_from_world * nalgebra::Point3::from(l.lamp_pos)).coords,
        lamp: l.lamp,
        tint: l.tint,
    };
    let mut out = RenderBuffers {
        prim: vec![NO_HIT; n],
        depth_m: vec![0.0; n],
        normal: vec![[0.0; 3]; n],
    };
    let mut color = ColorImage::filled(w, h, [0, 0, 0]);
    let inv_f = 1.0 / intrinsics.fx.min(intrinsics.fy);
    geometry.for_each_pixel(|x, y, d, hit| {
        let Some(hit) = hit else {
            return;
        };
        let i = y * w + x;
        let prim_idx = hit.prim as usize;
        let cp = &geometry.prims[prim_idx];
        let prim = &scene.primitives[prim_idx];
        let nc = canonical_normal(cp.kind, &hit.canonical, hit.face);
        // Normals map by the inverse transpose of the linear part.
        let n = cp.canon_from_cam.transpose() * nc;
        let n_cam = n * f64::from(1.0 / (n.norm_squared() as f32).sqrt());
        let p_cam = d * hit.t;
        let inv_d = f64::from(1.0 / (d.norm_squared() as f32).sqrt());
        let cos_view = (n_cam.dot(d) * inv_d).abs();
        let footprint_m = hit.t * inv_f / cos_view.max(0.25);
        let mat = scene.material(prim_idx, hit.face);
        let q = hit.canonical.component_mul(&prim.texture_half_extents);
        let base = match planar_axis(cp.kind, hit.face) {
            Some(axis) => {
                let (s, t) = match axis {
                    0 => (q.y, q.z),
                    1 => (q.x, q.z),
                    _ => (q.x, q.y),
                };
                albedo(mat, s, t, u32::from(hit.face), footprint_m)
            }
            None => triplanar(
                mat,
                &q,
                &nc.component_div(&prim.texture_half_extents),
                footprint_m,
            ),
        };
        let shade = shading(&lights, &n_cam, &p_cam);
        let mut rgb = [0u8; 3];
        for c in 0..3 {
            let v = base[c] * shade * lights.tint[c];
            rgb[c] = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        }
        out.prim[i] = hit.prim;
        out.depth_m[i] = hit.t;
        out.normal[i] = [n_cam.x as f32, n_cam.y as f32, n_cam.z as f32];
        color.data[i] = rgb;
    });
    (out, color)
}

/// Blends the planar texture along the three local axes by the normal (curved shapes).
fn triplanar(
    mat: &super::texture::Material,
    q: &Vector3<f64>,
    n_local: &Vector3<f64>,
    footprint_m: f64,
) -> Rgb {
    // Weights |n|^8, normalised: narrow blend zones, so most pixels need one lookup.
    let mut wts = [n_local.x, n_local.y, n_local.z].map(|v| (v * v * v * v).powi(2) as f32);
    let norm = (wts[0] + wts[1] + wts[2]).max(1e-30);
    for v in &mut wts {
        *v /= norm;
    }
    let mut acc = [0.0f32; 3];
    let mut total = 0.0f32;
    for (axis, &wt) in wts.iter().enumerate() {
        if wt < 0.03 {
            continue;
        }
        let (s, t) = match axis {
            0 => (q.y, q.z),
            1 => (q.x, q.z),
            _ => (q.x, q.y),
        };
        let c = albedo(mat, s, t, 10 + axis as u32, footprint_m);
        for k in 0..3 {
            acc[k] += c[k] * wt;
        }
        total += wt;
    }
    let inv = 1.0 / total.max(1e-6);
    [acc[0] * inv, acc[1] * inv, acc[2] * inv]
}

/// Light arriving at a surface point `p` (camera coordinates) with normal `n`.
#[inline]
fn shading(l: &CameraLights, n: &Vector3<f64>, p: &Vector3<f64>) -> f32 {
    let sun = n.dot(&l.sun_dir).max(0.0) as f32 * l.sun;
    let to_lamp = l.lamp_pos - p;
    let dist2 = to_lamp.norm_squared();
    let dist2 = dist2 as f32;
    let lamp = n.dot(&to_lamp).max(0.0) as f32 * l.lamp / (dist2.sqrt() * (1.0 + 0.25 * dist2));
    l.ambient + sun + lamp
}
