//! Robust Gauss-Newton on SE(3) (paper section 4.2, eq. 7, solved as the reference does
//! with Gauss-Newton and a Huber norm, stopping on a relative decrease of 1e-8).
//!
//! The residual of a correspondence is the reprojection error `π(C1 p₀) − u₁` in pixels
//! (frame-t point moved by the camera motion, against the flow target), weighted by the
//! Huber norm on its length. Steps are taken on the left, `C1 ← exp(ξ) C1` with
//! `ξ = (v, ω)`; a step that does not decrease the robust cost is retried with
//! Levenberg-Marquardt damping (`λ · diag(H)`), so plain Gauss-Newton steps are taken
//! whenever they work. Normal equations are summed in f64 over fixed chunks of
//! correspondences (in parallel), and the chunk sums are added in chunk order, so the
//! result is bit-reproducible whatever the number of threads.

use nalgebra::{Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use rayon::prelude::*;

use crate::camera::{Intrinsics, Se3};

/// An observation of the solver: a frame-t point and where the flow says it appears in
/// frame t+1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Frame-t camera coordinates, metres.
    pub p0: Point3<f64>,
    /// Flow target in frame t+1, pixels.
    pub u1: [f64; 2],
}

/// Solver settings (a subset of [`super::RefineConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverSettings {
    /// Huber threshold, pixels.
    pub huber_k_px: f64,
    /// Iteration cap of one solve.
    pub max_iterations: usize,
    /// Stop when the robust cost decreases by less than this fraction.
    pub relative_decrease: f64,
}

/// The outcome of one solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Solution {
    /// The camera motion C1.
    pub cam1_from_cam0: Se3,
    /// Accepted steps.
    pub iterations: usize,
    /// Robust cost `Σ ρ(|r|)` at the solution.
    pub cost: f64,
}

/// Moved points closer to the image plane than this (metres) have no residual.
const MIN_Z_M: f64 = 1e-6;
/// Residual length charged to a point that moved behind the camera, pixels: a constant
/// in the cost (so costs of different poses stay comparable) with no gradient.
const BEHIND_CAMERA_PX: f64 = 1e4;
/// A step shorter than this (metres / radians) means convergence.
const MIN_STEP: f64 = 1e-13;
/// Damping beyond which a failed step means "no further progress".
const MAX_LAMBDA: f64 = 1e4;

/// The Huber norm `ρ(e)` of a residual length `e` with threshold `k`.
#[inline]
pub fn huber(e: f64, k: f64) -> f64 {
    if e <= k {
        0.5 * e * e
    } else {
        k * (e - 0.5 * k)
    }
}

