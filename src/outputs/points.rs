//! Frame t's 3D points with their rigidity and 3D scene flow (paper section 3, eq. 3) as
//! a `sensor_msgs/msg/PointCloud2`, the form Foxglove's 3D panel and Rerun's MCAP loader
//! draw: every `stride`-th pixel of each `stride`-th row with valid depth, in frame t's
//! optical frame (x right, y down, z forward, metres).
//!
//! Layout of a point (25 bytes, little-endian, packed): `x`, `y`, `z` (FLOAT32, the
//! back-projection of the pixel's depth), `scene_flow_x/y/z` (FLOAT32, metres, frame-t
//! camera coordinates; NaN where the scene flow is unknown) and `rigid` (UINT8: 1 static,
//! 0 moving, the output mask's decision).

use std::borrow::Cow;

use crate::camera::Intrinsics;
use crate::frame::{DepthImage, Mask};
use crate::log::{ros, writer::header};
use crate::motion::SceneFlowField;
use crate::refine::is_rigid;

/// Bytes per point.
pub const POINT_STEP: usize = 25;

/// Points a frame gets at the automatic stride (about; see [`auto_stride`]).
pub const AUTO_POINTS: usize = 20_000;

/// The smallest stride whose grid has at most about [`AUTO_POINTS`] pixels: 2 at
/// 320×240, 4 at 640×480 (19 200 points each).
pub fn auto_stride(width: usize, height: usize) -> usize {
    let ratio = (width * height) as f64 / AUTO_POINTS as f64;
    (ratio.sqrt().ceil() as usize).max(1)
}

/// The field layout of a point.
fn fields() -> Vec<ros::PointField<'static>> {
    let f = |name: &'static str, offset: u32, datatype: u8| ros::PointField {
        name: Cow::Borrowed(name),
        offset,
        datatype,
        count: 1,
    };
    vec![
        f("x", 0, ros::PointField::FLOAT32),
        f("y", 4, ros::PointField::FLOAT32),
        f("z", 8, ros::PointField::FLOAT32),
        f("scene_flow_x", 12, ros::PointField::FLOAT32),
        f("scene_flow_y", 16, ros::PointField::FLOAT32),
        f("scene_flow_z", 20, ros::PointField::FLOAT32),
        f("rigid", 24, ros::PointField::UINT8),
    ]
}

/// The cloud of frame t: depth in metres (0 = invalid), the output mask and the scene
/// flow, all of one size (else an error saying which differs). Unordered (height 1):
/// only pixels with valid depth.
pub fn point_cloud(
    stamp_ns: u64,
    frame_id: &str,
    k: &Intrinsics,
    depth0_m: &DepthImage,
    rigidity: &Mask,
    scene_flow_m: &SceneFlowField,
    stride: usize,
) -> Result<ros::PointCloud2<'static>, String> {
    let stride = stride.max(1);
    let (w, h) = (depth0_m.width, depth0_m.height);
    let mut data = Vec::with_capacity(w.div_ceil(stride) * h.div_ceil(stride) * POINT_STEP);
    for (what, size) in [
        ("rigidity", (rigidity.width, rigidity.height)),
        ("scene flow", (scene_flow_m.width, scene_flow_m.height)),
    ] {
        if size != (w, h) {
            return Err(format!(
                "the {what} is {}×{} but the depth {w}×{h}",
                size.0, size.1
            ));
        }
    }
    {
        for y in (0..h).step_by(stride) {
            for x in (0..w).step_by(stride) {
                let z = *depth0_m.at(x, y);
                if !(z.is_finite() && z > 0.0) {
                    continue;
                }
                let p = k.unproject(x as f64, y as f64, z as f64);
                for v in [p.x as f32, p.y as f32, z] {
                    data.extend_from_slice(&v.to_le_bytes());
                }
                for v in *scene_flow_m.at(x, y) {
                    data.extend_from_slice(&v.to_le_bytes());
                }
                data.push(u8::from(is_rigid(*rigidity.at(x, y))));
            }
        }
    }
    let points = data.len() / POINT_STEP;
    Ok(ros::PointCloud2 {
        header: header(stamp_ns, frame_id),
        height: 1,
        width: points as u32,
        fields: fields(),
        is_bigendian: false,
        point_step: POINT_STEP as u32,
        row_step: (points * POINT_STEP) as u32,
        data: Cow::Owned(data),
        is_dense: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Plane;

    /// The stride keeps a frame near 20 000 points at the common sizes.
    #[test]
    fn auto_stride_sizes() {
        assert_eq!(auto_stride(320, 240), 2);
        assert_eq!(auto_stride(640, 480), 4);
        assert_eq!(auto_stride(160, 120), 1);
        let s = auto_stride(1280, 720);
        assert!((1280 / s) * (720 / s) <= AUTO_POINTS, "{s}");
    }

    /// A point is the pixel's back-projection with its flow and decision; invalid depth
    /// is left out; the layout's fields cover the step exactly.
    #[test]
    fn points_are_back_projected_pixels() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 1.0,
            cy: 1.0,
        };
        let depth = Plane::from_vec(2, 2, vec![2.0, 0.0, 1.0, 4.0]).unwrap();
        let mask = Plane::from_vec(2, 2, vec![255, 255, 0, 255]).unwrap();
        let flow = Plane::from_vec(
            2,
            2,
            vec![[0.1, 0.2, 0.3], [0.0; 3], [f32::NAN; 3], [0.0, 0.0, -0.5]],
        )
        .unwrap();
        let c = point_cloud(7, "cam", &k, &depth, &mask, &flow, 1).unwrap();
        assert_eq!((c.width, c.height, c.data.len()), (3, 1, 3 * POINT_STEP));
        let f32_at = |i: usize, off: usize| {
            let b = &c.data[i * POINT_STEP + off..i * POINT_STEP + off + 4];
            f32::from_le_bytes([b[0], b[1], b[2], b[3]])
        };
        // Pixel (0, 0) at 2 m: x = (0 - 1) / 100 * 2.
        assert_eq!(
            [f32_at(0, 0), f32_at(0, 4), f32_at(0, 8)],
            [-0.02, -0.02, 2.0]
        );
        assert_eq!(f32_at(0, 12), 0.1);
        assert_eq!(c.data[POINT_STEP - 1], 1);
        // Pixel (0, 1): moving, flow unknown.
        assert!(f32_at(1, 12).is_nan());
        assert_eq!(c.data[2 * POINT_STEP - 1], 0);
        assert_eq!(f32_at(2, 8), 4.0);
        let last = c.fields.last().unwrap();
        assert_eq!(last.offset as usize + 1, POINT_STEP);
        let small = Plane::from_vec(1, 1, vec![255]).unwrap();
        let err = point_cloud(7, "cam", &k, &depth, &small, &flow, 1).unwrap_err();
        assert!(err.contains("rigidity is 1×1"), "{err}");
    }
}
