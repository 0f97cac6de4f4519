//! Side topics read beside the RGB-D stream, matched to frames by header stamp: the
//! ground truth of `rigidflow synth` logs (`/gt/*`) and rigidflow's own results
//! (`/rigidflow/*`), for the oracle modes and `eval`.
//!
//! One streaming pass over the log; a message is kept until it is asked for, and a
//! request for a stamp that its topic has already passed (or never reaches) is `None`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::PathBuf;

use super::image::{decode_f32, decode_mono8};
use super::ros::{self, decode_cdr};
use super::{schema, LogError, LogReader, MessageIter};
use crate::camera::Se3;
use crate::frame::{FlowField, Mask, Plane};

/// A decoded side message.
#[derive(Clone, Debug, PartialEq)]
pub enum AuxMessage {
    /// A `mono8` image.
    Mask(Mask),
    /// A `32FC2` image.
    Flow(FlowField),
    /// A `32FC3` image.
    Vec3(Plane<[f32; 3]>),
    /// A `TransformStamped` (`parent_from_child`).
    Transform(Se3),
    /// A `PairStats`: the pair's counts, residual, outcome, next stamp and rigid ratio.
    Stats {
        /// Points that entered the refinement.
        points_used: u32,
        /// Inliers at convergence.
        inliers: u32,
        /// Final residual, pixels.
        residual_px: f32,
        /// False when the refinement failed and the initial pose was kept.
        refined: bool,
        /// How the pose was estimated (`PairStats.pose_source`: `refine`, `ransac`, `rtn`,
        /// with `+direct` where the dense alignment's pose was kept).
        pose_source: String,
        /// Frame t+1's stamp (`PairStats.stamp_next`); `None` when it is malformed.
        stamp_next_ns: Option<u64>,
        /// Fraction of frame t's pixels classified rigid.
        rigid_ratio: f32,
    },
}

/// Streams and buffers the messages of a set of topics.
pub struct AuxReader {
    path: PathBuf,
    messages: MessageIter,
    topics: HashSet<String>,
    counts: HashMap<String, u64>,
    last_stamp: HashMap<String, u64>,
    buffer: BTreeMap<(String, u64), AuxMessage>,
    done: bool,
}

impl AuxReader {
    /// Starts reading `topics` of `reader`.
    pub fn new(reader: &LogReader, topics: &[&str]) -> Result<Self, LogError> {
        Ok(Self {
            path: reader.path().to_path_buf(),
            messages: reader.messages_of(topics)?,
            topics: topics.iter().map(|t| t.to_string()).collect(),
            counts: HashMap::new(),
            last_stamp: HashMap::new(),
            buffer: BTreeMap::new(),
            done: false,
        })
    }

    fn decode(
        &self,
        topic: &str,
        index: u64,
        schema_name: &str,
        body: &[u8],
    ) -> Result<(u64, AuxMessage), LogError> {
        let err = |d: String| LogError::Message {
            path: self.path.clone(),
            topic: topic.to_string(),
            index,
            detail: d,
        };
        let stamp = |t: ros::Time| {
            t.to_ns()
                .ok_or_else(|| err("malformed header stamp".to_string()))
        };
        match schema_name {
            schema::IMAGE => {
                let img: ros::Image = decode_cdr(body).map_err(|e| err(e.to_string()))?;
                let s = stamp(img.header.stamp)?;
                let msg = match img.encoding.as_ref() {
                    "mono8" => {
                        AuxMessage::Mask(decode_mono8(&img).map_err(|e| err(e.to_string()))?)
                    }
                    "32FC2" => {
                        AuxMessage::Flow(decode_f32::<2>(&img).map_err(|e| err(e.to_string()))?)
                    }
                    "32FC3" => {
                        AuxMessage::Vec3(decode_f32::<3>(&img).map_err(|e| err(e.to_string()))?)
                    }
                    other => {
                        return Err(err(format!(
                            "unsupported encoding `{other}` (expected mono8, 32FC2 or 32FC3)"
                        )))
                    }
                };
                Ok((s, msg))
            }
            schema::TRANSFORM_STAMPED => {
                let t: ros::TransformStamped = decode_cdr(body).map_err(|e| err(e.to_string()))?;
                let s = stamp(t.header.stamp)?;
                let pose = super::scan::se3_of(&t.transform)
                    .ok_or_else(|| err("rotation is not a unit quaternion".to_string()))?;
                Ok((s, AuxMessage::Transform(pose)))
            }
            schema::PAIR_STATS => {
                let m: ros::PairStats = decode_cdr(body).map_err(|e| err(e.to_string()))?;
                Ok((
                    stamp(m.header.stamp)?,
                    AuxMessage::Stats {
                        points_used: m.points_used,
                        inliers: m.inliers,
                        residual_px: m.residual_px,
                        refined: m.refined,
                        pose_source: m.pose_source.into_owned(),
                        stamp_next_ns: m.stamp_next.to_ns(),
                        rigid_ratio: m.rigid_ratio,
                    },
                ))
            }
            other => Err(err(format!("unsupported schema {other}"))),
        }
    }

    /// The message of `topic` stamped `stamp_ns`, reading on as needed; `None` when the
    /// topic has no message with that stamp. The message stays buffered (a frame's mask
    /// serves two pairs) until [`AuxReader::forget_before`] drops it.
    pub fn take(&mut self, topic: &str, stamp_ns: u64) -> Result<Option<AuxMessage>, LogError> {
        let key = (topic.to_string(), stamp_ns);
        loop {
            if let Some(m) = self.buffer.get(&key) {
                return Ok(Some(m.clone()));
            }
            let passed = self.last_stamp.get(topic).is_some_and(|&s| s > stamp_ns);
            if passed || self.done {
                return Ok(None);
            }
            match self.messages.next() {
                None => self.done = true,
                Some(Err(e)) => {
                    self.done = true;
                    return Err(e);
                }
                Some(Ok(m)) => {
                    let t = m.channel.topic.as_str();
                    if !self.topics.contains(t) {
                        continue;
                    }
                    let index = *self.counts.get(t).unwrap_or(&0);
                    self.counts.insert(t.to_string(), index + 1);
                    let schema_name = m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.as_str())
                        .unwrap_or("");
                    let (s, msg) = self.decode(t, index, schema_name, &m.data)?;
                    let topic_owned = t.to_string();
                    let last = self.last_stamp.entry(topic_owned.clone()).or_insert(s);
                    *last = (*last).max(s);
                    self.buffer.insert((topic_owned, s), msg);
                }
            }
        }
    }

    /// Drops buffered messages stamped before `stamp_ns` (they can no longer be asked for).
    pub fn forget_before(&mut self, stamp_ns: u64) {
        self.buffer.retain(|(_, s), _| *s >= stamp_ns);
    }
}
