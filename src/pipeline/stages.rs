//! The stages of ARCHITECTURE.md "The pipeline" as plain structs with one `process` method
//! over typed inputs: the graph runner, `rigidflow stage`, the tests and the benchmarks all
//! call these. No transport and no threads in here; a stage that reads ground truth from
//! the log does so through the reader it was built with.
//!
//! - [`FlowStage`]: forward and backward optical flow of a pair (DIS or ground truth).
//! - [`RigidityStage`]: the RTN of section 4.1 run both ways (or ground truth, or none).
//! - [`PoseStage`]: the refinement of section 4.2 and the composition of eqs. 3-5.

use std::time::Instant;

use thiserror::Error;

use super::messages::{FlowPairMsg, PairMsg, RigidityMsg, StageMs};
use crate::camera::Se3;
use crate::flow::PairFlow;
use crate::frame::{Mask, RgbdFrame};
use crate::log::auxiliary::{AuxMessage, AuxReader};
use crate::log::topics;
use crate::refine::pair::{estimate_pair, PairInputs, PoseConfig};
use crate::rtn::RtnModel;

/// Why a stage could not process a pair. Every variant names the pair's stamp.
#[derive(Debug, Error)]
pub enum StageError {
    /// The optical flow failed.
    #[error("optical flow of the pair at stamp {stamp_ns}: {detail}")]
    Flow {
        /// Frame t's stamp.
        stamp_ns: u64,
        /// What failed.
        detail: String,
    },
    /// The rigidity source failed (RTN inference or the ground-truth masks).
    #[error("rigidity of the pair at stamp {stamp_ns}: {detail}")]
    Rigidity {
        /// Frame t's stamp.
        stamp_ns: u64,
        /// What failed.
        detail: String,
    },
    /// Pose estimation or composition failed on inconsistent inputs.
    #[error("pose of the pair at stamp {stamp_ns}: {detail}")]
    Pose {
        /// Frame t's stamp.
        stamp_ns: u64,
        /// What failed.
        detail: String,
    },
}

/// Optical flow of each pair, both directions (the input of the occlusion test).
pub struct FlowStage {
    flow: Box<dyn PairFlow>,
}

impl FlowStage {
    /// A stage around a flow method.
    pub fn new(flow: Box<dyn PairFlow>) -> Self {
        Self { flow }
    }

    /// Forward (t → t+1) and backward (t+1 → t) flow of the pair, tagged with frame t.
    pub fn process(&mut self, f0: &RgbdFrame, f1: &RgbdFrame) -> Result<FlowPairMsg, StageError> {
        let started = Instant::now();
        let (forward, backward) = self.flow.pair_flow(f0, f1).map_err(|e| StageError::Flow {
            stamp_ns: f0.stamp_ns,
            detail: e.to_string(),
        })?;
        Ok(FlowPairMsg {
            seq: f0.seq,
            stamp_ns: f0.stamp_ns,
            forward,
            backward,
            flow_ms: elapsed_ms(started),
        })
    }
}

/// Where the rigidity (and the initial camera motion) comes from.
pub enum RigiditySource {
    /// The Rigidity-Transform Network, both directions (section 4.1).
    Rtn(Box<RtnModel>),
    /// The log's `/gt/rigidity` (synthetic logs); identity initial pose.
    GroundTruth(Box<AuxReader>),
    /// No rigidity: every pixel rigid ("refine only"), identity initial pose.
    None,
}

impl RigiditySource {
    /// The name written to `PairStats.rigidity_source`.
    pub fn name(&self) -> &'static str {
        match self {
            RigiditySource::Rtn(_) => "rtn",
            RigiditySource::GroundTruth(_) => "gt",
            RigiditySource::None => "none",
        }
    }
}

/// Rigidity of both frames of each pair and the initial camera motion.
pub struct RigidityStage {
    source: RigiditySource,
}

impl RigidityStage {
    /// A stage around a rigidity source.
    pub fn new(source: RigiditySource) -> Self {
        Self { source }
    }

