//! Finding the RGB-D stream in a log and turning it into [`RgbdFrame`]s (the source of
//! ARCHITECTURE.md "The pipeline"): topics are found by schema and name (the RealSense
//! ROS 2 names first, or the ones the user gives), colour and depth are associated by
//! header stamp, nearest within a maximum difference, exactly as TUM's `associate.py` does
//! (all candidate pairs sorted by |Δt|, taken greedily), and each pair is decoded with its
//! camera intrinsics.
//!
//! Reading is two streaming passes: [`scan`] reads headers only (counts, stamps,
//! encodings, camera info; [`scan_input`] counts the topics that cannot be part of the
//! stream from the message index); [`RgbdReader`] then decodes just the paired messages.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use super::image::{self as img, ImageKind};
use super::ros::{self, decode_cdr};
use super::schema;
use super::{LogError, LogReader};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{ColorImage, DepthImage, RgbdFrame};

/// Colour topics of the RealSense ROS 2 wrapper, in order of preference.
pub const REALSENSE_COLOR_TOPICS: &[&str] =
    &["/camera/color/image_raw", "/camera/camera/color/image_raw"];
/// Depth topics of the RealSense ROS 2 wrapper (registered to colour).
pub const REALSENSE_DEPTH_TOPICS: &[&str] = &[
    "/camera/aligned_depth_to_color/image_raw",
    "/camera/camera/aligned_depth_to_color/image_raw",
];
/// Camera-info topics of the RealSense ROS 2 wrapper.
pub const REALSENSE_INFO_TOPICS: &[&str] = &[
    "/camera/color/camera_info",
    "/camera/camera/color/camera_info",
];

/// Default maximum colour-depth stamp difference, as TUM's `associate.py` (0.02 s).
pub const DEFAULT_MAX_DT_NS: u64 = 20_000_000;

/// How to find and pair the RGB-D stream.
#[derive(Clone, Debug)]
pub struct RgbdOptions {
    /// Colour topic; found automatically when `None`.
    pub color_topic: Option<String>,
    /// Depth topic; found automatically when `None`.
    pub depth_topic: Option<String>,
    /// Camera-info topic; found automatically when `None`.
    pub camera_info_topic: Option<String>,
    /// Largest colour-depth stamp difference of a pair, nanoseconds.
    pub max_dt_ns: u64,
    /// Intrinsics to use instead of CameraInfo messages.
    pub intrinsics: Option<Intrinsics>,
}

impl Default for RgbdOptions {
    fn default() -> Self {
        Self {
            color_topic: None,
            depth_topic: None,
            camera_info_topic: None,
            max_dt_ns: DEFAULT_MAX_DT_NS,
            intrinsics: None,
        }
    }
}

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

#[derive(Clone, Debug)]
struct StampedRef {
    stamp_ns: u64,
    index_on_topic: u64,
}

#[derive(Clone, Debug)]
struct CameraInfoEntry {
    stamp_ns: u64,
    index_on_topic: u64,
    size: (u32, u32),
    intrinsics: Intrinsics,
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
    image_stamps: HashMap<String, Vec<StampedRef>>,
    camera_infos: HashMap<String, Vec<CameraInfoEntry>>,
}

