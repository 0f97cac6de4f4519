//! The "RANSAC + Flow" baseline of the paper (section 6.1, tables 1-2): three-point
//! RANSAC on the 3D-3D correspondences that flow and the depths of both frames give,
//! with the closed-form least-squares rigid fit of Kabsch / Umeyama (no scale) per
//! sample and on the final consensus set.
//!
//! Deterministic: samples come from a seeded ChaCha8 stream drawn in a fixed order;
//! hypotheses are scored in fixed batches (in parallel, each score a sequential count)
//! and the best is chosen by (inlier count, then first drawn), so the result does not
//! depend on the number of threads.

use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::camera::Se3;

/// RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacConfig {
    /// Most hypotheses drawn (the reference's 1000).
    pub max_iterations: usize,
    /// Stop early once a sample of inliers only has been drawn with this probability
    /// (the reference's 0.999).
    pub confidence: f64,
    /// A correspondence is an inlier when `|C1 p₀ − p₁|` is at most this, metres.
    pub inlier_threshold_m: f64,
    /// Seed of the sample stream.
    pub seed: u64,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            max_iterations: 1000,
            confidence: 0.999,
            inlier_threshold_m: 0.05,
            seed: 0,
        }
    }
}

/// Hypotheses drawn and scored together; fixed so results do not depend on threads.
const BATCH: usize = 64;
/// Samples whose triangle is thinner than this (m², twice the area) are skipped.
const MIN_DOUBLE_AREA_M2: f64 = 1e-8;

/// Least-squares rigid transform `T` minimising `Σ |T a_i − b_i|²` (Kabsch / Umeyama
/// without scale); `None` for fewer than 3 pairs or a degenerate (collinear) set.
pub fn kabsch(a: &[Point3<f64>], b: &[Point3<f64>]) -> Option<Se3> {
    if a.len() < 3 || a.len() != b.len() {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let cb = b.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let mut cov = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        cov += (p.coords - ca) * (q.coords - cb).transpose();
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    // Rank 2 is enough (three points span a plane); rank 1 is a line.
    let largest = s.max();
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(|x, y| y.total_cmp(x));
    if largest.is_nan() || largest <= 0.0 || sorted[1] <= 1e-12 * largest {
        return None;
    }
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let r = v * fix * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rotation * ca;
    Some(Se3::from_parts(Translation3::from(t), rotation))
}

/// Uniform index below `n` from the stream (rejection sampling, no modulo bias; written
/// out so that the sequence does not depend on a `rand` version's range algorithm).
fn index_below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    let n = n as u64;
    let zone = u64::MAX - (u64::MAX % n);
    loop {
        let x = rng.next_u64();
        if x < zone {
            return (x % n) as usize;
        }
    }
}

fn count_inliers(pose: &Se3, p0: &[Point3<f64>], p1: &[Point3<f64>], threshold_m: f64) -> usize {
    let t2 = threshold_m * threshold_m;
    p0.iter()
        .zip(p1)
        .filter(|(a, b)| (pose * **a - **b).norm_squared() <= t2)
        .count()
}

/// The consensus of a RANSAC run.
#[derive(Clone, Debug, PartialEq)]
pub struct Consensus {
    /// Kabsch fit on the final inliers.
    pub cam1_from_cam0: Se3,
    /// Per correspondence: within the threshold of the fit.
    pub inliers: Vec<bool>,
    /// Hypotheses drawn.
    pub hypotheses: usize,
}

