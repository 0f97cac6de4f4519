//! Turning the RGB-D stream into [`RgbdFrame`]s (the source of ARCHITECTURE.md "The
//! pipeline"), the second streaming pass: once the header pass ([`super::scan`]) has been
//! read and the stream chosen and associated ([`super::discovery`]), [`RgbdReader`]
//! decodes just the paired messages, each pair with its camera intrinsics.

use std::collections::{BTreeMap, HashMap};

use super::discovery::RgbdStreams;
use super::image as img;
use super::ros::{self, decode_cdr};
use super::scan::msg_err;
use super::schema;
use super::{LogError, LogReader};
use crate::frame::{ColorImage, DepthImage, RgbdFrame};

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