fn msg_err(path: &Path, topic: &str, index: u64, detail: impl std::fmt::Display) -> LogError {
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

/// [`scan`] for a run over the RGB-D stream: only the topics that can be part of it
/// (images, camera info and `/tf` that are not rigidflow's own ground truth or results,
/// and whatever `options` names) are decoded; the others are counted, and a chunk that
/// holds nothing else is counted from its message index without being decompressed (a
/// synth log's ground truth is most of its bytes). Their image encodings stay unknown and
/// damage inside those chunks is not seen, which the stream does not need; `inspect`
/// uses [`scan`].
pub fn scan_input(
    reader: &LogReader,
    options: &RgbdOptions,
    progress: impl FnMut(u64),
) -> Result<LogScan, LogError> {
    let named: Vec<&str> = [
        &options.color_topic,
        &options.depth_topic,
        &options.camera_info_topic,
    ]
    .into_iter()
    .flatten()
    .map(String::as_str)
    .collect();
    let count_only: HashSet<String> = reader
        .summary()
        .map(|s| {
            s.channels
                .values()
                .filter(|c| !named.contains(&c.topic.as_str()))
                .filter(|c| {
                    let schema = c.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
                    is_rigidflow_topic(&c.topic)
                        || !(is_image_schema(schema)
                            || schema == schema::CAMERA_INFO
                            || schema == schema::TF_MESSAGE)
                })
                .map(|c| c.topic.clone())
                .collect()
        })
        .unwrap_or_default();
    scan_with(reader, Some(count_only), progress)
}

/// The header pass; the messages of `count_only` topics are counted, not decoded.
fn scan_with(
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

/// One associated colour-depth pair, before decoding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Association {
    /// Colour header stamp, nanoseconds.
    pub color_stamp_ns: u64,
    /// Depth header stamp, nanoseconds.
    pub depth_stamp_ns: u64,
    color_index: u64,
    depth_index: u64,
}

/// Associates two stamp lists as TUM's `associate.py`: every pair closer than
/// `max_dt_ns`, sorted by |Δt| (ties by position), taken greedily so each stamp is used
/// once; the result is sorted by the first list's stamp. Returns index pairs.
pub fn associate(a_ns: &[u64], b_ns: &[u64], max_dt_ns: u64) -> Vec<(usize, usize)> {
    let mut b_sorted: Vec<(u64, usize)> = b_ns.iter().copied().zip(0..).collect();
    b_sorted.sort_unstable();
    let mut candidates: Vec<(u64, usize, usize)> = Vec::new();
    for (ia, &ta) in a_ns.iter().enumerate() {
        let lo = ta.saturating_sub(max_dt_ns);
        let start = b_sorted.partition_point(|&(tb, _)| tb < lo);
        for &(tb, ib) in &b_sorted[start..] {
            let dt = tb.abs_diff(ta);
            if tb > ta && dt >= max_dt_ns {
                break;
            }
            if dt < max_dt_ns {
                candidates.push((dt, ia, ib));
            }
        }
    }
    candidates.sort_unstable();
    let mut used_a = vec![false; a_ns.len()];
    let mut used_b = vec![false; b_ns.len()];
    let mut matches = Vec::new();
    for (_, ia, ib) in candidates {
        if !used_a[ia] && !used_b[ib] {
            used_a[ia] = true;
            used_b[ib] = true;
            matches.push((ia, ib));
        }
    }
    matches.sort_unstable_by_key(|&(ia, ib)| (a_ns[ia], ia, ib));
    matches
}

/// The chosen RGB-D stream of a log and its association.
#[derive(Clone, Debug)]
pub struct RgbdStreams {
    /// Colour topic.
    pub color_topic: String,
    /// Colour schema (Image or CompressedImage).
    pub color_schema: String,
    /// Depth topic.
    pub depth_topic: String,
    /// Depth schema (Image or CompressedImage).
    pub depth_schema: String,
    /// Camera-info topic, when intrinsics come from the log.
    pub camera_info_topic: Option<String>,
    /// The associated pairs, in colour-stamp order.
    pub pairs: Vec<Association>,
    /// Colour messages left without depth.
    pub unpaired_color: usize,
    /// Depth messages left without colour.
    pub unpaired_depth: usize,
    camera_infos: Vec<CameraInfoEntry>,
    fixed_intrinsics: Option<Intrinsics>,
}

fn is_image_schema(s: &str) -> bool {
    s == schema::IMAGE || s == schema::COMPRESSED_IMAGE
}

/// Topics rigidflow writes itself (ground truth, results) are never input candidates.
fn is_rigidflow_topic(topic: &str) -> bool {
    topic.starts_with("/gt/") || topic.starts_with("/rigidflow/")
}

fn pick<'a>(
    explicit: &Option<String>,
    realsense: &[&str],
    candidates: &[&'a TopicSummary],
    prefer: &[&str],
) -> Option<&'a TopicSummary> {
    if let Some(name) = explicit {
        return candidates.iter().copied().find(|t| &t.topic == name);
    }
    for name in realsense {
        if let Some(t) = candidates.iter().find(|t| t.topic == *name) {
            return Some(t);
        }
    }
    for word in prefer {
        if let Some(t) = candidates.iter().find(|t| t.topic.contains(word)) {
            return Some(t);
        }
    }
    candidates.first().copied()
}

impl LogScan {
    /// Image topics whose first message reads as colour.
    pub fn color_candidates(&self) -> Vec<&TopicSummary> {
        self.topics
            .iter()
            .filter(|t| {
                is_image_schema(&t.schema)
                    && t.image_kind == Some(ImageKind::Color)
                    && !is_rigidflow_topic(&t.topic)
            })
            .collect()
    }

