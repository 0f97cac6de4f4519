//! `rigidflow eval` against a recording whose only ground truth is the camera's poses on
//! `/tf` (TUM RGB-D's motion capture via `rigidflow import tum`, at its own ~100 Hz):
//! each pair's estimated motion `cam1_from_cam0` against `inv(world_from_cam(t+1)) ·
//! world_from_cam(t)`, the true poses interpolated at the two image stamps; the RPE
//! over fixed time windows along the composed pair motions (TUM's `evaluate_rpe.py
//! --fixed_delta --delta_unit s`); and each pair's rigid fraction.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::Context;
use serde::Serialize;

use super::{mask, pose};
use crate::camera::Se3;
use crate::eval::{
    compose_motions, relative_pose_error, summarize_windows, window_errors, PoseTrack,
    RelativePoseError, TrajectoryFrame, DEFAULT_MAX_GAP_NS, DEFAULT_MAX_OUTSIDE_NS,
};
use crate::log::auxiliary::AuxMessage;
use crate::log::scan::{LogScan, StampedTransform};
use crate::log::{topics, LogReader};
use crate::outputs::read::{has_estimate, OutputMessages};
use crate::refine::is_rigid;

/// The `kind` of a pose-only report in its JSON.
pub const KIND: &str = "poses";

/// The metrics of one pair against the true poses.
#[derive(Clone, Debug, Serialize)]
pub struct PosePairReport {
    /// Index of the pair's log in [`PoseEvalReport::logs`] (the order of the outputs).
    pub log: usize,
    /// Pair index (0-based, in the ground truth's frame order).
    pub pair: usize,
    /// Frame t's stamp.
    pub stamp_ns: u64,
    /// Frame t+1's stamp (`PairStats.stamp_next`).
    pub stamp_next_ns: u64,
    /// False when the output has no refined pose for the pair (as for synth ground truth).
    pub refined: bool,
    /// RPE translation, metres.
    pub rpe_t_m: f64,
    /// RPE rotation, degrees.
    pub rpe_r_deg: f64,
    /// Length of the true motion's translation, metres.
    pub true_t_m: f64,
    /// Angle of the true motion's rotation, degrees.
    pub true_r_deg: f64,
    /// Fraction of the output rigidity's pixels that are rigid (≥ 128).
    pub rigid_fraction: f64,
}

/// The figures over a group of pairs.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PoseGroupReport {
    /// Group name.
    pub group: String,
    /// Ground-truth pairs: scored, skipped and missing.
    pub pairs: usize,
    /// Pairs scored.
    pub scored: usize,
    /// Pairs skipped: a stamp without a true pose (outside the poses or in a gap).
    pub skipped: usize,
    /// Pairs without a refined pose or missing from the output.
    pub failures: usize,
    /// Mean RPE(t), metres.
    pub rpe_t_m: Option<f64>,
    /// Median RPE(t), metres.
    pub rpe_t_median_m: Option<f64>,
    /// Worst RPE(t), metres.
    pub rpe_t_max_m: Option<f64>,
    /// Mean RPE(r), degrees.
    pub rpe_r_deg: Option<f64>,
    /// Median RPE(r), degrees.
    pub rpe_r_median_deg: Option<f64>,
    /// Worst RPE(r), degrees.
    pub rpe_r_max_deg: Option<f64>,
    /// Mean true translation a pair, metres.
    pub true_t_m: Option<f64>,
    /// Mean true rotation a pair, degrees.
    pub true_r_deg: Option<f64>,
    /// Windows of the trajectory RPE.
    pub windows: usize,
    /// Mean translation error over the windows, metres.
    pub window_rpe_t_m: Option<f64>,
    /// RMSE of the translation error over the windows, metres.
    pub window_rpe_t_rmse_m: Option<f64>,
    /// Mean rotation error over the windows, degrees.
    pub window_rpe_r_deg: Option<f64>,
    /// Mean rigid fraction.
    pub rigid_fraction: Option<f64>,
    /// Lowest rigid fraction.
    pub rigid_fraction_min: Option<f64>,
}