/// A pose prepared for many projections: its rotation as a matrix (cheaper per point
/// than the quaternion) and the intrinsics.
#[derive(Clone, Copy)]
struct Projector {
    rotation: nalgebra::Matrix3<f64>,
    translation: Vector3<f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl Projector {
    fn new(k: &Intrinsics, cam1_from_cam0: &Se3) -> Self {
        Self {
            rotation: *cam1_from_cam0.rotation.to_rotation_matrix().matrix(),
            translation: cam1_from_cam0.translation.vector,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }
    }

    /// Residual `π(C1 p₀) − u₁` and the moved point; `None` behind the camera.
    #[inline]
    fn residual(&self, obs: &Observation) -> Option<([f64; 2], Vector3<f64>)> {
        let q = self.rotation * obs.p0.coords + self.translation;
        if q.z < MIN_Z_M {
            return None;
        }
        let iz = 1.0 / q.z;
        let u = self.fx * q.x * iz + self.cx;
        let v = self.fy * q.y * iz + self.cy;
        Some(([u - obs.u1[0], v - obs.u1[1]], q))
    }

    #[inline]
    fn residual_px(&self, obs: &Observation) -> f64 {
        self.residual(obs)
            .map(|(r, _)| (r[0] * r[0] + r[1] * r[1]).sqrt())
            .unwrap_or(BEHIND_CAMERA_PX)
    }
}

/// Reprojection residual `π(C1 p₀) − u₁` and the moved point; `None` behind the camera.
#[inline]
pub fn residual(
    k: &Intrinsics,
    cam1_from_cam0: &Se3,
    obs: &Observation,
) -> Option<([f64; 2], Point3<f64>)> {
    Projector::new(k, cam1_from_cam0)
        .residual(obs)
        .map(|(r, q)| (r, Point3::from(q)))
}

/// Length of the reprojection residual, pixels (`BEHIND_CAMERA_PX` behind the camera).
#[inline]
pub fn residual_px(k: &Intrinsics, cam1_from_cam0: &Se3, obs: &Observation) -> f64 {
    Projector::new(k, cam1_from_cam0).residual_px(obs)
}

/// Robust cost and IRLS normal equations `(H, g)` at a pose.
pub(super) struct Normal {
    /// Robust cost at the pose.
    pub(super) cost: f64,
    /// Gauss-Newton approximation `Jᵀ W J` of the Hessian.
    pub(super) hessian: Matrix6<f64>,
    /// Gradient `Jᵀ W r`.
    pub(super) gradient: Vector6<f64>,
}

/// Observations per partial sum of the normal equations. Fixed, so that the chunks
/// (summed in parallel) and their order of addition never depend on the thread count.
const CHUNK: usize = 512;

fn linearise(k: &Intrinsics, pose: &Se3, obs: &[Observation], huber_k: f64) -> Normal {
    let partial: Vec<Normal> = obs
        .par_chunks(CHUNK)
        .map(|chunk| linearise_chunk(k, pose, chunk, huber_k))
        .collect();
    let mut total = Normal::zero();
    for p in &partial {
        total.cost += p.cost;
        total.hessian += p.hessian;
        total.gradient += p.gradient;
    }
    total
}

fn linearise_chunk(k: &Intrinsics, pose: &Se3, obs: &[Observation], huber_k: f64) -> Normal {
    let projector = Projector::new(k, pose);
    let mut lin = Normal::zero();
    let mut upper = [[0.0f64; 6]; 6];
    for o in obs {
        let Some((r, q)) = projector.residual(o) else {
            lin.cost += huber(BEHIND_CAMERA_PX, huber_k);
            continue;
        };
        let e = (r[0] * r[0] + r[1] * r[1]).sqrt();
        lin.cost += huber(e, huber_k);
        let weight = if e <= huber_k { 1.0 } else { huber_k / e };
        // Rows of d(u, v)/dξ: the pinhole derivative d(u, v)/dq times dq/dξ = [I | -[q]×]
        // for the left perturbation exp(ξ) q ≈ q + v + ω × q.
        let (iz, x, y) = (1.0 / q.z, q.x / q.z, q.y / q.z);
        let ju = [
            k.fx * iz,
            0.0,
            -k.fx * x * iz,
            -k.fx * x * y,
            k.fx * (1.0 + x * x),
            -k.fx * y,
        ];
        let jv = [
            0.0,
            k.fy * iz,
            -k.fy * y * iz,
            -k.fy * (1.0 + y * y),
            k.fy * x * y,
            k.fy * x,
        ];
        for a in 0..6 {
            let (wu, wv) = (weight * ju[a], weight * jv[a]);
            for b in a..6 {
                upper[a][b] += wu * ju[b] + wv * jv[b];
            }
            lin.gradient[a] += wu * r[0] + wv * r[1];
        }
    }
    lin.hessian = Matrix6::from_fn(|a, b| upper[a.min(b)][a.max(b)]);
    lin
}

/// `exp(ξ) · pose` for `ξ = (v, ω)` (a retraction on SE(3), exact to first order).
fn retract(pose: &Se3, step: &Vector6<f64>) -> Se3 {
    let v = Vector3::new(step[0], step[1], step[2]);
    let w = Vector3::new(step[3], step[4], step[5]);
    Se3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(w)) * pose
}

impl Normal {
    /// Empty sums, to add partial ones to.
    pub(super) fn zero() -> Self {
        Self {
            cost: 0.0,
            hessian: Matrix6::zeros(),
            gradient: Vector6::zeros(),
        }
    }
}