    /// Image topics whose first message reads as depth.
    pub fn depth_candidates(&self) -> Vec<&TopicSummary> {
        self.topics
            .iter()
            .filter(|t| {
                is_image_schema(&t.schema)
                    && t.image_kind == Some(ImageKind::Depth)
                    && !is_rigidflow_topic(&t.topic)
            })
            .collect()
    }

    /// Chooses the colour, depth and camera-info topics and associates the pairs.
    /// A plain-sentence [`LogError::Content`] when the log has no RGB-D stream, a named
    /// topic is not there, or there are no intrinsics.
    pub fn rgbd_streams(
        &self,
        path: &Path,
        options: &RgbdOptions,
    ) -> Result<RgbdStreams, LogError> {
        let content = |detail: String| LogError::Content {
            path: path.to_path_buf(),
            detail,
        };
        for (flag, name) in [
            ("--color-topic", &options.color_topic),
            ("--depth-topic", &options.depth_topic),
            ("--camera-info-topic", &options.camera_info_topic),
        ] {
            if let Some(name) = name {
                if !self.topics.iter().any(|t| &t.topic == name) {
                    return Err(content(format!("{flag} {name}: the log has no such topic")));
                }
            }
        }
        let colors = self.color_candidates();
        let depths = self.depth_candidates();
        let named_color = options
            .color_topic
            .as_ref()
            .and_then(|n| self.topics.iter().find(|t| &t.topic == n));
        let named_depth = options
            .depth_topic
            .as_ref()
            .and_then(|n| self.topics.iter().find(|t| &t.topic == n));
        let color = match named_color {
            Some(t) if is_image_schema(&t.schema) => Some(t),
            Some(t) => {
                return Err(content(format!(
                    "--color-topic {}: its schema is {}, not an image",
                    t.topic, t.schema
                )))
            }
            None => pick(&None, REALSENSE_COLOR_TOPICS, &colors, &["color", "rgb"]),
        };
        let depth = match named_depth {
            Some(t) if is_image_schema(&t.schema) => Some(t),
            Some(t) => {
                return Err(content(format!(
                    "--depth-topic {}: its schema is {}, not an image",
                    t.topic, t.schema
                )))
            }
            None => pick(
                &None,
                REALSENSE_DEPTH_TOPICS,
                &depths,
                &["aligned", "depth"],
            ),
        };
        let (color, depth) = match (color, depth) {
            (Some(c), Some(d)) => (c, d),
            (c, d) => {
                let images = self
                    .topics
                    .iter()
                    .filter(|t| is_image_schema(&t.schema))
                    .count();
                let detail = match (c, d) {
                    _ if images == 0 => "the log has no image topics (sensor_msgs/msg/Image or CompressedImage), so no RGB-D stream".to_string(),
                    (None, Some(d)) => format!("the log has depth ({}) but no colour image topic (rgb8, bgr8, rgba8, bgra8, mono8 or JPEG/PNG); name one with --color-topic", d.topic),
                    (Some(c), None) => format!("the log has colour ({}) but no depth image topic (16UC1 or 32FC1); name one with --depth-topic", c.topic),
                    _ => "the log has no colour and no depth image topic; name them with --color-topic and --depth-topic".to_string(),
                };
                // Image topics that were found but cannot be used say why.
                let unusable: Vec<String> = self
                    .topics
                    .iter()
                    .filter(|t| is_image_schema(&t.schema))
                    // rigidflow's own outputs and ground truth are images but not camera streams.
                    .filter(|t| !is_rigidflow_topic(&t.topic))
                    .filter(|t| {
                        t.image_kind != Some(ImageKind::Color)
                            && t.image_kind != Some(ImageKind::Depth)
                    })
                    .map(|t| match (&t.image_encoding, t.message_encoding.as_str()) {
                        _ if t.schema_encoding != "ros2msg" && t.schema_encoding != "ros2idl" => {
                            format!(
                                "{} has schema encoding `{}` (rigidflow reads ros2msg and ros2idl)",
                                t.topic, t.schema_encoding
                            )
                        }
                        (_, enc) if enc != "cdr" => {
                            format!(
                                "{} is in message encoding `{enc}` (rigidflow reads cdr)",
                                t.topic
                            )
                        }
                        (Some(e), _) => format!(
                            "{} is in image encoding `{e}`, which rigidflow does not decode",
                            t.topic
                        ),
                        (None, _) => format!("{} has no message that decodes", t.topic),
                    })
                    .collect();
                if unusable.is_empty() {
                    return Err(content(detail));
                }
                return Err(content(format!("{detail}; {}", unusable.join("; "))));
            }
        };
        // Camera info: the named one, the RealSense one, or the one sharing the longest
        // prefix with the colour topic.
        let infos: Vec<&String> = {
            let mut v: Vec<&String> = self.camera_infos.keys().collect();
            v.sort();
            v
        };
        let camera_info_topic = if options.intrinsics.is_some() {
            None
        } else if let Some(name) = &options.camera_info_topic {
            if !self.camera_infos.contains_key(name) {
                return Err(content(format!(
                    "--camera-info-topic {name}: the topic holds no sensor_msgs/msg/CameraInfo"
                )));
            }
            Some(name.clone())
        } else {
            REALSENSE_INFO_TOPICS
                .iter()
                .find(|n| self.camera_infos.contains_key(**n))
                .map(|n| n.to_string())
                .or_else(|| {
                    infos
                        .iter()
                        .max_by_key(|n| {
                            (
                                common_prefix(n, &color.topic),
                                std::cmp::Reverse(n.to_string()),
                            )
                        })
                        .map(|n| n.to_string())
                })
        };
        if options.intrinsics.is_none() && camera_info_topic.is_none() {
            return Err(content(format!(
                "no sensor_msgs/msg/CameraInfo for {}: the log has none; give --fx --fy --cx --cy",
                color.topic
            )));
        }
        let none = Vec::new();
        let c_refs = self.image_stamps.get(&color.topic).unwrap_or(&none);
        let d_refs = self.image_stamps.get(&depth.topic).unwrap_or(&none);
        let c_ns: Vec<u64> = c_refs.iter().map(|r| r.stamp_ns).collect();
        let d_ns: Vec<u64> = d_refs.iter().map(|r| r.stamp_ns).collect();
        let matches = associate(&c_ns, &d_ns, options.max_dt_ns);
        let pairs: Vec<Association> = matches
            .iter()
            .map(|&(ic, id)| Association {
                color_stamp_ns: c_refs[ic].stamp_ns,
                depth_stamp_ns: d_refs[id].stamp_ns,
                color_index: c_refs[ic].index_on_topic,
                depth_index: d_refs[id].index_on_topic,
            })
            .collect();
        let camera_infos = camera_info_topic
            .as_ref()
            .and_then(|t| self.camera_infos.get(t))
            .cloned()
            .unwrap_or_default();
        Ok(RgbdStreams {
            color_topic: color.topic.clone(),
            color_schema: color.schema.clone(),
            depth_topic: depth.topic.clone(),
            depth_schema: depth.schema.clone(),
            camera_info_topic,
            unpaired_color: c_refs.len() - pairs.len(),
            unpaired_depth: d_refs.len() - pairs.len(),
            pairs,
            camera_infos,
            fixed_intrinsics: options.intrinsics,
        })
    }
}

