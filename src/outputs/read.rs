//! The output log read back (`view`, `eval`, the sample run): the `/rigidflow/*` topics
//! that [`super::PairWriter`] writes, decoded into what `process` had. [`OutputPairs`]
//! assembles each pair's messages (matched by frame t's header stamp) into the pair's
//! result; [`OutputMessages`] hands out single messages by topic and stamp, for scoring
//! them against ground truth.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

use crate::camera::Se3;
use crate::frame::{FlowField, Mask, Plane};
use crate::log::auxiliary::{AuxMessage, AuxReader};
use crate::log::image::{decode_f32, decode_mono8};
use crate::log::ros::{self, decode_cdr};
use crate::log::scan::se3_of;
use crate::log::{schema, topics, LogError, LogReader, MessageIter};
use crate::motion::MotionFields;
use crate::refine::pair::{PairResult, PoseMethod};

/// True when the log has `topic`, as its summary lists the channels (a log without a
/// summary may have any).
pub fn has_topic(reader: &LogReader, topic: &str) -> bool {
    reader
        .summary()
        .is_none_or(|s| s.channels.values().any(|c| c.topic == topic))
}

/// True when a pair's `PairStats` (its `refined` and `pose_source`) says the output has
/// the method's estimate of the camera motion: refined, or the network's own pose
/// (`--pose rtn`), which is unrefined by design and not a failure.
pub fn has_estimate(refined: bool, pose_source: &str) -> bool {
    refined || pose_source == PoseMethod::Rtn.name()
}

/// Single messages of an output log's topics, by topic and frame t's stamp (one
/// streaming pass; see `log::auxiliary`).
pub struct OutputMessages {
    messages: AuxReader,
}

impl OutputMessages {
    /// Starts reading `topics` of the output log `reader`.
    pub fn new(reader: &LogReader, topics: &[&str]) -> Result<Self, LogError> {
        Ok(Self {
            messages: AuxReader::new(reader, topics)?,
        })
    }

    /// The message of `topic` stamped `stamp_ns`, if the log has one.
    pub fn take(&mut self, topic: &str, stamp_ns: u64) -> Result<Option<AuxMessage>, LogError> {
        self.messages.take(topic, stamp_ns)
    }

    /// Drops buffered messages stamped before `stamp_ns` (they can no longer be asked for).
    pub fn forget_before(&mut self, stamp_ns: u64) {
        self.messages.forget_before(stamp_ns);
    }
}

/// PairStats messages in the output's summary (for the progress bar; 0 when unknown).
pub fn stats_count(reader: &LogReader) -> u64 {
    let Some(summary) = reader.summary() else {
        return 0;
    };
    let Some(stats) = &summary.stats else {
        return 0;
    };
    summary
        .channels
        .iter()
        .filter(|(_, c)| c.topic == topics::STATS)
        .filter_map(|(id, _)| stats.channel_message_counts.get(id))
        .sum()
}

/// One pair decoded from the output log.
pub struct OutputPair {
    /// `PairStats.pair_index`.
    pub pair_index: u64,
    /// Frame t's stamp (the messages' header stamp).
    pub stamp0_ns: u64,
    /// Frame t+1's stamp (`PairStats.stamp_next`).
    pub stamp1_ns: u64,
    /// `/rigidflow/optical_flow`.
    pub optical_flow: FlowField,
    /// Everything else, as `process` had it (`failure` is not logged: `None`).
    pub result: PairResult,
}

/// The pair-level fields of `PairStats`.
#[derive(Clone, Debug)]
struct PairStatsFields {
    pair_index: u64,
    stamp1_ns: u64,
    points_used: u32,
    inliers: u32,
    residual_px: f32,
    iterations: u32,
    refined: bool,
    /// `pose_source` ends in `+direct`: the dense alignment's pose was kept.
    aligned: bool,
}

#[derive(Default)]
struct Parts {
    rigidity: Option<Mask>,
    optical_flow: Option<FlowField>,
    ego_flow: Option<FlowField>,
    projected_scene_flow: Option<FlowField>,
    scene_flow: Option<Plane<[f32; 3]>>,
    camera_motion: Option<Se3>,
    stats: Option<PairStatsFields>,
}

/// The dense float fields (`--outputs fields`), which a lean output leaves out.
const FIELD_TOPICS: [&str; 4] = [
    topics::OPTICAL_FLOW,
    topics::EGO_FLOW,
    topics::PROJECTED_SCENE_FLOW,
    topics::SCENE_FLOW,
];

