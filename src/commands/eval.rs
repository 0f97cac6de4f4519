//! `rigidflow eval OUT.mcap... --gt GT.mcap...`: the paper's metrics (section 6.1, tables
//! 1-3) per pair and grouped by the non-rigid buckets (< 10 %, 10-40 %, > 40 %), pooled
//! over every log given (a test split of several sequences) and per log: optical-flow
//! EPE, ego-motion flow (EF) EPE, projected scene flow (PSF) EPE, RPE(t) in metres and
//! RPE(r) in degrees, rigidity mean IoU, and failures (pairs without a refined pose).
//!
//! It reads what `process` wrote (`/rigidflow/*`) and the ground truth (`/gt/*` and the
//! RGB-D stream's depth and intrinsics), matched by frame t's stamp. The ground-truth
//! motion fields are computed from the true depth and the true C1 (equations 4-5).
//!
//! A ground-truth log without `/gt/*` but with camera poses on `/tf` (a real recording,
//! e.g. TUM RGB-D) is scored on the camera motion alone: see [`poses`].

use anyhow::Context;
use serde::Serialize;

use super::Outcome;
use crate::cli::EvalArgs;
use crate::eval::{end_point_error, relative_pose_error, rigidity_score};
use crate::frame::{FlowField, Mask, RgbdFrame};
use crate::log::auxiliary::{AuxMessage, AuxReader};
use crate::log::rgbd::RgbdReader;
use crate::log::scan::scan;
use crate::log::{topics, LogReader};
use crate::motion;
use crate::outputs::read::{has_estimate, has_topic, OutputMessages};

pub mod poses;

/// The metrics of one pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairReport {
    /// Index of the pair's log in [`EvalReport::logs`] (the order of the outputs).
    pub log: usize,
    /// Pair index (0-based, in the ground truth's frame order).
    pub pair: usize,
    /// Frame t's stamp.
    pub stamp_ns: u64,
    /// Non-rigid fraction of frame t's pixels in the ground truth.
    pub non_rigid: f64,
    /// The paper's bucket of `non_rigid`.
    pub bucket: &'static str,
    /// False when the output has no refined pose for the pair (a failure); true for the
    /// network's own, unrefined pose (`process --pose rtn`), which is that method's estimate.
    pub refined: bool,
    /// Optical-flow EPE, pixels.
    pub flow_epe_px: Option<f64>,
    /// Ego-motion flow EPE, pixels (table 1 EF).
    pub ef_epe_px: Option<f64>,
    /// Projected scene flow EPE, pixels (table 1 PSF).
    pub psf_epe_px: Option<f64>,
    /// RPE translation, metres (table 2).
    pub rpe_t_m: f64,
    /// RPE rotation, degrees (table 2).
    pub rpe_r_deg: f64,
    /// Mean IoU of rigid and non-rigid (table 3).
    pub rigidity_mean_iou: Option<f64>,
}

/// Means over a group of pairs.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GroupReport {
    /// Group name.
    pub group: String,
    /// Pairs in the group.
    pub pairs: usize,
    /// Pairs without a refined pose (or missing from the output).
    pub failures: usize,
    /// Mean non-rigid fraction.
    pub non_rigid: Option<f64>,
    /// Mean optical-flow EPE.
    pub flow_epe_px: Option<f64>,
    /// Mean EF EPE.
    pub ef_epe_px: Option<f64>,
    /// Mean PSF EPE.
    pub psf_epe_px: Option<f64>,
    /// Mean RPE(t), metres.
    pub rpe_t_m: Option<f64>,
    /// Worst RPE(t), metres.
    pub rpe_t_max_m: Option<f64>,
    /// Mean RPE(r), degrees.
    pub rpe_r_deg: Option<f64>,
    /// Mean rigidity IoU.
    pub rigidity_mean_iou: Option<f64>,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// Per pair, log by log.
    pub pairs: Vec<PairReport>,
    /// Grouped by bucket, then all: the pairs of every log pooled.
    pub groups: Vec<GroupReport>,
    /// Per log: its files and the means over its own pairs.
    pub logs: Vec<LogReport>,
    /// Ground-truth pairs that the outputs do not have, over every log.
    pub missing_pairs: usize,
}

