//! Camera-motion refinement from rigidity and flow (paper section 4.2, eq. 7) and the
//! baselines the paper compares it with (section 6.1): "refine only" (no rigidity,
//! identity start) and three-point RANSAC on flow + depth.
//!
//! The pipeline follows the authors' released implementation (NVlabs/learningrigidity,
//! `pose_refine.py` and `flow2pose`): forward-backward flow consistency at 0.75 px gives
//! the occlusion map; the non-rigid mask is dilated (5×5) and the consistent region
//! eroded (10×10) so that boundaries are excluded; correspondences are sampled on a
//! stride-4 grid at least 8 px from the border, with valid depth in 0.01-500 m, at most
//! 12 000 of them (the closest to the camera, as the paper says); a Huber (k = 1)
//! Gauss-Newton on SE(3) from the initial pose, stopping on a relative decrease of 1e-8.
//!
//! Where this differs from the reference, on purpose:
//! - the residual is the reprojection error in pixels of the frame-t point moved by C1
//!   against the flow target (so Huber k and the gate are in pixels and only frame-t
//!   depth is needed), where the reference compares 3D points `C1 x₀ − x₁` (eq. 7 as
//!   written) with depth of both frames;
//! - the outlier gate is on the reprojection error after each solve (re-solving on the
//!   inliers), where the reference gates once on the raw 3D displacement `|x₀ − x₁|`;
//! - the occlusion map is the forward-backward check of frame t's pixels (the reference
//!   checks frame t+1's pixels and indexes the result with frame-t coordinates).
//!
//! The result is the camera motion C1: frame-t camera coordinates → frame-(t+1).
//!
//! [`pair`] is the whole pose of a frame pair as the pose stage runs it: this refinement
//! (or a baseline), the checks and the dense alignment around it, and the composition of
//! equations 3-5.

pub mod depth_guide;
pub mod direct;
pub mod explained;
pub mod gauss_newton;
mod masks;
pub mod pair;
pub mod photometric;
pub mod problem;
mod ransac;
pub mod regions;
pub mod sampling;
#[cfg(test)]
pub(crate) mod test_scene;

pub use masks::{is_rigid, RIGID_FROM};
pub use ransac::{kabsch, RansacConfig};

pub use problem::{RefineConfig, RefineError, RefineInput, RefineResult};

use crate::camera::{Intrinsics, Se3};
use crate::frame::Mask;
use gauss_newton::{residual_px, solve_gated, Observation};
use sampling::Correspondence;

fn observations(correspondences: &[Correspondence]) -> Vec<Observation> {
    correspondences
        .iter()
        .map(|c| Observation {
            p0: c.p0,
            u1: [c.u1.x, c.u1.y],
        })
        .collect()
}

/// Gated Gauss-Newton on `obs` from `init`, packed into a [`RefineResult`].
fn finish(
    cfg: &RefineConfig,
    intrinsics: &Intrinsics,
    obs: &[Observation],
    init: &Se3,
    candidates: usize,
    occlusion: Mask,
) -> Result<RefineResult, RefineError> {
    let solution = solve_gated(
        intrinsics,
        obs,
        init,
        &cfg.solver(),
        cfg.outlier_gate_px,
        cfg.min_points,
    )
    .map_err(|found| RefineError::TooFewPoints {
        stage: "inliers within the outlier gate",
        found,
        required: cfg.min_points,
    })?;
    let pose = solution.cam1_from_cam0;
    let (mut sum_sq, mut inliers) = (0.0f64, 0usize);
    for (o, &inlier) in obs.iter().zip(&solution.inliers) {
        if inlier {
            let e = residual_px(intrinsics, &pose, o);
            sum_sq += e * e;
            inliers += 1;
        }
    }
    Ok(RefineResult {
        cam1_from_cam0: pose,
        inliers,
        points_used: obs.len(),
        candidates,
        residual_px: (sum_sq / inliers.max(1) as f64).sqrt(),
        iterations: solution.iterations,
        occlusion,
    })
}

/// Refines the camera motion of a pair (section 4.2) from `init` (the RTN pose when there
/// is one, else `Se3::identity()`). Without rigidity this is the "refine only" baseline.
pub fn refine_camera_motion(
    cfg: &RefineConfig,
    input: &RefineInput<'_>,
    init: &Se3,
) -> Result<RefineResult, RefineError> {
    cfg.validate()?;
    input.validate()?;
    let samples = sampling::sample_correspondences(cfg, input, false);
    let n = samples.correspondences.len();
    if n < cfg.min_points {
        return Err(RefineError::TooFewPoints {
            stage: "correspondences",
            found: n,
            required: cfg.min_points,
        });
    }
    let obs = observations(&samples.correspondences);
    finish(
        cfg,
        &input.intrinsics,
        &obs,
        init,
        samples.candidates,
        samples.occlusion,
    )
}

/// The "RANSAC + Flow" baseline: three-point RANSAC on the 3D-3D correspondences of flow
/// and both depths (sampled like the refinement, with the rigidity masks when given),
/// then the same gated Gauss-Newton on the RANSAC inliers from the RANSAC pose.
pub fn ransac_camera_motion(
    cfg: &RefineConfig,
    ransac_cfg: &RansacConfig,
    input: &RefineInput<'_>,
) -> Result<RefineResult, RefineError> {
    cfg.validate()?;
    input.validate()?;
    if input.depth1_m.is_none() {
        return Err(RefineError::MissingDepth1);
    }
    if !(ransac_cfg.inlier_threshold_m > 0.0
        && ransac_cfg.confidence > 0.0
        && ransac_cfg.confidence < 1.0)
    {
        return Err(RefineError::InvalidConfig(
            "RANSAC needs inlier_threshold_m > 0 and 0 < confidence < 1",
        ));
    }
    let samples = sampling::sample_correspondences(cfg, input, true);
    let c = &samples.correspondences;
    let too_few = |stage, found| RefineError::TooFewPoints {
        stage,
        found,
        required: cfg.min_points,
    };
    if c.len() < cfg.min_points {
        return Err(too_few("3D-3D correspondences", c.len()));
    }
    let p0: Vec<_> = c.iter().map(|c| c.p0).collect();
    // `need_depth1` sampling sets p1 on every kept correspondence.
    let p1: Vec<_> = c.iter().filter_map(|c| c.p1).collect();
    let consensus = ransac::ransac(ransac_cfg, &p0, &p1).ok_or(too_few("RANSAC inliers", 0))?;
    let kept: Vec<Correspondence> = c
        .iter()
        .zip(&consensus.inliers)
        .filter_map(|(c, &i)| i.then_some(*c))
        .collect();
    if kept.len() < cfg.min_points {
        return Err(too_few("RANSAC inliers", kept.len()));
    }
    finish(
        cfg,
        &input.intrinsics,
        &observations(&kept),
        &consensus.cam1_from_cam0,
        samples.candidates,
        samples.occlusion,
    )
}

#[cfg(test)]
mod tests;
