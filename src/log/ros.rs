//! ROS 2 message bodies as rosbag2 stores them: CDR with the 4-byte encapsulation header
//! (`00 01 00 00` little-endian, `00 00 00 00` big-endian) followed by the fields, aligned
//! relative to the end of that header. Decoding borrows large byte arrays in place.

use byteorder::{BigEndian, LittleEndian};
use serde::{Deserialize, Serialize};

/// Why a CDR message body could not be decoded or encoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// The body is shorter than the encapsulation header.
    #[error("CDR body of {0} bytes is too short for the 4-byte encapsulation header")]
    TooShort(usize),
    /// The encapsulation kind is not plain CDR (e.g. XCDR2 or parameter lists).
    #[error("unsupported CDR encapsulation {0:#06x} (expected plain CDR 0x0000/0x0001)")]
    Encapsulation(u16),
    /// The fields do not parse (lying lengths, truncation, bad UTF-8).
    #[error("malformed CDR: {0}")]
    Malformed(#[from] cdr_encoding::Error),
}

/// Decodes a CDR body (with encapsulation header) into `T`, borrowing from `body`.
pub fn decode_cdr<'de, T: Deserialize<'de>>(body: &'de [u8]) -> Result<T, CdrError> {
    if body.len() < 4 {
        return Err(CdrError::TooShort(body.len()));
    }
    let kind = u16::from_be_bytes([body[0], body[1]]);
    let payload = &body[4..];
    let (value, _) = match kind {
        0x0001 => cdr_encoding::from_bytes::<T, LittleEndian>(payload)?,
        0x0000 => cdr_encoding::from_bytes::<T, BigEndian>(payload)?,
        other => return Err(CdrError::Encapsulation(other)),
    };
    Ok(value)
}

/// Encodes `value` as a little-endian CDR body with its encapsulation header.
pub fn encode_cdr<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::new();
    encode_cdr_into(value, &mut out)?;
    Ok(out)
}

/// [`encode_cdr`] into `out`, which is cleared first: a writer that keeps one buffer
/// encodes a stream of 640×480 images without reallocating or faulting in new pages.
pub fn encode_cdr_into<T: Serialize>(value: &T, out: &mut Vec<u8>) -> Result<(), CdrError> {
    out.clear();
    out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut *out, value)?;
    Ok(())
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds since the epoch.
    pub sec: i32,
    /// Nanoseconds within the second, `[0, 1e9)`.
    pub nanosec: u32,
}

impl Time {
    /// The stamp in nanoseconds; `None` for negative times or an out-of-range nanosec.
    pub fn to_ns(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }

    /// The time of a nanosecond stamp (saturating at the end of `i32` seconds).
    pub fn from_ns(stamp_ns: u64) -> Self {
        let sec = (stamp_ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        Self {
            sec,
            nanosec: (stamp_ns % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header<'a> {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame of the data.
    #[serde(borrow)]
    pub frame_id: std::borrow::Cow<'a, str>,
}

/// `sensor_msgs/msg/Image`; `data` borrows the message buffer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Image<'a> {
    /// Stamp and optical frame.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, ...).
    #[serde(borrow)]
    pub encoding: std::borrow::Cow<'a, str>,
    /// 1 when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row, including padding.
    pub step: u32,
    /// `step * height` bytes.
    #[serde(borrow, with = "serde_bytes")]
    pub data: std::borrow::Cow<'a, [u8]>,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage<'a> {
    /// Stamp and optical frame.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// `jpeg` or `png` (possibly with a prefix such as `rgb8; jpeg compressed bgr8`).
    #[serde(borrow)]
    pub format: std::borrow::Cow<'a, str>,
    /// The compressed file bytes.
    #[serde(borrow, with = "serde_bytes")]
    pub data: std::borrow::Cow<'a, [u8]>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether a rectified sub-window is requested.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo<'a> {
    /// Stamp and optical frame.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// Distortion model name.
    #[serde(borrow)]
    pub distortion_model: std::borrow::Cow<'a, str>,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Row-major 3×3 intrinsic matrix.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Row-major 3×4 projection matrix.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation, metres.
    pub translation: Vector3,
    /// Rotation as a unit quaternion.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: maps `child_frame_id` coordinates into
/// `header.frame_id` coordinates (`parent_from_child`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped<'a> {
    /// Stamp and parent frame.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// Child frame.
    #[serde(borrow)]
    pub child_frame_id: std::borrow::Cow<'a, str>,
    /// The transform.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TfMessage<'a> {
    /// The transforms.
    #[serde(borrow)]
    pub transforms: Vec<TransformStamped<'a>>,
}

/// `sensor_msgs/msg/PointField`: one field of a [`PointCloud2`] point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointField<'a> {
    /// Field name (`x`, `y`, `z`, ...).
    #[serde(borrow)]
    pub name: std::borrow::Cow<'a, str>,
    /// Byte offset in the point.
    pub offset: u32,
    /// Datatype: [`PointField::UINT8`], [`PointField::FLOAT32`], ...
    pub datatype: u8,
    /// Elements in the field.
    pub count: u32,
}

impl PointField<'_> {
    /// `datatype` of an unsigned byte.
    pub const UINT8: u8 = 2;
    /// `datatype` of a 32-bit float.
    pub const FLOAT32: u8 = 7;
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2<'a> {
    /// Stamp and the frame of the points.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// Rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The layout of a point.
    #[serde(borrow)]
    pub fields: Vec<PointField<'a>>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    #[serde(borrow, with = "serde_bytes")]
    pub data: std::borrow::Cow<'a, [u8]>,
    /// True when no point has a NaN coordinate.
    pub is_dense: bool,
}

/// `rigidflow_msgs/msg/PairStats` (`schemas/ros2/rigidflow_msgs/msg/PairStats.msg`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairStats<'a> {
    /// Frame t's stamp and optical frame.
    #[serde(borrow)]
    pub header: Header<'a>,
    /// Frame t+1's stamp.
    pub stamp_next: Time,
    /// Index of the pair in the stream, from 0.
    pub pair_index: u64,
    /// Sampled points that entered the pose refinement.
    pub points_used: u32,
    /// Points within the outlier gate at convergence.
    pub inliers: u32,
    /// Fraction of frame-t pixels classified rigid.
    pub rigid_ratio: f32,
    /// Final robust reprojection residual, pixels.
    pub residual_px: f32,
    /// Iterations the refinement ran.
    pub iterations: u32,
    /// False when the refinement failed and the initial pose was kept.
    pub refined: bool,
    /// Where the flow came from (`dis`, `gt`).
    #[serde(borrow)]
    pub flow_source: std::borrow::Cow<'a, str>,
    /// Where the rigidity came from (`rtn`, `gt`, `none`).
    #[serde(borrow)]
    pub rigidity_source: std::borrow::Cow<'a, str>,
    /// How the pose was estimated (`refine`, `ransac`; `+direct` appended when the dense
    /// RGB-D alignment's pose was kept).
    #[serde(borrow)]
    pub pose_source: std::borrow::Cow<'a, str>,
}

impl PairStats<'_> {
    /// `(stamp_ns, points_used, inliers, residual_px)`, for printing.
    pub fn into_summary(self) -> (u64, u32, u32, f32) {
        (
            self.header.stamp.to_ns().unwrap_or(0),
            self.points_used,
            self.inliers,
            self.residual_px,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;

    fn image() -> Image<'static> {
        Image {
            header: Header {
                stamp: Time { sec: 5, nanosec: 7 },
                frame_id: "cam".into(),
            },
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 3,
            data: Cow::Owned(vec![1, 2, 3, 4, 5, 6]),
        }
    }

    #[test]
    fn image_round_trips_and_borrows_its_pixels() {
        let body = encode_cdr(&image()).unwrap();
        let back: Image = decode_cdr(&body).unwrap();
        assert_eq!(back, image());
        assert!(
            matches!(back.data, Cow::Borrowed(_)),
            "pixels are not copied"
        );
    }

    #[test]
    fn layout_matches_ros2_cdr() {
        // Header.stamp (8) + frame_id (4 len + "cam\0") = 16, then height, width at 4-byte
        // alignment, as rmw's CDR writes it.
        let body = encode_cdr(&image()).unwrap();
        assert_eq!(&body[..4], &[0, 1, 0, 0]);
        assert_eq!(&body[4..8], &5i32.to_le_bytes());
        assert_eq!(&body[12..16], &4u32.to_le_bytes());
        assert_eq!(&body[16..20], b"cam\0");
        assert_eq!(&body[20..24], &2u32.to_le_bytes());
    }

    #[test]
    fn truncated_and_lying_bodies_are_errors() {
        let body = encode_cdr(&image()).unwrap();
        for n in 0..body.len() {
            assert!(decode_cdr::<Image>(&body[..n]).is_err(), "cut at {n}");
        }
        let mut lying = body.clone();
        // data length field: claim 4 GiB.
        let at = body.len() - 6 - 4;
        lying[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_cdr::<Image>(&lying).is_err());
        assert!(matches!(
            decode_cdr::<Image>(&[0, 9, 0, 0, 1]),
            Err(CdrError::Encapsulation(9))
        ));
    }

    #[test]
    fn time_conversions() {
        assert_eq!(Time::from_ns(1_500_000_001).to_ns(), Some(1_500_000_001));
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .to_ns(),
            None
        );
        assert_eq!(
            Time {
                sec: 1,
                nanosec: 1_000_000_000
            }
            .to_ns(),
            None
        );
    }
}