/// When [`minimise`] stops.
#[derive(Clone, Copy, Debug)]
pub(super) struct Stopping {
    /// Accepted steps at most.
    pub max_iterations: usize,
    /// Stop when a step lowers the cost by less than this fraction.
    pub relative_decrease: f64,
    /// Stop when a step is shorter than this (metres and radians together).
    pub min_step: f64,
}

/// Gauss-Newton on the left perturbation `C1 ← exp(ξ) C1` from `init`: plain steps
/// while they lower the cost, Levenberg-Marquardt damping (`λ · diag(H)`) when one does
/// not. Returns the pose, its linearisation and the accepted steps.
pub(super) fn minimise(
    init: &Se3,
    stopping: &Stopping,
    linearise: impl Fn(&Se3) -> Normal,
) -> (Se3, Normal, usize) {
    let mut pose = *init;
    let mut lin = linearise(&pose);
    let mut lambda = 0.0f64;
    let mut iterations = 0;
    while iterations < stopping.max_iterations && lin.cost > 0.0 {
        let mut accepted = None;
        while lambda <= MAX_LAMBDA {
            let mut a = lin.hessian;
            for d in 0..6 {
                // Damping scaled by the diagonal (as GTSAM's diagonalDamping), with a
                // floor so that a zero diagonal entry is still damped.
                a[(d, d)] += lambda * lin.hessian[(d, d)].max(1e-9);
            }
            let step = a.cholesky().map(|c| c.solve(&(-lin.gradient)));
            if let Some(step) = step.filter(|s| s.iter().all(|v| v.is_finite())) {
                if step.norm() < stopping.min_step {
                    break; // at the floor: nothing left to gain
                }
                let candidate = retract(&pose, &step);
                let next = linearise(&candidate);
                if next.cost <= lin.cost {
                    accepted = Some((candidate, next));
                    break;
                }
            }
            lambda = if lambda == 0.0 { 1e-6 } else { lambda * 10.0 };
        }
        let Some((candidate, next)) = accepted else {
            break; // no step decreases the cost: converged as far as it goes
        };
        iterations += 1;
        let decrease = lin.cost - next.cost;
        let previous_cost = lin.cost;
        pose = candidate;
        lin = next;
        lambda = if lambda < 1e-5 { 0.0 } else { lambda / 10.0 };
        if decrease <= stopping.relative_decrease * previous_cost {
            break;
        }
    }
    (pose, lin, iterations)
}

/// Minimises `Σ ρ(|π(C1 p₀) − u₁|)` over C1 from `init`.
pub fn solve(
    k: &Intrinsics,
    obs: &[Observation],
    init: &Se3,
    settings: &SolverSettings,
) -> Solution {
    let stopping = Stopping {
        max_iterations: settings.max_iterations,
        relative_decrease: settings.relative_decrease,
        min_step: MIN_STEP,
    };
    let (pose, lin, iterations) = minimise(init, &stopping, |pose| {
        linearise(k, pose, obs, settings.huber_k_px)
    });
    Solution {
        cam1_from_cam0: pose,
        iterations,
        cost: lin.cost,
    }
}

/// The outcome of [`solve_gated`].
#[derive(Clone, Debug, PartialEq)]
pub struct GatedSolution {
    /// The camera motion C1.
    pub cam1_from_cam0: Se3,
    /// Per observation: residual at most the gate at the solution.
    pub inliers: Vec<bool>,
    /// Accepted steps over all rounds.
    pub iterations: usize,
}

/// Rounds of [`solve`] after which the inlier set of the gate is taken as final.
const MAX_GATE_ROUNDS: usize = 5;