/// One output log and its ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct LogReport {
    /// The output log.
    pub output: String,
    /// Its ground-truth log.
    pub gt: String,
    /// The means over its pairs (group "all" of this log alone).
    pub all: GroupReport,
    /// Ground-truth pairs this output does not have.
    pub missing_pairs: usize,
}

/// The pairs of one log, scored.
struct LogPairs {
    pairs: Vec<PairReport>,
    missing: usize,
    missing_buckets: [usize; BUCKETS.len()],
}

const BUCKETS: [&str; 3] = ["NR < 10%", "NR 10-40%", "NR > 40%"];

fn bucket(non_rigid: f64) -> &'static str {
    if non_rigid < 0.10 {
        BUCKETS[0]
    } else if non_rigid <= 0.40 {
        BUCKETS[1]
    } else {
        BUCKETS[2]
    }
}

fn mean(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let vals: Vec<f64> = v.flatten().filter(|x| x.is_finite()).collect();
    (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
}

fn group(name: &str, pairs: &[&PairReport], missing: usize) -> GroupReport {
    GroupReport {
        group: name.to_string(),
        pairs: pairs.len() + missing,
        failures: pairs.iter().filter(|p| !p.refined).count() + missing,
        non_rigid: mean(pairs.iter().map(|p| Some(p.non_rigid))),
        flow_epe_px: mean(pairs.iter().map(|p| p.flow_epe_px)),
        ef_epe_px: mean(pairs.iter().map(|p| p.ef_epe_px)),
        psf_epe_px: mean(pairs.iter().map(|p| p.psf_epe_px)),
        rpe_t_m: mean(pairs.iter().map(|p| Some(p.rpe_t_m))),
        rpe_t_max_m: pairs
            .iter()
            .map(|p| p.rpe_t_m)
            .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b)))),
        rpe_r_deg: mean(pairs.iter().map(|p| Some(p.rpe_r_deg))),
        rigidity_mean_iou: mean(pairs.iter().map(|p| p.rigidity_mean_iou)),
    }
}

fn flow(m: Option<AuxMessage>, what: &str) -> anyhow::Result<FlowField> {
    match m {
        Some(AuxMessage::Flow(f)) => Ok(f),
        _ => anyhow::bail!("{what} is missing or not a 32FC2 image"),
    }
}

fn mask(m: Option<AuxMessage>, what: &str) -> anyhow::Result<Mask> {
    match m {
        Some(AuxMessage::Mask(f)) => Ok(f),
        _ => anyhow::bail!("{what} is missing or not a mono8 image"),
    }
}

fn pose(m: Option<AuxMessage>, what: &str) -> anyhow::Result<crate::camera::Se3> {
    match m {
        Some(AuxMessage::Transform(t)) => Ok(t),
        _ => anyhow::bail!("{what} is missing or not a TransformStamped"),
    }
}

/// What `eval` computed, by the kind of ground truth.
#[derive(Clone, Debug)]
pub enum Report {
    /// Synth ground truth (`/gt/*`): the paper's metrics.
    Synth(EvalReport),
    /// Camera poses only (`/tf`): the camera motion's RPE and the rigid fractions.
    Poses(poses::PoseEvalReport),
}

/// The kind of ground truth a log holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum GtKind {
    /// `/gt/optical_flow`, `/gt/rigidity` and `/gt/camera_motion`.
    Synth,
    /// Camera poses on `/tf` only.
    Poses,
}

impl GtKind {
    fn describe(self) -> &'static str {
        match self {
            GtKind::Synth => "synth ground truth (/gt/*)",
            GtKind::Poses => "only camera poses (/tf)",
        }
    }
}

/// One log scored, by the kind of its ground truth.
enum Scored {
    Synth(LogPairs),
    Poses(poses::PoseLogPairs),
}