impl Parts {
    /// The topics this pair still lacks, of those the log has (`fields[i]`: the log has
    /// [`FIELD_TOPICS`]`[i]`).
    fn missing(&self, fields: &[bool; 4]) -> Vec<&'static str> {
        let mut m = Vec::new();
        let have = [
            (self.rigidity.is_some(), topics::RIGIDITY),
            (
                self.optical_flow.is_some() || !fields[0],
                topics::OPTICAL_FLOW,
            ),
            (self.ego_flow.is_some() || !fields[1], topics::EGO_FLOW),
            (
                self.projected_scene_flow.is_some() || !fields[2],
                topics::PROJECTED_SCENE_FLOW,
            ),
            (self.scene_flow.is_some() || !fields[3], topics::SCENE_FLOW),
            (self.camera_motion.is_some(), topics::CAMERA_MOTION),
            (self.stats.is_some(), topics::STATS),
        ];
        for (ok, topic) in have {
            if !ok {
                m.push(topic);
            }
        }
        m
    }

    /// The pair, when every part is there; a field the log does not hold is unknown
    /// (NaN) at every pixel.
    fn into_pair(self, stamp0_ns: u64) -> Option<OutputPair> {
        let (w, h) = self.rigidity.as_ref().map(|r| (r.width, r.height))?;
        let unknown = || Plane::filled(w, h, [f32::NAN; 2]);
        match self {
            Parts {
                rigidity: Some(rigidity),
                optical_flow,
                ego_flow,
                projected_scene_flow,
                scene_flow,
                camera_motion: Some(cam1_from_cam0),
                stats: Some(s),
            } => Some(OutputPair {
                pair_index: s.pair_index,
                stamp0_ns,
                stamp1_ns: s.stamp1_ns,
                optical_flow: optical_flow.unwrap_or_else(unknown),
                result: PairResult {
                    cam1_from_cam0,
                    motion: MotionFields {
                        ego_motion_flow: ego_flow.unwrap_or_else(unknown),
                        projected_scene_flow: projected_scene_flow.unwrap_or_else(unknown),
                        scene_flow_m: scene_flow
                            .unwrap_or_else(|| Plane::filled(w, h, [f32::NAN; 3])),
                    },
                    rigidity,
                    points_used: s.points_used as usize,
                    inliers: s.inliers as usize,
                    residual_px: f64::from(s.residual_px),
                    iterations: s.iterations as usize,
                    refined: s.refined,
                    aligned: s.aligned,
                    failure: None,
                },
            }),
            _ => None,
        }
    }
}

/// Streams the output log and assembles its per-pair messages (matched by header stamp)
/// into pairs, in the order they complete.
pub struct OutputPairs {
    path: PathBuf,
    messages: MessageIter,
    counts: HashMap<String, u64>,
    partial: BTreeMap<u64, Parts>,
    done: bool,
    /// Which of [`FIELD_TOPICS`] the log has (all of them when it has no summary).
    fields: [bool; 4],
}

impl OutputPairs {
    /// Starts reading `reader`.
    pub fn new(reader: &LogReader) -> Result<Self, LogError> {
        Ok(Self {
            path: reader.path().to_path_buf(),
            messages: reader.messages()?,
            counts: HashMap::new(),
            partial: BTreeMap::new(),
            done: false,
            fields: FIELD_TOPICS.map(|t| has_topic(reader, t)),
        })
    }

    /// The dense fields the log does not hold (shown as unknown).
    pub fn absent_fields(&self) -> Vec<&'static str> {
        FIELD_TOPICS
            .iter()
            .zip(self.fields)
            .filter(|(_, has)| !has)
            .map(|(t, _)| *t)
            .collect()
    }

    /// The next complete pair; `None` at the end. Damage to the file ends the stream and
    /// is added to `data_loss`; a message that cannot be decoded is an error.
    pub fn next_pair(
        &mut self,
        data_loss: &mut Vec<String>,
    ) -> Result<Option<OutputPair>, LogError> {
        while !self.done {
            let m = match self.messages.next() {
                None => {
                    self.done = true;
                    break;
                }
                Some(Err(e @ LogError::Damaged { .. })) => {
                    data_loss.push(e.to_string());
                    self.done = true;
                    break;
                }
                Some(Err(e)) => return Err(e),
                Some(Ok(m)) => m,
            };
            let topic = m.channel.topic.as_str();
            if !is_output_topic(topic) {
                continue;
            }
            let index = {
                let c = self.counts.entry(topic.to_string()).or_insert(0);
                *c += 1;
                *c - 1
            };
            let schema_name = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.as_str())
                .unwrap_or("");
            let err = |detail: String| LogError::Message {
                path: self.path.clone(),
                topic: topic.to_string(),
                index,
                detail,
            };
            let stamp = decode_part(topic, schema_name, &m.data, &mut self.partial).map_err(err)?;
            let complete = self
                .partial
                .get(&stamp)
                .is_some_and(|p| p.missing(&self.fields).is_empty());
            if complete {
                if let Some(pair) = self.partial.remove(&stamp).and_then(|p| p.into_pair(stamp)) {
                    return Ok(Some(pair));
                }
            }
        }
        Ok(None)
    }

    /// The stamps whose pairs never completed, with the topics they lack.
    pub fn incomplete(&self) -> Vec<(u64, Vec<&'static str>)> {
        self.partial
            .iter()
            .map(|(s, p)| (*s, p.missing(&self.fields)))
            .collect()
    }
}

