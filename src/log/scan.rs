//! The header pass over a log, the first of the two streaming passes that read the RGB-D
//! stream (ARCHITECTURE.md "Data contract"): [`scan`] reads every message once and decodes
//! only headers, camera info and `/tf`, learning each topic's schema, count, rate, image
//! encoding and stamps ([`LogScan`]); the stream is chosen from it
//! ([`super::discovery`]) and then decoded ([`super::rgbd`]).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use super::image::{self as img, ImageKind};
use super::ros::{self, decode_cdr};
use super::schema;
use super::{LogError, LogReader};
use crate::camera::{Intrinsics, Se3};

/// What the header pass learned about one topic.
#[derive(Clone, Debug, Default)]
pub struct TopicSummary {
    /// Topic name.
    pub topic: String,
    /// Schema name (empty when the channel has none).
    pub schema: String,
    /// Message encoding of the channel.
    pub message_encoding: String,
    /// Schema encoding (`ros2msg`, `ros2idl`, ...; empty without a schema).
    pub schema_encoding: String,
    /// Messages read.
    pub message_count: u64,
    /// First and last log time, nanoseconds.
    pub log_time_range_ns: Option<(u64, u64)>,
    /// Image encoding (or CompressedImage format) of the first message.
    pub image_encoding: Option<String>,
    /// Width and height of the first image (unknown for compressed images).
    pub image_size: Option<(u32, u32)>,
    /// Colour, depth or other, for image topics.
    pub image_kind: Option<ImageKind>,
    /// Header frame id of the first image (the camera's optical frame, as `/tf` names
    /// it; unknown for compressed images).
    pub frame_id: Option<String>,
}

impl TopicSummary {
    /// Messages per second over the topic's log-time span.
    pub fn rate_hz(&self) -> Option<f64> {
        let (a, b) = self.log_time_range_ns?;
        (self.message_count > 1 && b > a)
            .then(|| (self.message_count - 1) as f64 / ((b - a) as f64 * 1e-9))
    }
}

/// A message of an image topic: its header stamp and its place on the topic.
#[derive(Clone, Debug)]
pub(super) struct StampedRef {
    pub(super) stamp_ns: u64,
    pub(super) index_on_topic: u64,
}

/// A `CameraInfo` message: its stamp, its place on the topic, image size and K.
#[derive(Clone, Debug)]
pub(super) struct CameraInfoEntry {
    pub(super) stamp_ns: u64,
    pub(super) index_on_topic: u64,
    pub(super) size: (u32, u32),
    pub(super) intrinsics: Intrinsics,
}

/// A camera pose from `/tf`: `parent_from_child` at `stamp_ns`.
#[derive(Clone, Debug)]
pub struct StampedTransform {
    /// Header stamp.
    pub stamp_ns: u64,
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Maps child coordinates into parent coordinates.
    pub parent_from_child: Se3,
}

/// The result of the header pass over a log.
#[derive(Debug)]
pub struct LogScan {
    /// Every topic, sorted by name.
    pub topics: Vec<TopicSummary>,
    /// Messages read.
    pub messages_read: u64,
    /// Bytes of the file consumed by the pass.
    pub bytes_read: u64,
    /// How the file was read.
    pub mode: super::ReadMode,
    /// The damage that ended the pass early, if any.
    pub damage: Option<LogError>,
    /// Messages that were read but did not decode (malformed CDR, bad stamps), each as
    /// "FILE: topic T, message N: why"; they were skipped.
    pub unreadable: Vec<String>,
    /// `/tf` transforms, in log order.
    pub transforms: Vec<StampedTransform>,
    /// Transforms skipped because their rotation is not a unit quaternion.
    pub invalid_transforms: usize,
    pub(super) image_stamps: HashMap<String, Vec<StampedRef>>,
    pub(super) camera_infos: HashMap<String, Vec<CameraInfoEntry>>,
}

pub(super) fn msg_err(
    path: &Path,
    topic: &str,
    index: u64,
    detail: impl std::fmt::Display,
) -> LogError {
    LogError::Message {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        index,
        detail: detail.to_string(),
    }
}

fn intrinsics_of(info: &ros::CameraInfo) -> Intrinsics {
    Intrinsics::new(info.k[0], info.k[4], info.k[2], info.k[5])
}

/// The rigid transform of a ROS `Transform`; `None` unless its rotation is a unit
/// quaternion (to 1 %, then normalised) and everything is finite.
pub fn se3_of(t: &ros::Transform) -> Option<Se3> {
    let q = nalgebra::Quaternion::new(t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z);
    let norm = q.norm();
    if !(norm.is_finite() && (norm - 1.0).abs() < 1e-2) {
        return None;
    }
    Some(Se3::from_parts(
        nalgebra::Translation3::new(t.translation.x, t.translation.y, t.translation.z),
        nalgebra::UnitQuaternion::from_quaternion(q),
    ))
}

/// The header pass: reads every message once, decoding only headers and camera info.
/// A message whose header cannot be decoded is an error naming it; damage to the file
/// ends the pass and is kept in [`LogScan::damage`].
pub fn scan(reader: &LogReader, progress: impl FnMut(u64)) -> Result<LogScan, LogError> {
    scan_with(reader, None, progress)
}