/// Computes the report: each output against its ground truth, then the groups over all.
/// Every ground truth must be of one kind.
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<Report> {
    args.check().map_err(anyhow::Error::msg)?;
    let window_ns = (args.rpe_window_s * 1e9).round() as u64;
    let (mut synth, mut posed) = (Vec::new(), Vec::new());
    let mut first: Option<(GtKind, &std::path::Path)> = None;
    if !args.no_provenance_check {
        for (output, gt) in args.outputs.iter().zip(&args.gt) {
            check_provenance(output, gt)?;
        }
    }
    let files = args.outputs.iter().zip(&args.gt);
    for (log, (output, gt)) in files.enumerate() {
        let scored = evaluate_log(log, output, gt, &args.stream, window_ns, first)
            .with_context(|| format!("scoring {} against {}", output.display(), gt.display()))?;
        match scored {
            Scored::Synth(p) => {
                first.get_or_insert((GtKind::Synth, gt));
                synth.push((output.as_path(), gt.as_path(), p));
            }
            Scored::Poses(p) => {
                first.get_or_insert((GtKind::Poses, gt));
                posed.push((output.as_path(), gt.as_path(), p));
            }
        }
    }
    Ok(if posed.is_empty() {
        Report::Synth(synth_report(synth))
    } else {
        Report::Poses(poses::report(posed, args.rpe_window_s))
    })
}

/// Refuses (exit 2) an output whose provenance record does not name `gt` as its input:
/// no record (not an output of `process`, e.g. the order of output and --gt swapped) or
/// another input's hash (a stale output, or the wrong ground truth).
fn check_provenance(output: &std::path::Path, gt: &std::path::Path) -> anyhow::Result<()> {
    use crate::outputs::provenance::{keys, sha256_file};
    let reader = LogReader::open(output)?;
    let override_hint = "--no-provenance-check scores it anyway";
    let Some(record) = crate::outputs::Provenance::read(&reader)? else {
        return Err(super::Refused(format!(
            "{} has no rigidflow provenance record: it was not written by `rigidflow process` \
             (are the output and --gt {} in the wrong order?) or by a rigidflow that wrote none \
             records; {override_hint}",
            output.display(),
            gt.display()
        ))
        .into());
    };
    let (gt_sha256, _) = sha256_file(gt)?;
    let made_from = record.get(keys::INPUT_SHA256).unwrap_or("");
    if made_from != gt_sha256 {
        return Err(super::Refused(format!(
            "{} was made from {} (sha256 {}), not from the ground-truth log {} (sha256 {}); \
             score it against its own input, or {override_hint}",
            output.display(),
            record.get(keys::INPUT).unwrap_or("an unnamed input"),
            if made_from.is_empty() {
                "unknown"
            } else {
                made_from
            },
            gt.display(),
            gt_sha256
        ))
        .into());
    }
    Ok(())
}

/// The synth report over the scored logs, `(output, gt, pairs)` in order.
fn synth_report(scored_logs: Vec<(&std::path::Path, &std::path::Path, LogPairs)>) -> EvalReport {
    let (mut pairs, mut logs, mut missing_buckets) = (Vec::new(), Vec::new(), [0; 3]);
    for (output, gt, scored) in scored_logs {
        for (all, here) in missing_buckets.iter_mut().zip(scored.missing_buckets) {
            *all += here;
        }
        logs.push(LogReport {
            output: output.display().to_string(),
            gt: gt.display().to_string(),
            all: group(
                "all",
                &scored.pairs.iter().collect::<Vec<_>>(),
                scored.missing,
            ),
            missing_pairs: scored.missing,
        });
        pairs.extend(scored.pairs);
    }
    let missing = logs.iter().map(|l| l.missing_pairs).sum();
    let mut groups = Vec::new();
    for (i, b) in BUCKETS.iter().enumerate() {
        let members: Vec<&PairReport> = pairs.iter().filter(|p| p.bucket == *b).collect();
        if !members.is_empty() || missing_buckets[i] > 0 {
            groups.push(group(b, &members, missing_buckets[i]));
        }
    }
    groups.push(group("all", &pairs.iter().collect::<Vec<_>>(), missing));
    EvalReport {
        pairs,
        groups,
        logs,
        missing_pairs: missing,
    }
}