/// One output log and its poses.
#[derive(Clone, Debug, Serialize)]
pub struct PoseLogReport {
    /// The output log.
    pub output: String,
    /// Its ground-truth log.
    pub gt: String,
    /// The `/tf` parent frame of the poses used (the world).
    pub pose_parent: String,
    /// The `/tf` child frame of the poses used (the camera).
    pub pose_child: String,
    /// Poses in the ground truth.
    pub poses: usize,
    /// The figures over its pairs (group "all" of this log alone).
    pub all: PoseGroupReport,
    /// Ground-truth pairs this output does not have.
    pub missing_pairs: usize,
    /// Pairs skipped for want of a true pose, each with why.
    pub skipped: Vec<String>,
}

/// The whole pose-only report.
#[derive(Clone, Debug, Serialize)]
pub struct PoseEvalReport {
    /// Always [`KIND`]: tells this report from the synth one.
    pub kind: &'static str,
    /// Window of the trajectory RPE, seconds.
    pub rpe_window_s: f64,
    /// Per pair, log by log.
    pub pairs: Vec<PosePairReport>,
    /// The pairs and windows of every log pooled (group "all").
    pub groups: Vec<PoseGroupReport>,
    /// Per log: its files and the figures over its own pairs.
    pub logs: Vec<PoseLogReport>,
    /// Ground-truth pairs that the outputs do not have, over every log.
    pub missing_pairs: usize,
    /// Pairs skipped for want of a true pose, over every log.
    pub skipped_pairs: usize,
}

/// The pairs of one log, scored.
pub(super) struct PoseLogPairs {
    pairs: Vec<PosePairReport>,
    windows: Vec<RelativePoseError>,
    missing: usize,
    skipped: Vec<String>,
    parent: String,
    child: String,
    poses: usize,
}

/// The `/tf` chain `(parent, child)` of the camera: the one whose child is the colour
/// stream's frame `frame_id`, else the only one, else the only one whose child is named
/// like a camera.
fn camera_chain(
    transforms: &[StampedTransform],
    frame_id: Option<&str>,
    gt_path: &Path,
) -> anyhow::Result<(String, String)> {
    let chains: BTreeSet<(&str, &str)> = transforms
        .iter()
        .map(|t| (t.parent.as_str(), t.child.as_str()))
        .collect();
    let only = |found: Vec<&(&str, &str)>| match found.as_slice() {
        [(parent, child)] => Some((parent.to_string(), child.to_string())),
        _ => None,
    };
    if let Some(id) = frame_id {
        let named: Vec<&(&str, &str)> = chains.iter().filter(|(_, c)| *c == id).collect();
        anyhow::ensure!(
            named.len() <= 1,
            "{}: /tf has poses of the camera frame {id} in several parents ({}): cannot tell \
             which is the world",
            gt_path.display(),
            named.iter().map(|(p, _)| *p).collect::<Vec<_>>().join(", ")
        );
        if let Some(chain) = only(named) {
            return Ok(chain);
        }
    }
    if let Some(chain) = only(chains.iter().collect()) {
        return Ok(chain);
    }
    let cameras = chains
        .iter()
        .filter(|(_, c)| c.contains("camera") || c.contains("optical"))
        .collect();
    only(cameras).ok_or_else(|| {
        anyhow::anyhow!(
            "{}: /tf has poses of several frames ({}) and none is the colour stream's frame{}: \
             cannot tell which is the camera",
            gt_path.display(),
            chains
                .iter()
                .map(|(p, c)| format!("{p} → {c}"))
                .collect::<Vec<_>>()
                .join(", "),
            frame_id.map_or_else(String::new, |id| format!(" {id}"))
        )
    })
}

/// A contiguous run of scored pairs: frame k+1 of one is frame t of the next.
#[derive(Default)]
struct Segment {
    stamps_ns: Vec<u64>,
    world_from_cam_true: Vec<Se3>,
    cam1_from_cam0_est: Vec<Se3>,
}