fn common_prefix(a: &str, b: &str) -> usize {
    a.bytes().zip(b.bytes()).take_while(|(x, y)| x == y).count()
}

impl RgbdStreams {
    /// The camera info nearest in time to `stamp_ns` (ties: the earlier one).
    fn camera_info_at(&self, stamp_ns: u64) -> Option<&CameraInfoEntry> {
        self.camera_infos
            .iter()
            .min_by_key(|c| (c.stamp_ns.abs_diff(stamp_ns), c.stamp_ns))
    }
}

/// The raw colour and depth bodies of a pair while it waits for its other half.
type PendingPair = (Option<Vec<u8>>, Option<Vec<u8>>);

/// Streams the decoded frames of an [`RgbdStreams`] association (the second pass).
/// A pair that cannot be decoded yields an error naming its topic and message, and
/// reading goes on with the next pair; damage to the file ends the stream.
pub struct RgbdReader<'a> {
    streams: &'a RgbdStreams,
    path: std::path::PathBuf,
    messages: super::MessageIter,
    /// Messages seen so far on the colour and on the depth topic.
    seen_on_topic: (u64, u64),
    /// The pair each wanted colour message (by its index on the topic) belongs to.
    wanted_color: HashMap<u64, usize>,
    /// The pair each wanted depth message (by its index on the topic) belongs to.
    wanted_depth: HashMap<u64, usize>,
    pending: HashMap<usize, PendingPair>,
    ready: BTreeMap<usize, Result<RgbdFrame, LogError>>,
    next_pair: usize,
    finished_reading: bool,
}