/// Scores one output log against its ground truth, synth or poses (which must be the
/// kind of `first`'s, when given); its pairs carry `log`.
fn evaluate_log(
    log: usize,
    output: &std::path::Path,
    gt_path: &std::path::Path,
    stream: &crate::cli::StreamArgs,
    window_ns: u64,
    first: Option<(GtKind, &std::path::Path)>,
) -> anyhow::Result<Scored> {
    let gt_reader = LogReader::open(gt_path)?;
    let gt_scan = scan(&gt_reader, |_| {})?;
    if let Some(e) = gt_scan.damage {
        return Err(e).context("the ground-truth log is damaged");
    }
    let lacking = [
        topics::GT_OPTICAL_FLOW,
        topics::GT_RIGIDITY,
        topics::GT_CAMERA_MOTION,
    ]
    .into_iter()
    .find(|t| !gt_scan.topics.iter().any(|x| x.topic == *t));
    let kind = match lacking {
        None => GtKind::Synth,
        Some(_) if !gt_scan.transforms.is_empty() => GtKind::Poses,
        Some(t) => anyhow::bail!(
            "{}: no ground truth on {t}; logs made by `rigidflow synth` have it; nor camera \
             poses on /tf to score the camera motion against, which `rigidflow import` writes \
             from a data set's trajectory (e.g. TUM's groundtruth.txt)",
            gt_path.display()
        ),
    };
    if let Some((first_kind, first_gt)) = first {
        anyhow::ensure!(
            kind == first_kind,
            "{} has {} but {} has {}: evaluate the two kinds in separate runs",
            gt_path.display(),
            kind.describe(),
            first_gt.display(),
            first_kind.describe()
        );
    }
    match kind {
        GtKind::Synth => evaluate_synth_log(log, output, gt_path, &gt_reader, &gt_scan, stream)
            .map(Scored::Synth),
        GtKind::Poses => poses::evaluate_log(log, output, gt_path, &gt_scan, stream, window_ns)
            .map(Scored::Poses),
    }
}