/// Three-point RANSAC for `p1 ≈ C1 p0`; `None` when no non-degenerate hypothesis has at
/// least three inliers.
pub fn ransac(cfg: &RansacConfig, p0: &[Point3<f64>], p1: &[Point3<f64>]) -> Option<Consensus> {
    let n = p0.len();
    if n < 3 || n != p1.len() {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(usize, Se3)> = None;
    let mut drawn = 0usize;
    let mut required = cfg.max_iterations;
    while drawn < required.min(cfg.max_iterations) {
        let batch = BATCH.min(cfg.max_iterations - drawn);
        let samples: Vec<[usize; 3]> = (0..batch)
            .map(|_| {
                let i = index_below(&mut rng, n);
                let mut j = index_below(&mut rng, n - 1);
                if j >= i {
                    j += 1;
                }
                let (lo, hi) = (i.min(j), i.max(j));
                let mut k = index_below(&mut rng, n - 2);
                if k >= lo {
                    k += 1;
                }
                if k >= hi {
                    k += 1;
                }
                [i, j, k]
            })
            .collect();
        drawn += batch;
        let scored: Vec<Option<(usize, Se3)>> = samples
            .par_iter()
            .map(|s| {
                let a = [p0[s[0]], p0[s[1]], p0[s[2]]];
                let b = [p1[s[0]], p1[s[1]], p1[s[2]]];
                let double_area = (a[1] - a[0]).cross(&(a[2] - a[0])).norm();
                if double_area < MIN_DOUBLE_AREA_M2 {
                    return None;
                }
                let pose = kabsch(&a, &b)?;
                Some((count_inliers(&pose, p0, p1, cfg.inlier_threshold_m), pose))
            })
            .collect();
        for (count, pose) in scored.into_iter().flatten() {
            if best.as_ref().is_none_or(|(c, _)| count > *c) {
                best = Some((count, pose));
            }
        }
        if let Some((count, _)) = &best {
            let w = *count as f64 / n as f64;
            let miss = 1.0 - w * w * w;
            required = if miss <= 0.0 {
                0
            } else if miss >= 1.0 {
                cfg.max_iterations
            } else {
                let r = (1.0 - cfg.confidence).ln() / miss.ln();
                if r.is_finite() {
                    r.ceil().min(cfg.max_iterations as f64) as usize
                } else {
                    cfg.max_iterations
                }
            };
        }
    }
    let (count, pose) = best?;
    if count < 3 {
        return None;
    }
    // Refit on the consensus set once, then take the inliers of the refit.
    let t2 = cfg.inlier_threshold_m * cfg.inlier_threshold_m;
    let within = |pose: &Se3| -> Vec<bool> {
        p0.iter()
            .zip(p1)
            .map(|(a, b)| (pose * a - b).norm_squared() <= t2)
            .collect()
    };
    let first = within(&pose);
    let (a, b): (Vec<Point3<f64>>, Vec<Point3<f64>>) = p0
        .iter()
        .zip(p1)
        .zip(&first)
        .filter_map(|((a, b), &i)| i.then_some((*a, *b)))
        .unzip();
    let refit = kabsch(&a, &b).unwrap_or(pose);
    let refit_inliers = within(&refit);
    let (cam1_from_cam0, inliers) = if refit_inliers.iter().filter(|&&i| i).count() >= count {
        (refit, refit_inliers)
    } else {
        (pose, first)
    };
    Some(Consensus {
        cam1_from_cam0,
        inliers,
        hypotheses: drawn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let a = i as f64;
                Point3::new(
                    (a * 0.37).sin() * 2.0,
                    (a * 0.61).cos(),
                    2.0 + (a * 0.13).sin().abs() * 3.0,
                )
            })
            .collect()
    }

    #[test]
    fn kabsch_recovers_an_exact_transform_and_rejects_a_line() {
        // Proves the closed form (including the reflection fix) on noise-free pairs and
        // that collinear points are refused.
        let truth = Se3::new(Vector3::new(0.3, -0.1, 0.2), Vector3::new(0.2, -0.5, 0.9));
        let a = cloud(20);
        let b: Vec<Point3<f64>> = a.iter().map(|p| truth * p).collect();
        let t = kabsch(&a, &b).unwrap();
        let err = truth.inverse() * t;
        assert!(err.translation.vector.norm() < 1e-12 && err.rotation.angle() < 1e-12);
        let line: Vec<Point3<f64>> = (0..5).map(|i| Point3::new(i as f64, 0.0, 1.0)).collect();
        assert!(kabsch(&line, &line).is_none());
    }

    #[test]
    fn ransac_finds_the_majority_motion_and_is_reproducible() {
        // Proves consensus selection with 35 % of points on another rigid motion, exact
        // recovery after the refit, and bit-identical output for the same seed.
        let truth = Se3::new(
            Vector3::new(0.05, 0.01, -0.03),
            Vector3::new(0.01, 0.02, 0.0),
        );
        let other = Se3::new(Vector3::new(-0.3, 0.2, 0.1), Vector3::new(0.0, 0.0, 0.1));
        let a = cloud(400);
        let b: Vec<Point3<f64>> = a
            .iter()
            .enumerate()
            .map(|(i, p)| if i % 20 < 7 { other * p } else { truth * p })
            .collect();
        let cfg = RansacConfig::default();
        let c = ransac(&cfg, &a, &b).unwrap();
        let err = truth.inverse() * c.cam1_from_cam0;
        assert!(err.translation.vector.norm() < 1e-9 && err.rotation.angle() < 1e-9);
        assert_eq!(c.inliers.iter().filter(|&&i| i).count(), 400 - 140);
        assert!(
            c.hypotheses < cfg.max_iterations,
            "stops early: {}",
            c.hypotheses
        );
        assert_eq!(ransac(&cfg, &a, &b), Some(c));
    }

    #[test]
    fn index_below_covers_the_range_uniformly_enough() {
        // Proves the sampler stays in range and reaches every value.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut seen = [0usize; 5];
        for _ in 0..5000 {
            seen[index_below(&mut rng, 5)] += 1;
        }
        assert!(seen.iter().all(|&c| (800..1200).contains(&c)), "{seen:?}");
    }
}