/// [`solve`] with an outlier gate (the Iverson bracket of eq. 7): solve on every
/// observation, keep those whose residual is at most `gate_px`, solve again on them from
/// the last pose, until the set stops changing (at most a few rounds). Fails with the
/// number that passed when fewer than `min_inliers` pass the gate.
pub fn solve_gated(
    k: &Intrinsics,
    obs: &[Observation],
    init: &Se3,
    settings: &SolverSettings,
    gate_px: f64,
    min_inliers: usize,
) -> Result<GatedSolution, usize> {
    let mut active: Vec<bool> = vec![true; obs.len()];
    let mut pose = *init;
    let mut iterations = 0;
    for _ in 0..MAX_GATE_ROUNDS {
        let subset: Vec<Observation> = obs
            .iter()
            .zip(&active)
            .filter_map(|(o, &a)| a.then_some(*o))
            .collect();
        let solution = solve(k, &subset, &pose, settings);
        pose = solution.cam1_from_cam0;
        iterations += solution.iterations;
        let projector = Projector::new(k, &pose);
        let gated: Vec<bool> = obs
            .iter()
            .map(|o| projector.residual_px(o) <= gate_px)
            .collect();
        let passed = gated.iter().filter(|&&g| g).count();
        if passed < min_inliers {
            return Err(passed);
        }
        let settled = gated == active;
        active = gated;
        if settled {
            break;
        }
    }
    // `active` is the gate evaluated at the final pose (the loop ends right after it
    // is recomputed).
    Ok(GatedSolution {
        cam1_from_cam0: pose,
        inliers: active,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> SolverSettings {
        SolverSettings {
            huber_k_px: 1.0,
            max_iterations: 100,
            relative_decrease: 1e-8,
        }
    }

    fn cloud() -> Vec<Point3<f64>> {
        (0..200)
            .map(|i| {
                let a = i as f64;
                Point3::new(
                    (a * 0.37).sin() * 1.5,
                    (a * 0.61).cos() * 1.0,
                    2.0 + (a * 0.13).sin().abs() * 3.0,
                )
            })
            .collect()
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        // Proves the analytic IRLS gradient: for residuals under the Huber threshold the
        // gradient of the cost equals the numeric derivative along each ξ direction.
        let k = Intrinsics::new(300.0, 310.0, 160.0, 120.0);
        let truth = Se3::new(
            Vector3::new(0.05, -0.02, 0.1),
            Vector3::new(0.01, 0.03, -0.02),
        );
        let pose = Se3::new(
            Vector3::new(0.051, -0.021, 0.1),
            Vector3::new(0.0101, 0.03, -0.02),
        );
        let obs: Vec<Observation> = cloud()
            .into_iter()
            .map(|p| {
                let u = k.project(&(truth * p)).unwrap();
                Observation {
                    p0: p,
                    u1: [u.x, u.y],
                }
            })
            .collect();
        let lin = linearise(&k, &pose, &obs, 100.0);
        for d in 0..6 {
            let mut step = Vector6::zeros();
            step[d] = 1e-7;
            let plus = linearise(&k, &retract(&pose, &step), &obs, 100.0).cost;
            let minus = linearise(&k, &retract(&pose, &(-step)), &obs, 100.0).cost;
            let numeric = (plus - minus) / 2e-7;
            let rel = (numeric - lin.gradient[d]).abs() / lin.gradient[d].abs().max(1e-3);
            assert!(rel < 1e-4, "dir {d}: {numeric} vs {}", lin.gradient[d]);
        }
    }

    #[test]
    fn thirty_percent_outliers_do_not_stop_convergence() {
        // Proves the robustness the issue asks for: with 30 % of the correspondences
        // replaced by gross outliers (targets anywhere in a 320×240 image, seeded), the
        // Huber solve from identity plus the outlier gate still lands on the true C1 and
        // gates out exactly the corrupted points that are off by more than the gate.
        use rand_chacha::rand_core::{Rng, SeedableRng};
        let k = Intrinsics::new(300.0, 300.0, 160.0, 120.0);
        let truth = Se3::new(
            Vector3::new(0.06, -0.02, 0.04),
            Vector3::new(0.02, -0.03, 0.01),
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let uniform =
            |rng: &mut rand_chacha::ChaCha8Rng| (rng.next_u32() as f64) / (u32::MAX as f64);
        let points: Vec<Point3<f64>> = (0..2000)
            .map(|i| {
                let a = i as f64;
                Point3::new(
                    (a * 0.37).sin() * 1.5,
                    (a * 0.61).cos(),
                    2.0 + (a * 0.13).sin().abs() * 3.0,
                )
            })
            .collect();
        let mut corrupted = vec![false; points.len()];
        let obs: Vec<Observation> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let u = k.project(&(truth * p)).unwrap();
                if i % 10 < 3 {
                    let (x, y) = (uniform(&mut rng) * 320.0, uniform(&mut rng) * 240.0);
                    corrupted[i] = (x - u.x).hypot(y - u.y) > 3.0;
                    Observation { p0: *p, u1: [x, y] }
                } else {
                    Observation {
                        p0: *p,
                        u1: [u.x, u.y],
                    }
                }
            })
            .collect();
        let sol = solve_gated(&k, &obs, &Se3::identity(), &settings(), 3.0, 10).unwrap();
        let err = truth.inverse() * sol.cam1_from_cam0;
        assert!(err.translation.vector.norm() < 1e-6, "{err:?}");
        assert!(err.rotation.angle() < 1e-6);
        for (i, &inlier) in sol.inliers.iter().enumerate() {
            assert_eq!(inlier, !corrupted[i], "point {i}");
        }
    }

    #[test]
    fn converges_from_identity_to_the_exact_motion() {
        // Proves quadratic-ish convergence to the true pose from identity on exact data.
        let k = Intrinsics::new(300.0, 300.0, 160.0, 120.0);
        let truth = Se3::new(
            Vector3::new(0.08, 0.03, -0.05),
            Vector3::new(-0.04, 0.05, 0.02),
        );
        let obs: Vec<Observation> = cloud()
            .into_iter()
            .map(|p| {
                let u = k.project(&(truth * p)).unwrap();
                Observation {
                    p0: p,
                    u1: [u.x, u.y],
                }
            })
            .collect();
        let s = solve(&k, &obs, &Se3::identity(), &settings());
        let err = truth.inverse() * s.cam1_from_cam0;
        assert!(err.translation.vector.norm() < 1e-9, "{err:?}");
        assert!(err.rotation.angle() < 1e-9);
        assert!(s.iterations < 30, "{}", s.iterations);
    }

    #[test]
    fn huber_is_quadratic_then_linear_and_continuous() {
        // Proves the robust norm's two branches and their junction at k.
        assert_eq!(huber(0.5, 1.0), 0.125);
        assert_eq!(huber(3.0, 1.0), 2.5);
        assert!((huber(1.0 + 1e-12, 1.0) - huber(1.0, 1.0)).abs() < 1e-11);
    }

    #[test]
    fn gate_rejects_gross_outliers_and_reports_them() {
        // Proves the gate: 20 % of observations displaced by 30 px are flagged as
        // outliers and the pose is recovered exactly from the rest.
        let k = Intrinsics::new(300.0, 300.0, 160.0, 120.0);
        let truth = Se3::new(Vector3::new(0.02, 0.0, 0.03), Vector3::new(0.0, 0.02, 0.0));
        let obs: Vec<Observation> = cloud()
            .into_iter()
            .enumerate()
            .map(|(i, p)| {
                let u = k.project(&(truth * p)).unwrap();
                let off = if i % 5 == 0 { 30.0 } else { 0.0 };
                Observation {
                    p0: p,
                    u1: [u.x + off, u.y],
                }
            })
            .collect();
        let g = solve_gated(&k, &obs, &Se3::identity(), &settings(), 3.0, 10).unwrap();
        let err = truth.inverse() * g.cam1_from_cam0;
        assert!(err.translation.vector.norm() < 1e-9 && err.rotation.angle() < 1e-9);
        for (i, &inl) in g.inliers.iter().enumerate() {
            assert_eq!(inl, i % 5 != 0, "{i}");
        }
        assert_eq!(
            solve_gated(&k, &obs, &Se3::identity(), &settings(), 3.0, 190),
            Err(160)
        );
    }
}