fn is_output_topic(topic: &str) -> bool {
    [
        topics::RIGIDITY,
        topics::OPTICAL_FLOW,
        topics::EGO_FLOW,
        topics::PROJECTED_SCENE_FLOW,
        topics::SCENE_FLOW,
        topics::CAMERA_MOTION,
        topics::STATS,
    ]
    .contains(&topic)
}

/// Decodes one output message into its pair's slot; returns the pair's stamp.
fn decode_part(
    topic: &str,
    schema_name: &str,
    body: &[u8],
    partial: &mut BTreeMap<u64, Parts>,
) -> Result<u64, String> {
    let stamp_of = |t: ros::Time| {
        t.to_ns()
            .ok_or_else(|| "malformed header stamp".to_string())
    };
    let twice = |stamp: u64| format!("a second message stamped {stamp}");
    let want_schema = |want: &str| {
        if schema_name == want {
            Ok(())
        } else {
            Err(format!("schema is `{schema_name}`, expected `{want}`"))
        }
    };
    match topic {
        t if t == topics::CAMERA_MOTION => {
            want_schema(schema::TRANSFORM_STAMPED)?;
            let msg: ros::TransformStamped = decode_cdr(body).map_err(|e| e.to_string())?;
            let stamp = stamp_of(msg.header.stamp)?;
            let pose = se3_of(&msg.transform)
                .ok_or_else(|| "rotation is not a unit quaternion".to_string())?;
            let slot = partial.entry(stamp).or_default();
            if slot.camera_motion.replace(pose).is_some() {
                return Err(twice(stamp));
            }
            Ok(stamp)
        }
        t if t == topics::STATS => {
            want_schema(schema::PAIR_STATS)?;
            let msg: ros::PairStats = decode_cdr(body).map_err(|e| e.to_string())?;
            let stamp = stamp_of(msg.header.stamp)?;
            let fields = PairStatsFields {
                pair_index: msg.pair_index,
                stamp1_ns: stamp_of(msg.stamp_next)?,
                points_used: msg.points_used,
                inliers: msg.inliers,
                residual_px: msg.residual_px,
                iterations: msg.iterations,
                refined: msg.refined,
                aligned: msg.pose_source.ends_with("+direct"),
            };
            let slot = partial.entry(stamp).or_default();
            if slot.stats.replace(fields).is_some() {
                return Err(twice(stamp));
            }
            Ok(stamp)
        }
        _ => {
            want_schema(schema::IMAGE)?;
            let img: ros::Image = decode_cdr(body).map_err(|e| e.to_string())?;
            let stamp = stamp_of(img.header.stamp)?;
            let encoding: &str = img.encoding.as_ref();
            let bad_encoding = |want: &str| format!("encoding is `{encoding}`, expected `{want}`");
            let slot = partial.entry(stamp).or_default();
            let replaced = match topic {
                t if t == topics::RIGIDITY => {
                    if encoding != "mono8" {
                        return Err(bad_encoding("mono8"));
                    }
                    let m = decode_mono8(&img).map_err(|e| e.to_string())?;
                    slot.rigidity.replace(m).is_some()
                }
                t if t == topics::SCENE_FLOW => {
                    if encoding != "32FC3" {
                        return Err(bad_encoding("32FC3"));
                    }
                    let f = decode_f32::<3>(&img).map_err(|e| e.to_string())?;
                    slot.scene_flow.replace(f).is_some()
                }
                _ => {
                    if encoding != "32FC2" {
                        return Err(bad_encoding("32FC2"));
                    }
                    let f = decode_f32::<2>(&img).map_err(|e| e.to_string())?;
                    let field = match topic {
                        t if t == topics::OPTICAL_FLOW => &mut slot.optical_flow,
                        t if t == topics::EGO_FLOW => &mut slot.ego_flow,
                        _ => &mut slot.projected_scene_flow,
                    };
                    field.replace(f).is_some()
                }
            };
            if replaced {
                return Err(twice(stamp));
            }
            Ok(stamp)
        }
    }
}