    /// The rigidity of frames t and t+1 and the initial `cam1_from_cam0`.
    pub fn process(&mut self, f0: &RgbdFrame, f1: &RgbdFrame) -> Result<RigidityMsg, StageError> {
        let started = Instant::now();
        let fail = |detail: String| StageError::Rigidity {
            stamp_ns: f0.stamp_ns,
            detail,
        };
        let mut output_rigidity0 = None;
        let (rigidity0, rigidity1, init) = match &mut self.source {
            RigiditySource::Rtn(model) => {
                let out = model.infer(f0, f1).map_err(|e| fail(e.to_string()))?;
                output_rigidity0 = out.output_rigidity0;
                (Some(out.rigidity0), Some(out.rigidity1), out.cam1_from_cam0)
            }
            RigiditySource::GroundTruth(aux) => {
                let m0 = take_mask(aux, f0).map_err(fail)?.ok_or_else(|| {
                    fail(format!(
                        "{} has no message stamped {} (frame {})",
                        topics::GT_RIGIDITY,
                        f0.stamp_ns,
                        f0.seq
                    ))
                })?;
                // Frame t+1's mask refines the test at the flow target; a log with masks
                // only for pair starts still works without it.
                let m1 = take_mask(aux, f1).map_err(fail)?;
                aux.forget_before(f0.stamp_ns);
                (Some(m0), m1, Se3::identity())
            }
            RigiditySource::None => (None, None, Se3::identity()),
        };
        Ok(RigidityMsg {
            seq: f0.seq,
            stamp_ns: f0.stamp_ns,
            rigidity0,
            rigidity1,
            output_rigidity0,
            init,
            rigidity_ms: elapsed_ms(started),
        })
    }
}

/// The ground-truth mask at the frame's stamp; `Ok(None)` when the topic has none there.
fn take_mask(aux: &mut AuxReader, frame: &RgbdFrame) -> Result<Option<Mask>, String> {
    let topic = topics::GT_RIGIDITY;
    match aux.take(topic, frame.stamp_ns).map_err(|e| e.to_string())? {
        Some(AuxMessage::Mask(m)) => {
            let size = (frame.color.width, frame.color.height);
            if (m.width, m.height) != size {
                return Err(format!(
                    "{topic} at stamp {} is {}×{}, the frame is {}×{}",
                    frame.stamp_ns, m.width, m.height, size.0, size.1
                ));
            }
            Ok(Some(m))
        }
        Some(_) => Err(format!("{topic} is not a mono8 image")),
        None => Ok(None),
    }
}

/// Camera motion and motion fields of each pair (section 4.2 and eqs. 3-5).
pub struct PoseStage {
    cfg: PoseConfig,
    pairs: u64,
    /// The stage's own thread pool (see [`PoseStage::new`]).
    pool: Option<rayon::ThreadPool>,
}

impl PoseStage {
    /// A stage with the pose settings, whose parallel loops run on a pool of its own with
    /// as many threads as the shared pool has.
    ///
    /// The pose stage is the pipeline's longest: on the shared pool its loops (the motion
    /// fields, the occlusion check, the alignment's pyramid) queue behind the flow's and
    /// the RTN's jobs while the stages downstream starve. On its own pool they start at
    /// once and the OS shares the cores (640×480 on 2 cores, 4 interleaved runs each:
    /// 8.9 → 10.1 pairs/s). Results do not depend on the pool.
    pub fn new(cfg: PoseConfig) -> Self {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name(|i| format!("rigidflow-pose-{i}"))
            .build()
            // Without a pool of its own the stage still works, on the shared one.
            .ok();
        Self {
            cfg,
            pairs: 0,
            pool,
        }
    }

    /// Refines the camera motion and composes the fields; pairs are numbered in the order
    /// they arrive (the output's `pair_index`).
    pub fn process(
        &mut self,
        f0: &RgbdFrame,
        f1: &RgbdFrame,
        flow: FlowPairMsg,
        rigidity: &RigidityMsg,
    ) -> Result<PairMsg, StageError> {
        let started = Instant::now();
        let inputs = PairInputs {
            frame0: f0,
            frame1: f1,
            forward_flow: &flow.forward,
            backward_flow: &flow.backward,
            rigidity0: rigidity.rigidity0.as_ref(),
            rigidity1: rigidity.rigidity1.as_ref(),
            output_rigidity0: rigidity.output_rigidity0.as_ref(),
            init: rigidity.init,
        };
        let cfg = &self.cfg;
        let result = match &self.pool {
            Some(pool) => pool.install(|| estimate_pair(cfg, &inputs)),
            None => estimate_pair(cfg, &inputs),
        };
        let result = result.map_err(|e| StageError::Pose {
            stamp_ns: f0.stamp_ns,
            detail: e.to_string(),
        })?;
        let pair_index = self.pairs;
        self.pairs += 1;
        Ok(PairMsg {
            pair_index,
            stamp_ns: f0.stamp_ns,
            stamp_next_ns: f1.stamp_ns,
            optical_flow: flow.forward,
            result,
            stage_ms: StageMs {
                flow: flow.flow_ms,
                rigidity: rigidity.rigidity_ms,
                pose_compose: elapsed_ms(started),
            },
        })
    }
}

/// Milliseconds since `started` (the stage times of [`StageMs`]: wall clock, for the
/// recording only, never for the output log).
fn elapsed_ms(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}