impl<'a> RgbdReader<'a> {
    /// Starts the decoding pass over `reader` for `streams`.
    pub fn new(reader: &LogReader, streams: &'a RgbdStreams) -> Result<Self, LogError> {
        // Messages are matched by their place on their own topic, which does not depend
        // on what of the other topics the reader skips.
        let mut wanted_color = HashMap::with_capacity(streams.pairs.len());
        let mut wanted_depth = HashMap::with_capacity(streams.pairs.len());
        for (i, p) in streams.pairs.iter().enumerate() {
            wanted_color.insert(p.color_index, i);
            wanted_depth.insert(p.depth_index, i);
        }
        Ok(Self {
            streams,
            path: reader.path().to_path_buf(),
            // Only colour and depth are read here; camera info came from the scan.
            messages: reader.messages_of(&[&streams.color_topic, &streams.depth_topic])?,
            seen_on_topic: (0, 0),
            wanted_color,
            wanted_depth,
            pending: HashMap::new(),
            ready: BTreeMap::new(),
            next_pair: 0,
            finished_reading: false,
        })
    }

    /// Bytes of the file consumed so far.
    pub fn bytes_read(&self) -> u64 {
        self.messages.bytes_read()
    }

    fn decode_pair(
        &self,
        pair_index: usize,
        color_body: &[u8],
        depth_body: &[u8],
    ) -> Result<RgbdFrame, LogError> {
        let s = self.streams;
        let p = &s.pairs[pair_index];
        let cerr = |d: String| msg_err(&self.path, &s.color_topic, p.color_index, d);
        let derr = |d: String| msg_err(&self.path, &s.depth_topic, p.depth_index, d);
        // The message found at a place on its topic must be the one the scan found there
        // (same header stamp): a message index that lies about a chunk's topics, which
        // this pass trusts to skip chunks, would otherwise pair the wrong frames.
        let same_place = |stamp: ros::Time, want_ns: u64, err: &dyn Fn(String) -> LogError| {
            if stamp.to_ns() == Some(want_ns) {
                Ok(())
            } else {
                let found = stamp
                    .to_ns()
                    .map_or_else(|| "malformed".to_string(), |ns| format!("{ns} ns"));
                Err(err(format!(
                    "is not the message the scan found at this place (stamp {found}, expected {want_ns} ns); the file's message index is inconsistent"
                )))
            }
        };
        let color: ColorImage = if s.color_schema == schema::COMPRESSED_IMAGE {
            let m: ros::CompressedImage =
                decode_cdr(color_body).map_err(|e| cerr(e.to_string()))?;
            same_place(m.header.stamp, p.color_stamp_ns, &cerr)?;
            img::decode_compressed_color(&m).map_err(|e| cerr(e.to_string()))?
        } else {
            let m: ros::Image = decode_cdr(color_body).map_err(|e| cerr(e.to_string()))?;
            same_place(m.header.stamp, p.color_stamp_ns, &cerr)?;
            img::decode_color(&m).map_err(|e| cerr(e.to_string()))?
        };
        let depth_m: DepthImage = if s.depth_schema == schema::COMPRESSED_IMAGE {
            let m: ros::CompressedImage =
                decode_cdr(depth_body).map_err(|e| derr(e.to_string()))?;
            same_place(m.header.stamp, p.depth_stamp_ns, &derr)?;
            img::decode_compressed_depth(&m).map_err(|e| derr(e.to_string()))?
        } else {
            let m: ros::Image = decode_cdr(depth_body).map_err(|e| derr(e.to_string()))?;
            same_place(m.header.stamp, p.depth_stamp_ns, &derr)?;
            img::decode_depth(&m).map_err(|e| derr(e.to_string()))?
        };
        if (color.width, color.height) != (depth_m.width, depth_m.height) {
            return Err(derr(format!(
                "depth is {}×{} but its colour image ({} message {}) is {}×{}; depth must be registered to colour",
                depth_m.width, depth_m.height, s.color_topic, p.color_index, color.width, color.height
            )));
        }
        let intrinsics = match (s.fixed_intrinsics, s.camera_info_at(p.color_stamp_ns)) {
            (Some(k), _) => k,
            (None, Some(info)) => {
                let topic = s.camera_info_topic.as_deref().unwrap_or("");
                let ierr = |d: String| msg_err(&self.path, topic, info.index_on_topic, d);
                if !info.intrinsics.is_valid() {
                    return Err(ierr(format!(
                        "camera info has an invalid K (fx {}, fy {})",
                        info.intrinsics.fx, info.intrinsics.fy
                    )));
                }
                if info.size != (color.width as u32, color.height as u32) && info.size != (0, 0) {
                    return Err(ierr(format!(
                        "camera info is for {}×{} images but {} message {} is {}×{}",
                        info.size.0,
                        info.size.1,
                        s.color_topic,
                        p.color_index,
                        color.width,
                        color.height
                    )));
                }
                info.intrinsics
            }
            (None, None) => {
                return Err(LogError::Content {
                    path: self.path.clone(),
                    detail: format!("no camera info for {}", s.color_topic),
                })
            }
        };
        Ok(RgbdFrame {
            stamp_ns: p.color_stamp_ns,
            seq: pair_index as u64,
            color,
            depth_m,
            intrinsics,
        })
    }
}