impl Segment {
    fn window_errors(&self, window_ns: u64) -> Vec<RelativePoseError> {
        let frames: Vec<TrajectoryFrame> = compose_motions(&self.cam1_from_cam0_est)
            .into_iter()
            .zip(self.stamps_ns.iter().zip(&self.world_from_cam_true))
            .map(
                |(cam_from_cam0_est, (&stamp_ns, &world_from_cam_true))| TrajectoryFrame {
                    stamp_ns,
                    cam_from_cam0_est,
                    world_from_cam_true,
                },
            )
            .collect();
        window_errors(&frames, window_ns)
    }
}

/// Scores one output log against the poses of its ground truth; its pairs carry `log`.
pub(super) fn evaluate_log(
    log: usize,
    output: &Path,
    gt_path: &Path,
    gt_scan: &LogScan,
    stream: &crate::cli::StreamArgs,
    window_ns: u64,
) -> anyhow::Result<PoseLogPairs> {
    let streams = gt_scan.rgbd_streams(gt_path, &stream.options(None))?;
    let frame_id = gt_scan
        .topics
        .iter()
        .find(|t| t.topic == streams.color_topic)
        .and_then(|t| t.frame_id.as_deref());
    let (parent, child) = camera_chain(&gt_scan.transforms, frame_id, gt_path)?;
    let track = PoseTrack::new(
        gt_scan
            .transforms
            .iter()
            .filter(|t| t.parent == parent && t.child == child)
            .map(|t| (t.stamp_ns, t.parent_from_child)),
    );
    let at = |stamp_ns: u64| {
        track.world_from_camera_at(stamp_ns, DEFAULT_MAX_OUTSIDE_NS, DEFAULT_MAX_GAP_NS)
    };
    let out_reader = LogReader::open(output)?;
    let mut out = OutputMessages::new(
        &out_reader,
        &[topics::CAMERA_MOTION, topics::RIGIDITY, topics::STATS],
    )?;
    let (mut pairs, mut segments) = (Vec::new(), Vec::<Segment>::new());
    let (mut missing, mut skipped) = (0usize, Vec::new());
    for (index, w) in streams.pairs.windows(2).enumerate() {
        let s = w[0].color_stamp_ns;
        let Some(est) = out.take(topics::CAMERA_MOTION, s)? else {
            missing += 1;
            continue;
        };
        let cam1_from_cam0_est = pose(Some(est), topics::CAMERA_MOTION)?;
        let ctx = |t: &str| format!("{t} at stamp {s}");
        let (refined, stamp_next_ns) = match out.take(topics::STATS, s)? {
            Some(AuxMessage::Stats {
                refined,
                pose_source,
                stamp_next_ns,
                ..
            }) => (
                has_estimate(refined, &pose_source),
                stamp_next_ns.unwrap_or(w[1].color_stamp_ns),
            ),
            _ => (false, w[1].color_stamp_ns),
        };
        let rigidity = mask(out.take(topics::RIGIDITY, s)?, &ctx(topics::RIGIDITY))?;
        out.forget_before(s);
        let (world_from_cam0, world_from_cam1) = match (at(s), at(stamp_next_ns)) {
            (Ok(a), Ok(b)) => (a, b),
            (Err(e), _) | (_, Err(e)) => {
                skipped.push(format!("pair {index} (stamp {s}): {e}"));
                continue;
            }
        };
        let cam1_from_cam0_true = world_from_cam1.inverse() * world_from_cam0;
        let rpe = relative_pose_error(&cam1_from_cam0_est, &cam1_from_cam0_true);
        pairs.push(PosePairReport {
            log,
            pair: index,
            stamp_ns: s,
            stamp_next_ns,
            refined,
            rpe_t_m: rpe.translation_m,
            rpe_r_deg: rpe.rotation_deg,
            true_t_m: cam1_from_cam0_true.translation.vector.norm(),
            true_r_deg: cam1_from_cam0_true.rotation.angle().to_degrees(),
            rigid_fraction: rigidity.data.iter().filter(|&&v| is_rigid(v)).count() as f64
                / rigidity.len().max(1) as f64,
        });
        let continues = segments
            .last()
            .is_some_and(|g| g.stamps_ns.last() == Some(&s));
        if !continues {
            segments.push(Segment {
                stamps_ns: vec![s],
                world_from_cam_true: vec![world_from_cam0],
                ..Segment::default()
            });
        }
        if let Some(g) = segments.last_mut() {
            g.stamps_ns.push(stamp_next_ns);
            g.world_from_cam_true.push(world_from_cam1);
            g.cam1_from_cam0_est.push(cam1_from_cam0_est);
        }
    }
    if pairs.is_empty() {
        if let Some(first) = skipped.first() {
            anyhow::bail!(
                "none of the {} pairs of {} has true poses in {} ({} → {}, {} poses); {first}",
                skipped.len(),
                output.display(),
                gt_path.display(),
                parent,
                child,
                track.len()
            );
        }
    }
    Ok(PoseLogPairs {
        pairs,
        windows: segments
            .iter()
            .flat_map(|g| g.window_errors(window_ns))
            .collect(),
        missing,
        skipped,
        parent,
        child,
        poses: track.len(),
    })
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

fn max(values: &[f64]) -> Option<f64> {
    values.iter().copied().reduce(f64::max)
}

fn group(
    name: &str,
    pairs: &[&PosePairReport],
    windows: &[RelativePoseError],
    skipped: usize,
    missing: usize,
) -> PoseGroupReport {
    let of = |f: fn(&PosePairReport) -> f64| pairs.iter().map(|p| f(p)).collect::<Vec<f64>>();
    let (t, r, rigid) = (
        of(|p| p.rpe_t_m),
        of(|p| p.rpe_r_deg),
        of(|p| p.rigid_fraction),
    );
    let w = summarize_windows(windows);
    PoseGroupReport {
        group: name.to_string(),
        pairs: pairs.len() + skipped + missing,
        scored: pairs.len(),
        skipped,
        failures: pairs.iter().filter(|p| !p.refined).count() + missing,
        rpe_t_m: mean(&t),
        rpe_t_median_m: median(&t),
        rpe_t_max_m: max(&t),
        rpe_r_deg: mean(&r),
        rpe_r_median_deg: median(&r),
        rpe_r_max_deg: max(&r),
        true_t_m: mean(&of(|p| p.true_t_m)),
        true_r_deg: mean(&of(|p| p.true_r_deg)),
        windows: w.windows,
        window_rpe_t_m: w.translation_mean_m,
        window_rpe_t_rmse_m: w.translation_rmse_m,
        window_rpe_r_deg: w.rotation_mean_deg,
        rigid_fraction: mean(&rigid),
        rigid_fraction_min: rigid.iter().copied().reduce(f64::min),
    }
}

/// The report over the scored logs, `(output, gt, pairs)` in order.
pub(super) fn report(logs: Vec<(&Path, &Path, PoseLogPairs)>, window_s: f64) -> PoseEvalReport {
    let (mut pairs, mut windows, mut reports) = (Vec::new(), Vec::new(), Vec::new());
    for (output, gt, scored) in logs {
        reports.push(PoseLogReport {
            output: output.display().to_string(),
            gt: gt.display().to_string(),
            pose_parent: scored.parent,
            pose_child: scored.child,
            poses: scored.poses,
            all: group(
                "all",
                &scored.pairs.iter().collect::<Vec<_>>(),
                &scored.windows,
                scored.skipped.len(),
                scored.missing,
            ),
            missing_pairs: scored.missing,
            skipped: scored.skipped,
        });
        pairs.extend(scored.pairs);
        windows.extend(scored.windows);
    }
    let missing = reports.iter().map(|l| l.missing_pairs).sum();
    let skipped = reports.iter().map(|l| l.skipped.len()).sum();
    let all = group(
        "all",
        &pairs.iter().collect::<Vec<_>>(),
        &windows,
        skipped,
        missing,
    );
    PoseEvalReport {
        kind: KIND,
        rpe_window_s: window_s,
        pairs,
        groups: vec![all],
        logs: reports,
        missing_pairs: missing,
        skipped_pairs: skipped,
    }
}

/// A stamp as seconds with microseconds (TUM's file names), exactly.
fn seconds(stamp_ns: u64) -> String {
    format!(
        "{}.{:06}",
        stamp_ns / 1_000_000_000,
        stamp_ns % 1_000_000_000 / 1000
    )
}

fn f(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{:.digits$}", x * scale))
}

/// The group figures, one row per `(name, group)`.
fn print_groups(title: &str, rows: &[(String, &PoseGroupReport)], window_s: f64) {
    let w = rows
        .iter()
        .map(|(name, _)| name.chars().count())
        .chain([title.len(), 5])
        .max()
        .unwrap_or(5);
    println!(
        "{:>w$}  {:>5}  {:>7}  {:>8}  {:>24}  {:>21}  {:>7}  {:>26}  {:>13}",
        "",
        "",
        "",
        "",
        "RPE(t) mm a pair",
        "RPE(r) ° a pair",
        "",
        format!("RPE over {window_s} s windows"),
        "rigid"
    );
    println!(
        "{:>w$}  {:>5}  {:>7}  {:>8}  {:>7} {:>8} {:>7}  {:>6} {:>7} {:>6}  {:>7}  {:>8} {:>8} {:>8}  {:>6} {:>6}",
        title,
        "pairs",
        "skipped",
        "failures",
        "mean",
        "median",
        "max",
        "mean",
        "median",
        "max",
        "windows",
        "t mm",
        "RMSE mm",
        "r °",
        "mean",
        "min"
    );
    for (name, g) in rows {
        println!(
            "{:>w$}  {:>5}  {:>7}  {:>8}  {:>7} {:>8} {:>7}  {:>6} {:>7} {:>6}  {:>7}  {:>8} {:>8} {:>8}  {:>6} {:>6}",
            name,
            g.pairs,
            g.skipped,
            g.failures,
            f(g.rpe_t_m, 1e3, 3),
            f(g.rpe_t_median_m, 1e3, 3),
            f(g.rpe_t_max_m, 1e3, 3),
            f(g.rpe_r_deg, 1.0, 3),
            f(g.rpe_r_median_deg, 1.0, 3),
            f(g.rpe_r_max_deg, 1.0, 3),
            g.windows,
            f(g.window_rpe_t_m, 1e3, 2),
            f(g.window_rpe_t_rmse_m, 1e3, 2),
            f(g.window_rpe_r_deg, 1.0, 3),
            f(g.rigid_fraction, 1.0, 3),
            f(g.rigid_fraction_min, 1.0, 3)
        );
    }
}

/// Prints the per-pair table, the pooled figures and, with several logs, each log's.
pub(super) fn print(report: &PoseEvalReport) {
    let several = report.logs.len() > 1;
    println!(
        "{}{:>5}  {:>17}  {:>17}  {:>9}  {:>8}  {:>7}  {:>6}  {:>5}  refined",
        if several { "log  " } else { "" },
        "pair",
        "stamp t (s)",
        "stamp t+1 (s)",
        "RPE(t) mm",
        "RPE(r) °",
        "true mm",
        "true °",
        "rigid"
    );
    for p in &report.pairs {
        println!(
            "{}{:>5}  {:>17}  {:>17}  {:>9.3}  {:>8.3}  {:>7.2}  {:>6.3}  {:>5.3}  {}",
            if several {
                format!("{:>3}  ", p.log)
            } else {
                String::new()
            },
            p.pair,
            seconds(p.stamp_ns),
            seconds(p.stamp_next_ns),
            p.rpe_t_m * 1e3,
            p.rpe_r_deg,
            p.true_t_m * 1e3,
            p.true_r_deg,
            p.rigid_fraction,
            if p.refined { "yes" } else { "no" }
        );
    }
    println!();
    let groups: Vec<(String, &PoseGroupReport)> =
        report.groups.iter().map(|g| (g.group.clone(), g)).collect();
    print_groups("group", &groups, report.rpe_window_s);
    if several {
        println!();
        let logs: Vec<(String, &PoseGroupReport)> = report
            .logs
            .iter()
            .enumerate()
            .map(|(i, l)| (format!("{i}: {}", l.output), &l.all))
            .collect();
        print_groups("log", &logs, report.rpe_window_s);
    }
    for l in &report.logs {
        if l.missing_pairs > 0 {
            eprintln!(
                "rigidflow: {} ground-truth pairs of {} are missing from {}",
                l.missing_pairs, l.gt, l.output
            );
        }
        if let Some(first) = l.skipped.first() {
            eprintln!(
                "rigidflow: {} pairs of {} skipped, without true poses in {}; first: {first}",
                l.skipped.len(),
                l.output,
                l.gt
            );
        }
    }
}

/// The per-pair figures as `stats/eval/*` time series on the pair timeline.
pub(super) fn log_to_rerun(
    rec: crate::viz::Recorder,
    report: &PoseEvalReport,
) -> anyhow::Result<()> {
    for p in &report.pairs {
        rec.set_time(p.pair as u64, p.stamp_ns);
        for (name, value) in [
            ("eval/rpe_t_m", p.rpe_t_m),
            ("eval/rpe_r_deg", p.rpe_r_deg),
            ("eval/true_t_m", p.true_t_m),
            ("eval/true_r_deg", p.true_r_deg),
            ("eval/rigid_fraction", p.rigid_fraction),
        ] {
            if value.is_finite() {
                rec.log_scalar(name, value)
                    .with_context(|| format!("recording {name}"))?;
            }
        }
    }
    rec.finish()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(parent: &str, child: &str) -> StampedTransform {
        StampedTransform {
            stamp_ns: 0,
            parent: parent.into(),
            child: child.into(),
            parent_from_child: Se3::identity(),
        }
    }

    #[test]
    fn the_camera_chain_is_the_stream_frame_or_the_only_one() {
        // Proves the choice of /tf chain: the colour frame's, else the only chain, else
        // the only camera-like child; ambiguity is an error naming the chains.
        let p = Path::new("gt.mcap");
        let one = [tf("world", "cam")];
        let chain = |t: &[StampedTransform], id| camera_chain(t, id, p).map_err(|e| e.to_string());
        assert_eq!(chain(&one, None), Ok(("world".into(), "cam".into())));
        assert_eq!(
            chain(&one, Some("other")),
            Ok(("world".into(), "cam".into()))
        );
        let two = [
            tf("world", "base_link"),
            tf("world", "camera_color_optical_frame"),
        ];
        assert_eq!(
            chain(&two, Some("base_link")),
            Ok(("world".into(), "base_link".into()))
        );
        assert_eq!(
            chain(&two, None),
            Ok(("world".into(), "camera_color_optical_frame".into()))
        );
        let three = [tf("world", "a"), tf("world", "b")];
        let err = chain(&three, Some("c")).unwrap_err();
        assert!(
            err.contains("world → a, world → b") && err.contains("frame c"),
            "{err}"
        );
        let parents = [tf("world", "cam"), tf("map", "cam")];
        assert!(chain(&parents, Some("cam"))
            .unwrap_err()
            .contains("several parents"));
    }

    #[test]
    fn medians_and_stamps() {
        // Proves the small helpers: the median of an even count is the middle mean;
        // stamps print exactly in seconds with microseconds.
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        assert_eq!(seconds(1_305_031_229_528_748_000), "1305031229.528748");
        assert_eq!(seconds(5_000), "0.000005");
    }
}
