//! Training-set mode for the RTN (paper section 5: many short clips with freshly drawn
//! movers): independent two-frame sequences, one per index, generated in parallel and
//! deterministic per index whatever the thread count.

use rayon::prelude::*;

use super::config::{SynthConfig, SynthError};
use super::sequence::{mix_seed, SynthFrame, SynthPairGt, SynthSequence};

/// One training example: two consecutive frames and their ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthTrainingPair {
    /// Index of the example.
    pub index: usize,
    /// Frame t.
    pub frame0: SynthFrame,
    /// Frame t+1.
    pub frame1: SynthFrame,
    /// Ground truth of the pair.
    pub gt: SynthPairGt,
}

/// The configuration of example `index`: `base` with two frames and a seed derived
/// from `base.seed` and `index` (a new room, trajectory and movers per example).
pub fn training_pair_config(base: &SynthConfig, index: usize) -> SynthConfig {
    SynthConfig {
        seed: mix_seed(base.seed, 0x7ea1_0000_0000 ^ index as u64),
        frames: 2,
        ..base.clone()
    }
}

/// Example `index` of the training set of `base`.
pub fn training_pair(base: &SynthConfig, index: usize) -> Result<SynthTrainingPair, SynthError> {
    let sequence = SynthSequence::new(&training_pair_config(base, index))?;
    let v0 = sequence.render(0)?;
    let v1 = sequence.render(1)?;
    let gt = sequence.pair_ground_truth(&v0, &v1)?;
    Ok(SynthTrainingPair {
        index,
        frame0: v0.frame,
        frame1: v1.frame,
        gt,
    })
}

/// Examples `0..count` of the training set of `base`, generated in parallel across
/// the rayon pool; item `i` depends only on `base` and `i`.
pub fn training_pairs(
    base: &SynthConfig,
    count: usize,
) -> impl IndexedParallelIterator<Item = Result<SynthTrainingPair, SynthError>> + '_ {
    (0..count)
        .into_par_iter()
        .map(move |i| training_pair(base, i))
}
