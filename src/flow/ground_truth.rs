//! The ground truth a log carries as a flow source: `/gt/optical_flow` and
//! `/gt/optical_flow_backward` of a `rigidflow synth` log, matched to the frames by frame
//! t's stamp, for the oracle mode (`--flow gt`) and tests. The only flow that reads a
//! file: through the reader it was built with, as the stages' ground-truth sources do.

use super::{FlowError, PairFlow};
use crate::frame::{FlowField, RgbdFrame};
use crate::log::auxiliary::{AuxMessage, AuxReader};
use crate::log::{topics, LogError, LogReader};

/// The ground-truth flow of a log (`/gt/optical_flow` and `/gt/optical_flow_backward`,
/// stamped with frame t's stamp) as a [`PairFlow`] source, for the oracle
/// mode and tests.
pub struct GroundTruthFlow {
    aux: AuxReader,
}

impl GroundTruthFlow {
    /// Reads the ground-truth flow topics of `reader`.
    pub fn new(reader: &LogReader) -> Result<Self, LogError> {
        Ok(Self {
            aux: AuxReader::new(
                reader,
                &[topics::GT_OPTICAL_FLOW, topics::GT_OPTICAL_FLOW_BACKWARD],
            )?,
        })
    }

    fn flow(&mut self, topic: &str, frame: &RgbdFrame) -> Result<FlowField, FlowError> {
        let source = |d: String| FlowError::Source(d);
        match self
            .aux
            .take(topic, frame.stamp_ns)
            .map_err(|e| source(e.to_string()))?
        {
            Some(AuxMessage::Flow(f))
                if (f.width, f.height) == (frame.color.width, frame.color.height) =>
            {
                Ok(f)
            }
            Some(AuxMessage::Flow(f)) => Err(source(format!(
                "{topic} at stamp {} is {}×{}, the frame is {}×{}",
                frame.stamp_ns, f.width, f.height, frame.color.width, frame.color.height
            ))),
            Some(_) => Err(source(format!("{topic} is not a 32FC2 flow image"))),
            None => Err(source(format!(
                "{topic} has no message stamped {} (frame {})",
                frame.stamp_ns, frame.seq
            ))),
        }
    }
}

impl PairFlow for GroundTruthFlow {
    fn pair_flow(
        &mut self,
        frame0: &RgbdFrame,
        _frame1: &RgbdFrame,
    ) -> Result<(FlowField, FlowField), FlowError> {
        let forward = self.flow(topics::GT_OPTICAL_FLOW, frame0)?;
        let backward = self.flow(topics::GT_OPTICAL_FLOW_BACKWARD, frame0)?;
        self.aux.forget_before(frame0.stamp_ns);
        Ok((forward, backward))
    }
}
