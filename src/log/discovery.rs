//! Finding the RGB-D stream in a log: topics are found by schema and name (the RealSense
//! ROS 2 names first, or the ones the user gives), and colour and depth are associated by
//! header stamp, nearest within a maximum difference, exactly as TUM's `associate.py` does
//! (all candidate pairs sorted by |Δt|, taken greedily). What it chooses from is the
//! header pass of [`super::scan`]; [`scan_input`] is that pass for a run over the stream,
//! which counts the topics that cannot be part of it from the message index.

use std::collections::HashSet;
use std::path::Path;

use super::image::ImageKind;
use super::scan::{scan_with, CameraInfoEntry, LogScan, TopicSummary};
use super::schema;
use super::{LogError, LogReader};
use crate::camera::Intrinsics;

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

/// [`scan`](super::scan::scan) for a run over the RGB-D stream: only the topics that can
/// be part of it (images, camera info and `/tf` that are not rigidflow's own ground truth
/// or results, and whatever `options` names) are decoded; the others are counted, and a
/// chunk that holds nothing else is counted from its message index without being
/// decompressed (a synth log's ground truth is most of its bytes). Their image encodings
/// stay unknown and damage inside those chunks is not seen, which the stream does not
/// need; `inspect` uses [`scan`](super::scan::scan).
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

/// One associated colour-depth pair, before decoding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Association {
    /// Colour header stamp, nanoseconds.
    pub color_stamp_ns: u64,
    /// Depth header stamp, nanoseconds.
    pub depth_stamp_ns: u64,
    pub(super) color_index: u64,
    pub(super) depth_index: u64,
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
    pub(super) camera_infos: Vec<CameraInfoEntry>,
    pub(super) fixed_intrinsics: Option<Intrinsics>,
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
    pub(super) fn camera_info_at(&self, stamp_ns: u64) -> Option<&CameraInfoEntry> {
        self.camera_infos
            .iter()
            .min_by_key(|c| (c.stamp_ns.abs_diff(stamp_ns), c.stamp_ns))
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
