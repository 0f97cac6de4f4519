//! The paper's training-data augmentation:
//!
//! - **frame intervals** (section 5 and appendix D: frames sub-sampled at intervals
//!   ("keyframe n") so that the network sees larger motions; training used n ∈ {1, 2, 5}).
//!   A pair of frames `t` and `t + k` of a sequence at `fps` is a two-frame synthetic
//!   sequence at `fps / k`: every motion of `synth` (camera path and movers) is a
//!   function of time, so frame 1 at `fps / k` is the instant of frame k at `fps`;
//! - **identical views** (section 4.1, "Enforcing learning from two views": "we randomly
//!   use two identical views as input, and a fully rigid mask as output with 20 %
//!   probability"): the same frame twice, an all-rigid target and the identity pose.
//!   This differs from `synth`'s `static_camera_fraction`, where the camera pauses but
//!   the movers go on (two different images, a partly moving target).
//!
//! The identical-view draw is a stateless hash of (seed, step, slot), so a resumed run
//! needs no extra random state to repeat it.

use crate::rtn::RtnError;
use crate::synth::Realism;

/// The paper's frame intervals (keyframes 1, 2 and 5).
pub const PAPER_FRAME_INTERVALS: [usize; 3] = [1, 2, 5];
/// The paper's probability of an identical-view example.
pub const PAPER_IDENTICAL_VIEW_FRACTION: f64 = 0.2;
/// Largest frame interval accepted (1/60 of the frame rate still renders).
pub const MAX_FRAME_INTERVAL: usize = 60;

/// The frame rate at which a two-frame sequence's frames 0 and 1 are the frames 0 and
/// `interval` of a sequence at `fps`.
pub fn keyframe_fps(fps: f64, interval: usize) -> f64 {
    fps / interval.max(1) as f64
}

/// The interval of example `index` when `period` consecutive indices share one
/// (the intervals are cycled after the presets and the depth-noise alternation).
pub fn interval_of(intervals: &[usize], index: usize, period: usize) -> usize {
    if intervals.is_empty() {
        return 1;
    }
    intervals[(index / period.max(1)) % intervals.len()]
}

/// Checks frame intervals (non-empty, each in 1..=[`MAX_FRAME_INTERVAL`]) and an
/// identical-view fraction in [0, 1].
pub fn check(intervals: &[usize], identical_view_fraction: f64) -> Result<(), RtnError> {
    if intervals.is_empty() || intervals.iter().any(|&k| k == 0 || k > MAX_FRAME_INTERVAL) {
        return Err(RtnError::InvalidConfig(format!(
            "frame intervals {intervals:?} must be a non-empty list of 1..={MAX_FRAME_INTERVAL}"
        )));
    }
    if !(0.0..=1.0).contains(&identical_view_fraction) {
        return Err(RtnError::InvalidConfig(format!(
            "identical-view fraction {identical_view_fraction} outside [0, 1]"
        )));
    }
    Ok(())
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Whether batch slot `slot` of optimiser step `step` is an identical-view example:
/// a uniform draw in [0, 1) from a hash of (seed, step, slot) below `fraction`.
pub fn is_identical_view(seed: u64, step: usize, slot: usize, fraction: f64) -> bool {
    if fraction <= 0.0 {
        return false;
    }
    let h = splitmix64(splitmix64(splitmix64(seed ^ 0x1de7_1ca1) ^ step as u64) ^ slot as u64);
    // The top 53 bits as a uniform double in [0, 1).
    ((h >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// Largest frame interval whose examples get hand-held turns: the turns are defined
/// per second, so at interval 5 a frame would turn up to 20°, beyond any real camera.
pub const MAX_TURNS_INTERVAL: usize = 2;

/// The real-recording traits of example `index` (see [`crate::synth::Realism`]): each
/// of `traits` on with probability `probability`, by a stateless hash of (seed, index,
/// trait); hand-held turns only at frame intervals up to [`MAX_TURNS_INTERVAL`].
pub fn realism_of(
    seed: u64,
    index: usize,
    (probability, traits): (f64, Realism),
    interval: usize,
) -> Realism {
    let draw = |t: u64| {
        let h = splitmix64(splitmix64(splitmix64(seed ^ 0x4ea1_1577) ^ index as u64) ^ t);
        probability > 0.0 && ((h >> 11) as f64 / (1u64 << 53) as f64) < probability
    };
    Realism {
        near_structure: traits.near_structure && draw(1),
        handheld_turns: traits.handheld_turns && draw(2) && interval <= MAX_TURNS_INTERVAL,
        sensor_colour: traits.sensor_colour && draw(3),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{training_pair_config, SynthConfig, SynthPreset, SynthSequence};

    #[test]
    fn identical_views_come_at_the_asked_rate_and_repeat() {
        // Proves the draw: about 20 % of 10 000 slots (±2 %, > 6 σ), the same answer
        // for the same (seed, step, slot), and none at fraction 0 / all at 1.
        let n = 10_000;
        let hits = (0..n)
            .filter(|&i| is_identical_view(7, i / 8, i % 8, 0.2))
            .count();
        assert!((hits as f64 / n as f64 - 0.2).abs() < 0.02, "{hits}");
        assert_eq!(
            is_identical_view(7, 3, 1, 0.2),
            is_identical_view(7, 3, 1, 0.2)
        );
        assert!((0..100).all(|i| !is_identical_view(1, i, 0, 0.0)));
        assert!((0..100).all(|i| is_identical_view(1, i, 0, 1.0)));
    }

    #[test]
    fn longer_intervals_give_larger_camera_motion() {
        // Proves the keyframe mapping on synth's camera: over 8 sequences the mean
        // camera translation between frames 0 and 1 at fps/5 is more than twice that at
        // fps (a roughly linear growth with the interval; equal would mean no effect).
        let base = SynthConfig::new(SynthPreset::Low, 11, 2).with_size(32, 24);
        let motion = |k: usize| -> f64 {
            (0..8)
                .map(|i| {
                    let mut c = training_pair_config(&base, i);
                    c.fps = keyframe_fps(c.fps, k);
                    let s = SynthSequence::new(&c).unwrap();
                    let a = s.world_from_camera(0).unwrap();
                    let b = s.world_from_camera(1).unwrap();
                    (b.inverse() * a).translation.vector.norm()
                })
                .sum::<f64>()
                / 8.0
        };
        let (one, five) = (motion(1), motion(5));
        assert!(
            five > 2.0 * one,
            "interval 1: {one} m, interval 5: {five} m"
        );
    }

    #[test]
    fn bad_augmentation_settings_are_errors() {
        // Proves the checks: empty or zero intervals and fractions outside [0, 1].
        assert!(check(&PAPER_FRAME_INTERVALS, PAPER_IDENTICAL_VIEW_FRACTION).is_ok());
        assert!(check(&[], 0.2).is_err());
        assert!(check(&[0, 1], 0.2).is_err());
        assert!(check(&[1], 1.5).is_err());
        // Indices 0-2 take interval 1, 3-5 interval 2, 6-8 interval 5, then again.
        assert_eq!(interval_of(&[1, 2, 5], 4, 3), 2);
        assert_eq!(interval_of(&[1, 2, 5], 7, 3), 5);
        assert_eq!(interval_of(&[1, 2, 5], 9, 3), 1);
    }
}