impl Iterator for RgbdReader<'_> {
    type Item = Result<RgbdFrame, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(frame) = self.ready.remove(&self.next_pair) {
                self.next_pair += 1;
                return Some(frame);
            }
            if self.next_pair >= self.streams.pairs.len() {
                return None;
            }
            if self.finished_reading {
                // The scan found this pair's messages but this pass never met them: an
                // index that hid their chunk. Each such pair is an error, not a silence.
                let p = &self.streams.pairs[self.next_pair];
                self.next_pair += 1;
                return Some(Err(msg_err(
                    &self.path,
                    &self.streams.color_topic,
                    p.color_index,
                    format!(
                        "was found by the scan but not by the decoding pass (nor depth message {}); the file's message index is inconsistent",
                        p.depth_index
                    ),
                )));
            }
            match self.messages.next() {
                None => {
                    self.finished_reading = true;
                }
                Some(Err(e)) => {
                    // The scan skipped the same damaged chunk, so every pair it made is
                    // still ahead; an indexed log reads on, a linear one ends here.
                    return Some(Err(e));
                }
                Some(Ok(message)) => {
                    let topic = message.channel.topic.as_str();
                    let is_color = topic == self.streams.color_topic;
                    let (counter, wanted) = if is_color {
                        (&mut self.seen_on_topic.0, &self.wanted_color)
                    } else if topic == self.streams.depth_topic {
                        (&mut self.seen_on_topic.1, &self.wanted_depth)
                    } else {
                        continue;
                    };
                    let index = *counter;
                    *counter += 1;
                    let Some(&pair) = wanted.get(&index) else {
                        continue;
                    };
                    let slot = self.pending.entry(pair).or_default();
                    let body = message.data.into_owned();
                    if is_color {
                        slot.0 = Some(body);
                    } else {
                        slot.1 = Some(body);
                    }
                    if let (Some(_), Some(_)) = slot {
                        if let Some((Some(c), Some(d))) = self.pending.remove(&pair) {
                            let frame = self.decode_pair(pair, &c, &d);
                            self.ready.insert(pair, frame);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_is_greedy_by_time_difference_like_associate_py() {
        // Colour at 0, 30, 60 ms; depth at 5, 28, 33, 100 ms (all ns below).
        let ms = 1_000_000;
        let c = [0, 30 * ms, 60 * ms];
        let d = [5 * ms, 28 * ms, 33 * ms, 100 * ms];
        let m = associate(&c, &d, 20 * ms);
        // 30↔28 (2 ms) is taken before 30↔33 (3 ms); 0↔5; 60 has nothing within 20 ms.
        assert_eq!(m, vec![(0, 0), (1, 1)]);
    }

    #[test]
    fn association_never_reuses_a_stamp_and_respects_the_bound() {
        let ms = 1_000_000;
        let c = [10 * ms, 11 * ms];
        let d = [10 * ms];
        assert_eq!(associate(&c, &d, 20 * ms), vec![(0, 0)]);
        // Exactly max_dt apart is not a match (associate.py uses a strict '<').
        assert!(associate(&[0], &[20 * ms], 20 * ms).is_empty());
        // Unsorted input is handled.
        assert_eq!(
            associate(&[50 * ms, 0], &[ms, 49 * ms], 20 * ms),
            vec![(1, 0), (0, 1)]
        );
    }
}
