//! What the sink of a run knows of the input besides the pair results: copies of the
//! frames for the recording and the point cloud, and the camera's frame id.

use crate::log::scan::LogScan;

/// Copies of the frames the source read, by stamp, until the sink has logged their pair
/// to Rerun (the graph hands the sink only the results). Empty and free without a
/// recording.
pub struct KeptFrames {
    frames: Option<std::sync::Mutex<std::collections::BTreeMap<u64, crate::frame::RgbdFrame>>>,
}

impl KeptFrames {
    /// Keeps frames only when `wanted`.
    pub fn new(wanted: bool) -> Self {
        Self {
            frames: wanted.then(Default::default),
        }
    }

    /// Keeps a copy of `frame`.
    pub fn keep(&self, frame: &crate::frame::RgbdFrame) {
        if let Some(Ok(mut f)) = self.frames.as_ref().map(|m| m.lock()) {
            f.insert(frame.stamp_ns, frame.clone());
        }
    }

    /// The frame stamped `stamp_ns`, forgetting it and every older one.
    pub fn take(&self, stamp_ns: u64) -> Option<crate::frame::RgbdFrame> {
        let mut f = self.frames.as_ref()?.lock().ok()?;
        let frame = f.remove(&stamp_ns);
        f.retain(|&s, _| s > stamp_ns);
        frame
    }
}

/// The frame id of the input's colour images (the camera's optical frame, as the
/// input's `/tf` names it), or [`crate::import::CAMERA_FRAME`] when unknown.
pub fn color_frame_id(log: &LogScan, streams: &crate::log::RgbdStreams) -> String {
    log.topics
        .iter()
        .find(|t| t.topic == streams.color_topic)
        .and_then(|t| t.frame_id.clone())
        .filter(|f| !f.is_empty())
        .unwrap_or_else(|| crate::import::CAMERA_FRAME.to_string())
}