/// Scores one output log against synth ground truth; its pairs carry `log`.
fn evaluate_synth_log(
    log: usize,
    output: &std::path::Path,
    gt_path: &std::path::Path,
    gt_reader: &LogReader,
    gt_scan: &crate::log::scan::LogScan,
    stream: &crate::cli::StreamArgs,
) -> anyhow::Result<LogPairs> {
    let streams = gt_scan.rgbd_streams(gt_path, &stream.options(None))?;
    let mut gt = AuxReader::new(
        gt_reader,
        &[
            topics::GT_OPTICAL_FLOW,
            topics::GT_RIGIDITY,
            topics::GT_CAMERA_MOTION,
        ],
    )?;
    let out_reader = LogReader::open(output)?;
    let has = |topic: &str| has_topic(&out_reader, topic);
    let (has_flow, has_ef, has_psf) = (
        has(topics::OPTICAL_FLOW),
        has(topics::EGO_FLOW),
        has(topics::PROJECTED_SCENE_FLOW),
    );
    if !has_flow {
        eprintln!(
            "rigidflow: {} has no {} (not among its --outputs): the flow and PSF EPE are not scored; `process --outputs default,optical_flow` writes it",
            output.display(),
            topics::OPTICAL_FLOW
        );
    }
    let out_topics = [
        topics::OPTICAL_FLOW,
        topics::EGO_FLOW,
        topics::PROJECTED_SCENE_FLOW,
        topics::RIGIDITY,
        topics::CAMERA_MOTION,
        topics::STATS,
    ];
    let mut out = OutputMessages::new(&out_reader, &out_topics)?;
    let mut pairs = Vec::new();
    let mut missing = 0usize;
    let mut missing_buckets = [0usize; 3];
    let mut prev: Option<RgbdFrame> = None;
    for frame in RgbdReader::new(gt_reader, &streams)? {
        let frame = frame?;
        if let Some(f0) = prev.take() {
            let s = f0.stamp_ns;
            let gt_flow = flow(gt.take(topics::GT_OPTICAL_FLOW, s)?, "/gt/optical_flow")?;
            let gt_rigid = mask(gt.take(topics::GT_RIGIDITY, s)?, "/gt/rigidity")?;
            let gt_c1 = pose(gt.take(topics::GT_CAMERA_MOTION, s)?, "/gt/camera_motion")?;
            let non_rigid = gt_rigid.data.iter().filter(|&&v| v < 128).count() as f64
                / gt_rigid.len().max(1) as f64;
            let Some(est_c1) = out.take(topics::CAMERA_MOTION, s)? else {
                missing += 1;
                missing_buckets[BUCKETS
                    .iter()
                    .position(|b| *b == bucket(non_rigid))
                    .unwrap_or(0)] += 1;
                prev = Some(frame);
                continue;
            };
            let est_c1 = pose(Some(est_c1), "/rigidflow/camera_motion")?;
            let ctx = |t: &str| format!("{t} at stamp {s}");
            let est_flow = has_flow
                .then(|| {
                    flow(
                        out.take(topics::OPTICAL_FLOW, s)?,
                        &ctx(topics::OPTICAL_FLOW),
                    )
                })
                .transpose()?;
            // Without the raw fields, eq. 4 and 5 from the output's camera motion and the
            // log's depth: what `process` computes (the same function of the same inputs).
            let est_ef = if has_ef {
                flow(out.take(topics::EGO_FLOW, s)?, &ctx(topics::EGO_FLOW))?
            } else {
                motion::ego_motion_flow(&f0.intrinsics, &f0.depth_m, &est_c1)?
            };
            let est_psf = if has_psf {
                Some(flow(
                    out.take(topics::PROJECTED_SCENE_FLOW, s)?,
                    &ctx(topics::PROJECTED_SCENE_FLOW),
                )?)
            } else {
                est_flow
                    .as_ref()
                    .map(|f| motion::projected_scene_flow(f, &est_ef))
                    .transpose()?
            };
            let est_rigid = mask(out.take(topics::RIGIDITY, s)?, &ctx(topics::RIGIDITY))?;
            // The network's own pose (`--pose rtn`) is unrefined by design, not a failure.
            let refined = match out.take(topics::STATS, s)? {
                Some(AuxMessage::Stats {
                    refined,
                    pose_source,
                    ..
                }) => has_estimate(refined, &pose_source),
                _ => false,
            };
            let gt_ef = motion::ego_motion_flow(&f0.intrinsics, &f0.depth_m, &gt_c1)?;
            let gt_psf = motion::projected_scene_flow(&gt_flow, &gt_ef)?;
            let rpe = relative_pose_error(&est_c1, &gt_c1);
            pairs.push(PairReport {
                log,
                pair: pairs.len() + missing,
                stamp_ns: s,
                non_rigid,
                bucket: bucket(non_rigid),
                refined,
                flow_epe_px: match &est_flow {
                    Some(f) => end_point_error(f, &gt_flow, None)?.mean_px,
                    None => None,
                },
                ef_epe_px: end_point_error(&est_ef, &gt_ef, None)?.mean_px,
                psf_epe_px: match &est_psf {
                    Some(f) => end_point_error(f, &gt_psf, None)?.mean_px,
                    None => None,
                },
                rpe_t_m: rpe.translation_m,
                rpe_r_deg: rpe.rotation_deg,
                rigidity_mean_iou: rigidity_score(&est_rigid, &gt_rigid, None)?.mean_iou,
            });
            gt.forget_before(s);
            out.forget_before(s);
        }
        prev = Some(frame);
    }
    Ok(LogPairs {
        pairs,
        missing,
        missing_buckets,
    })
}

fn f(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

fn e(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.3e}"))
}

/// The grouped means, one row per `(name, group)`, names right-aligned in a column as
/// wide as the longest.
fn print_groups(title: &str, rows: &[(String, &GroupReport)]) {
    let w = rows
        .iter()
        .map(|(name, _)| name.chars().count())
        .chain([title.len(), 10])
        .max()
        .unwrap_or(10);
    println!(
        "{:>w$}  {:>5}  {:>8}  {:>7}  {:>8}  {:>8}  {:>8}  {:>10}  {:>10}  {:>9}  {:>7}",
        title,
        "pairs",
        "failures",
        "NR %",
        "flow EPE",
        "EF EPE",
        "PSF EPE",
        "RPE(t) m",
        "max RPE(t)",
        "RPE(r) °",
        "IoU"
    );
    for (name, g) in rows {
        println!(
            "{:>w$}  {:>5}  {:>8}  {:>7}  {:>8}  {:>8}  {:>8}  {:>10}  {:>10}  {:>9}  {:>7}",
            name,
            g.pairs,
            g.failures,
            f(g.non_rigid.map(|x| x * 100.0), 2),
            f(g.flow_epe_px, 4),
            f(g.ef_epe_px, 4),
            f(g.psf_epe_px, 4),
            e(g.rpe_t_m),
            e(g.rpe_t_max_m),
            e(g.rpe_r_deg),
            f(g.rigidity_mean_iou, 3)
        );
    }
}