/// The header pass; the messages of `count_only` topics are counted, not decoded.
pub(super) fn scan_with(
    reader: &LogReader,
    count_only: Option<HashSet<String>>,
    mut progress: impl FnMut(u64),
) -> Result<LogScan, LogError> {
    let path = reader.path();
    let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
    let mut image_stamps: HashMap<String, Vec<StampedRef>> = HashMap::new();
    let mut camera_infos: HashMap<String, Vec<CameraInfoEntry>> = HashMap::new();
    let mut transforms = Vec::new();
    let mut invalid_transforms = 0;
    let mut unreadable = Vec::new();
    let mut damage = None;
    let mut ordinal = 0u64;
    let mut iter = match &count_only {
        Some(topics) => {
            let topics: Vec<&str> = topics.iter().map(String::as_str).collect();
            reader.messages_counting(&topics)?
        }
        None => reader.messages_read_ahead()?,
    };
    for item in iter.by_ref() {
        let message = match item {
            Ok(m) => m,
            Err(e) => {
                // The first damage is the one reported; an indexed log goes on with the
                // chunks after it (a linear scan ends here).
                damage.get_or_insert(e);
                continue;
            }
        };
        if ordinal.is_multiple_of(256) {
            progress(ordinal);
        }
        let channel = &message.channel;
        let schema_name = channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        let entry = topics
            .entry(channel.topic.clone())
            .or_insert_with(|| TopicSummary {
                topic: channel.topic.clone(),
                schema: schema_name.clone(),
                message_encoding: channel.message_encoding.clone(),
                schema_encoding: channel
                    .schema
                    .as_ref()
                    .map(|s| s.encoding.clone())
                    .unwrap_or_default(),
                ..Default::default()
            });
        let index = entry.message_count;
        entry.message_count += 1;
        entry.log_time_range_ns = Some(match entry.log_time_range_ns {
            None => (message.log_time, message.log_time),
            Some((a, b)) => (a.min(message.log_time), b.max(message.log_time)),
        });
        // ROS 2 messages: CDR bodies of a ros2msg/ros2idl schema. Anything else is not
        // decoded (and a discovery error names its encodings).
        let schema_ok = channel
            .schema
            .as_ref()
            .is_some_and(|s| s.encoding == "ros2msg" || s.encoding == "ros2idl");
        let is_cdr = channel.message_encoding == "cdr" && schema_ok;
        let topic = channel.topic.as_str();
        if count_only.as_ref().is_some_and(|c| c.contains(topic)) {
            ordinal += 1;
            continue;
        }
        // A message that does not decode is skipped and counted (the frame it carried
        // cannot pair); the run goes on and reports the loss.
        let decoded = (|| -> Result<Option<ros::Time>, LogError> {
            let mut image_stamp = None;
            match schema_name.as_str() {
                schema::IMAGE if is_cdr => {
                    let m: ros::Image =
                        decode_cdr(&message.data).map_err(|e| msg_err(path, topic, index, e))?;
                    if entry.image_encoding.is_none() {
                        entry.image_encoding = Some(m.encoding.to_string());
                        entry.image_size = Some((m.width, m.height));
                        entry.image_kind = Some(img::kind_of_encoding(&m.encoding));
                        entry.frame_id = Some(m.header.frame_id.to_string());
                    }
                    image_stamp = Some(m.header.stamp);
                }
                schema::COMPRESSED_IMAGE if is_cdr => {
                    let m: ros::CompressedImage =
                        decode_cdr(&message.data).map_err(|e| msg_err(path, topic, index, e))?;
                    if entry.image_encoding.is_none() {
                        let format = m.format.to_string();
                        let depthish = topic.contains("depth")
                            || format.contains("16UC1")
                            || format.contains("compressedDepth");
                        entry.image_kind = Some(if depthish {
                            ImageKind::Depth
                        } else {
                            ImageKind::Color
                        });
                        entry.image_encoding = Some(format);
                    }
                    image_stamp = Some(m.header.stamp);
                }
                schema::CAMERA_INFO if is_cdr => {
                    let m: ros::CameraInfo =
                        decode_cdr(&message.data).map_err(|e| msg_err(path, topic, index, e))?;
                    let stamp_ns = m.header.stamp.to_ns().unwrap_or(message.log_time);
                    camera_infos
                        .entry(topic.to_string())
                        .or_default()
                        .push(CameraInfoEntry {
                            stamp_ns,
                            index_on_topic: index,
                            size: (m.width, m.height),
                            intrinsics: intrinsics_of(&m),
                        });
                }
                schema::TF_MESSAGE if is_cdr => {
                    let m: ros::TfMessage =
                        decode_cdr(&message.data).map_err(|e| msg_err(path, topic, index, e))?;
                    for t in &m.transforms {
                        let Some(pose) = se3_of(&t.transform) else {
                            invalid_transforms += 1;
                            continue;
                        };
                        transforms.push(StampedTransform {
                            stamp_ns: t.header.stamp.to_ns().unwrap_or(message.log_time),
                            parent: t.header.frame_id.to_string(),
                            child: t.child_frame_id.to_string(),
                            parent_from_child: pose,
                        });
                    }
                }
                _ => {}
            }
            Ok(image_stamp)
        })();
        let image_stamp = match decoded {
            Ok(stamp) => stamp,
            Err(e) => {
                unreadable.push(e.to_string());
                None
            }
        };
        if let Some(stamp) = image_stamp {
            let Some(stamp_ns) = stamp.to_ns() else {
                unreadable.push(
                    msg_err(path, topic, index, "negative or malformed header stamp").to_string(),
                );
                ordinal += 1;
                continue;
            };
            image_stamps
                .entry(topic.to_string())
                .or_default()
                .push(StampedRef {
                    stamp_ns,
                    index_on_topic: index,
                });
        }
        ordinal += 1;
    }
    progress(ordinal);
    Ok(LogScan {
        topics: topics.into_values().collect(),
        messages_read: iter.messages_read(),
        bytes_read: iter.bytes_read(),
        mode: reader.mode(),
        damage,
        unreadable,
        transforms,
        invalid_transforms,
        image_stamps,
        camera_infos,
    })
}