/// The per-pair metrics as `stats/eval/*` time series on the pair timeline.
fn log_to_rerun(rec: crate::viz::Recorder, report: &EvalReport) -> anyhow::Result<()> {
    for p in &report.pairs {
        rec.set_time(p.pair as u64, p.stamp_ns);
        let values = [
            ("eval/flow_epe_px", p.flow_epe_px),
            ("eval/ego_flow_epe_px", p.ef_epe_px),
            ("eval/projected_scene_flow_epe_px", p.psf_epe_px),
            ("eval/rpe_t_m", Some(p.rpe_t_m)),
            ("eval/rpe_r_deg", Some(p.rpe_r_deg)),
            ("eval/rigidity_mean_iou", p.rigidity_mean_iou),
            ("eval/non_rigid", Some(p.non_rigid)),
        ];
        for (name, value) in values {
            if let Some(v) = value.filter(|v| v.is_finite()) {
                rec.log_scalar(name, v)?;
            }
        }
    }
    rec.finish()?;
    Ok(())
}

/// Runs `eval`: scores, records (one log only), prints tables or JSON.
pub fn run(args: &EvalArgs) -> anyhow::Result<Outcome> {
    let report = match evaluate(args)? {
        Report::Synth(report) => report,
        Report::Poses(report) => {
            if let Some(rec) = crate::viz::Recorder::open(&args.viz.options(), "rigidflow")? {
                poses::log_to_rerun(rec, &report)?;
            }
            if args.json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                poses::print(&report);
            }
            return Ok(Outcome::Complete);
        }
    };
    if let Some(rec) = crate::viz::Recorder::open(&args.viz.options(), "rigidflow")? {
        log_to_rerun(rec, &report)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(Outcome::Complete);
    }
    let several = report.logs.len() > 1;
    let log_column = |log: usize| {
        if several {
            format!("{log:>3}  ")
        } else {
            String::new()
        }
    };
    println!(
        "{}{:>5}  {:>7}  {:>9}  {:>8}  {:>8}  {:>8}  {:>10}  {:>9}  {:>7}  refined",
        if several { "log  " } else { "" },
        "pair",
        "NR %",
        "bucket",
        "flow",
        "EF",
        "PSF",
        "RPE(t) m",
        "RPE(r) °",
        "IoU"
    );
    for p in &report.pairs {
        println!(
            "{}{:>5}  {:>7.2}  {:>9}  {:>8}  {:>8}  {:>8}  {:>10.3e}  {:>9.3e}  {:>7}  {}",
            log_column(p.log),
            p.pair,
            p.non_rigid * 100.0,
            p.bucket,
            f(p.flow_epe_px, 4),
            f(p.ef_epe_px, 4),
            f(p.psf_epe_px, 4),
            p.rpe_t_m,
            p.rpe_r_deg,
            f(p.rigidity_mean_iou, 3),
            if p.refined { "yes" } else { "no" }
        );
    }
    println!();
    let groups: Vec<(String, &GroupReport)> =
        report.groups.iter().map(|g| (g.group.clone(), g)).collect();
    print_groups("group", &groups);
    if several {
        println!();
        let logs: Vec<(String, &GroupReport)> = report
            .logs
            .iter()
            .enumerate()
            .map(|(i, l)| (format!("{i}: {}", l.output), &l.all))
            .collect();
        print_groups("log", &logs);
    }
    for l in report.logs.iter().filter(|l| l.missing_pairs > 0) {
        eprintln!(
            "rigidflow: {} ground-truth pairs of {} are missing from {}",
            l.missing_pairs, l.gt, l.output
        );
    }
    Ok(Outcome::Complete)
}
