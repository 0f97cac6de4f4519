//! Every command-line definition of `rigidflow`, in one place (clap derive).

use std::path::PathBuf;

use clap::{Args, CommandFactory, Parser, Subcommand};

use crate::camera::Intrinsics;
use crate::import::DepthEncoding;
use crate::log::{OutputCompression, RgbdOptions};
use crate::refine::pair::PoseMethod;
use crate::viz::{VizOptions, DEFAULT_CONNECT_URL};

/// Per-pixel rigidity, camera motion and 3D scene flow from RGB-D logs.
///
/// rigidflow reads RGB-D recordings (ROS 2 MCAP: sensor_msgs Image/CompressedImage,
/// CameraInfo, tf) and estimates, for every consecutive frame pair, the optical flow,
/// which pixels are static, the camera's own motion, the ego-motion flow, the projected
/// scene flow and the 3D scene flow (Lv et al., ECCV 2018).
///
/// Run without a command to run the main job on the built-in sample.
///
/// Exit codes: 0 ok, 1 error, 2 bad arguments, 3 finished with data loss (a damaged
/// input read up to the damage, an interrupted run, a stage that failed or died).
#[derive(Debug, Parser)]
#[command(
    name = "rigidflow",
    version,
    about,
    long_about,
    propagate_version = true
)]
pub struct Cli {
    /// What to do; without one, the built-in sample is processed.
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Largest record, decompressed chunk or decoded image a log may make rigidflow
    /// allocate, MiB: a damaged or hostile file that declares more is refused with an
    /// error naming it, instead of exhausting memory.
    #[arg(long, global = true, value_name = "MIB", default_value_t = 1024,
          value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    pub max_message_mb: u64,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe a log: topics, schemas, counts, image encodings, rates, and the RGB-D
    /// stream(s) found and how they pair.
    Inspect(InspectArgs),
    /// Convert a data-set folder (TUM RGB-D, Sintel, Redwood/Open3D) into an RGB-D MCAP log.
    Import(ImportArgs),
    /// Estimate rigidity, camera motion, ego-motion flow, projected scene flow and 3D
    /// scene flow for every consecutive frame pair of an RGB-D log.
    ///
    /// SIGINT/SIGTERM stop reading and close the output with the pairs finished so far
    /// within 2 s (exit 3); a second signal exits at once (exit 1, only OUT.partial left).
    Process(ProcessArgs),
    /// Run the stages live: a recorded log replayed at its own rate (--from IN.mcap
    /// --realtime) or frames published by another process (--listen); bounded latency,
    /// dropped frames counted, results published for other processes and optionally
    /// recorded.
    Live(LiveArgs),
    /// Run one stage of the graph (flow, rigidity or pose) as its own process against
    /// the shared-memory services of a run (see `process --processes`).
    Stage(StageArgs),
    /// Dense optical flow between two images (DIS with variational refinement), as
    /// Middlebury .flo, with an optional colour-coded PNG and a timing mode.
    Flow(FlowArgs),
    /// Train the Rigidity-Transform Network on synthetic pairs generated in memory.
    Train(TrainArgs),
    /// Fine-tune the RTN on your own camera's unlabelled logs, with targets from the
    /// geometry (what the camera motion explains is static, what it clearly does not is
    /// moving), mixed with the synthetic training pairs.
    Adapt(AdaptArgs),
    /// Score a processed log against ground truth: the paper's metrics (tables 1-3) on a
    /// synth log, or the camera motion's RPE on a recording with true poses on /tf.
    Eval(EvalArgs),
    /// Render a synthetic dynamic RGB-D sequence with exact ground truth (flow, rigidity,
    /// occlusion, camera motion), REFRESH-like, into a log; or a training set of pairs.
    Synth(SynthArgs),
    /// Turn a rigidflow output log (and its input) into a Rerun recording.
    View(ViewArgs),
    /// Time the whole tool as a user runs it: `process` on synth logs at several sizes
    /// and thread counts, and `live` at 15 and 30 fps with 1 and 2 pairs in flight;
    /// prints Markdown tables of the
    /// medians (pairs/s, CPU a pair, each stage's busy time, live latency), optionally
    /// against another binary.
    Bench(BenchArgs),
}

/// Why a command line does not parse (clap's error: its message and exit code).
pub type ParseError = clap::Error;

impl Cli {
    /// The process's command line; on bad arguments, clap's usage error and exit 2.
    pub fn from_env() -> Self {
        <Self as Parser>::parse()
    }

    /// Parses `args` (the program's name first).
    pub fn parse_args<I, T>(args: I) -> Result<Self, ParseError>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        <Self as Parser>::try_parse_from(args)
    }

    /// Ends the process as clap ends it on a bad combination of arguments: `why` with
    /// the usage, exit 2.
    pub fn refuse(why: impl std::fmt::Display) -> ! {
        Self::command()
            .error(clap::error::ErrorKind::ArgumentConflict, why)
            .exit()
    }
}

/// Command-line flags of the Rerun output, shared by `process`, `live`, `synth`, `eval` and
/// `view` (flattened into their argument structs). At most one sink.
#[derive(clap::Args, Clone, Debug)]
pub struct VizArgs {
    /// Write a Rerun recording (.rrd). It is written as OUT.rrd.partial and renamed when
    /// complete, so a file at OUT.rrd is never half-written.
    #[arg(long, value_name = "OUT.rrd", conflicts_with_all = ["connect", "spawn"])]
    pub rrd: Option<PathBuf>,
    /// Stream to a running Rerun viewer over gRPC (default: rerun+http://127.0.0.1:9876/proxy,
    /// a viewer started with `rerun` on this machine). Give another with --connect=URL.
    #[arg(
        long,
        value_name = "URL",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = DEFAULT_CONNECT_URL,
        conflicts_with = "spawn"
    )]
    pub connect: Option<String>,
    /// Start a Rerun viewer (the `rerun` executable on PATH, version 0.36.3) and stream to it.
    #[arg(long)]
    pub spawn: bool,
    /// Log images at 1/N of their size (each side), to make recordings smaller.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..=64))]
    pub viz_scale: u32,
    /// Log the colour image and the flow pictures as JPEG of this quality (1-100) instead of
    /// raw RGB (depth and rigidity stay lossless).
    #[arg(long, value_name = "QUALITY", value_parser = clap::value_parser!(u8).range(1..=100))]
    pub viz_jpeg: Option<u8>,
    /// Back-project every N-th pixel (each side) into `world/points`; `world/scene_flow`
    /// uses every 2N-th.
    #[arg(long, value_name = "N", default_value_t = 4,
          value_parser = clap::value_parser!(u32).range(1..=64))]
    pub viz_points_stride: u32,
}

impl Default for VizArgs {
    fn default() -> Self {
        Self {
            rrd: None,
            connect: None,
            spawn: false,
            viz_scale: 1,
            viz_jpeg: None,
            viz_points_stride: 4,
        }
    }
}

impl VizArgs {
    /// True when one of --rrd, --connect, --spawn was given.
    pub fn wants_recording(&self) -> bool {
        self.options().wants_recording()
    }

    /// The recording these flags ask for.
    pub fn options(&self) -> VizOptions {
        VizOptions {
            rrd: self.rrd.clone(),
            connect: self.connect.clone(),
            spawn: self.spawn,
            scale: self.viz_scale,
            jpeg_quality: self.viz_jpeg,
            points_stride: self.viz_points_stride,
        }
    }
}

/// `rigidflow view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// A rigidflow output log (written by `process`).
    #[arg(value_name = "OUT.mcap")]
    pub output: PathBuf,
    /// The input log OUT.mcap was made from: adds colour, depth, the camera frustum, the
    /// point cloud and the scene-flow arrows.
    #[arg(long, value_name = "IN.mcap")]
    pub input: Option<PathBuf>,
    /// Stream selection in the input log (as `process` was given).
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Where the recording goes (default: OUT.rrd beside OUT.mcap) and how it is logged.
    #[command(flatten)]
    pub viz: VizArgs,
}

/// How to find the RGB-D stream in a log.
#[derive(Debug, Args, Clone)]
pub struct StreamArgs {
    /// Colour topic (default: found by schema and name; RealSense names first).
    #[arg(long, value_name = "TOPIC")]
    pub color_topic: Option<String>,
    /// Depth topic, registered to colour (default: found by schema and name).
    #[arg(long, value_name = "TOPIC")]
    pub depth_topic: Option<String>,
    /// CameraInfo topic (default: the RealSense one, else the one nearest the colour topic).
    #[arg(long, value_name = "TOPIC")]
    pub camera_info_topic: Option<String>,
    /// Largest colour-depth stamp difference of a pair, milliseconds (as TUM's associate.py).
    #[arg(long, value_name = "MS", default_value_t = 20.0)]
    pub max_dt_ms: f64,
}

impl StreamArgs {
    /// The stream selection as arguments (explicit topics and the pairing window).
    pub fn to_cli_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        for (flag, v) in [
            ("--color-topic", &self.color_topic),
            ("--depth-topic", &self.depth_topic),
            ("--camera-info-topic", &self.camera_info_topic),
        ] {
            if let Some(v) = v {
                a.extend([flag.to_string(), v.clone()]);
            }
        }
        a.extend(["--max-dt-ms".into(), self.max_dt_ms.to_string()]);
        a
    }

    /// The reader options these flags ask for.
    pub fn options(&self, intrinsics: Option<Intrinsics>) -> RgbdOptions {
        RgbdOptions {
            color_topic: self.color_topic.clone(),
            depth_topic: self.depth_topic.clone(),
            camera_info_topic: self.camera_info_topic.clone(),
            max_dt_ns: (self.max_dt_ms.max(0.0) * 1e6).round() as u64,
            intrinsics,
        }
    }
}

/// Pinhole intrinsics given on the command line (all four or none).
#[derive(Debug, Args, Clone, Default)]
pub struct IntrinsicsArgs {
    /// Focal length x, pixels.
    #[arg(long, requires_all = ["fy", "cx", "cy"])]
    pub fx: Option<f64>,
    /// Focal length y, pixels.
    #[arg(long, requires_all = ["fx", "cx", "cy"])]
    pub fy: Option<f64>,
    /// Principal point x, pixels.
    #[arg(long, requires_all = ["fx", "fy", "cy"])]
    pub cx: Option<f64>,
    /// Principal point y, pixels.
    #[arg(long, requires_all = ["fx", "fy", "cx"])]
    pub cy: Option<f64>,
}

impl IntrinsicsArgs {
    /// The intrinsics override as arguments (none without one).
    pub fn to_cli_args(&self) -> Vec<String> {
        match self.get() {
            Some(k) => [
                ("--fx", k.fx),
                ("--fy", k.fy),
                ("--cx", k.cx),
                ("--cy", k.cy),
            ]
            .into_iter()
            .flat_map(|(f, v)| [f.to_string(), v.to_string()])
            .collect(),
            None => Vec::new(),
        }
    }

    /// The intrinsics, when given.
    pub fn get(&self) -> Option<Intrinsics> {
        Some(Intrinsics::new(self.fx?, self.fy?, self.cx?, self.cy?))
    }
}

/// `rigidflow inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The MCAP log.
    pub file: PathBuf,
    /// Stream selection.
    #[command(flatten)]
    pub stream: StreamArgs,
}

/// Data-set formats `import` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ImportFormat {
    /// TUM RGB-D: rgb.txt, depth.txt, depth PNG / 5000, optional groundtruth.txt.
    Tum,
    /// MPI Sintel: frame_XXXX.png, .dpt depth, optional .cam.
    Sintel,
    /// Redwood / Open3D: color/, depth/ (mm), camera_*.json, trajectory.log.
    Redwood,
}

/// `rigidflow import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The folder's format.
    #[arg(value_enum)]
    pub format: ImportFormat,
    /// The data-set folder.
    pub dir: PathBuf,
    /// Output MCAP log.
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: PathBuf,
    /// Intrinsics (TUM default: freiburg1 517.3 516.5 318.6 255.3; Sintel: from .cam;
    /// Redwood: from camera_*.json).
    #[command(flatten)]
    pub intrinsics: IntrinsicsArgs,
    /// Frame rate for formats without timestamps (Sintel, Redwood).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// How depth is written (default 16UC1 millimetres; Sintel 32FC1 metres).
    #[arg(long, value_enum)]
    pub depth_encoding: Option<DepthEncodingArg>,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
}

/// Chunk compression of an output log ([`OutputCompression`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CompressionArg {
    /// Uncompressed chunks (fastest to write and read).
    None,
    /// zstd chunks (smallest files).
    Zstd,
    /// lz4 chunks (fast, moderately small).
    Lz4,
}

impl From<CompressionArg> for OutputCompression {
    fn from(c: CompressionArg) -> Self {
        match c {
            CompressionArg::None => OutputCompression::None,
            CompressionArg::Zstd => OutputCompression::Zstd,
            CompressionArg::Lz4 => OutputCompression::Lz4,
        }
    }
}

/// How depth is written to the log ([`DepthEncoding`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthEncodingArg {
    /// `16UC1` millimetres (RealSense's encoding; rounds to 1 mm, up to 65.5 m).
    #[value(name = "16UC1")]
    U16Mm,
    /// `32FC1` metres (exact).
    #[value(name = "32FC1")]
    F32M,
}

impl From<DepthEncodingArg> for DepthEncoding {
    fn from(d: DepthEncodingArg) -> Self {
        match d {
            DepthEncodingArg::U16Mm => DepthEncoding::U16Mm,
            DepthEncodingArg::F32M => DepthEncoding::F32M,
        }
    }
}

/// The non-rigid buckets of `synth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PresetArg {
    /// < 10 % of pixels non-rigid on average.
    Low,
    /// 10-40 % non-rigid.
    Mid,
    /// > 40 % non-rigid.
    High,
}

/// The traits a list of [`RealismArg`] names.
pub fn realism_of(list: &[RealismArg]) -> crate::synth::Realism {
    let has = |t: RealismArg| list.iter().any(|r| *r == t || *r == RealismArg::All);
    crate::synth::Realism {
        near_structure: has(RealismArg::NearStructure),
        handheld_turns: has(RealismArg::HandheldTurns),
        sensor_colour: has(RealismArg::SensorColour),
    }
}

/// A trait of real recordings `synth --realism` can add.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RealismArg {
    /// Static furniture near the camera.
    NearStructure,
    /// Hand-held turns and sway.
    HandheldTurns,
    /// Exposure and white-balance drift, vignetting, noise.
    SensorColour,
    /// All of them.
    All,
}

/// `rigidflow synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// How much of the image moves independently (the paper's buckets).
    #[arg(long, value_enum, default_value_t = PresetArg::Mid)]
    pub preset: PresetArg,
    /// Seed of every random choice; the same seed gives a byte-identical log.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Frames to render (pairs are frames - 1).
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Output MCAP log (required unless --training-set is given).
    #[arg(
        short,
        long,
        value_name = "OUT.mcap",
        required_unless_present = "training_set"
    )]
    pub output: Option<std::path::PathBuf>,
    /// Image width, pixels.
    #[arg(long, default_value_t = 320)]
    pub width: usize,
    /// Image height, pixels.
    #[arg(long, default_value_t = 240)]
    pub height: usize,
    /// Intrinsics (default: 525/525 at 640×480, scaled to the size, principal point centred).
    #[command(flatten)]
    pub intrinsics: IntrinsicsArgs,
    /// Frame rate; motion is defined per second, so lower rates give larger motion per pair.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Simulate a Kinect/RealSense-like depth sensor (quantisation growing with depth²,
    /// holes at edges and grazing angles) instead of exact depth.
    #[arg(long)]
    pub depth_noise: bool,
    /// Fraction of pairs whose camera pose does not change (the paper trains with 0.2).
    #[arg(long, default_value_t = 0.0, value_name = "F")]
    pub static_camera_fraction: f64,
    /// Traits of real recordings to add, comma-separated: `near-structure` (static
    /// furniture 0.8-2.5 m in front of the camera), `handheld-turns` (up to about 4°
    /// and 5 cm a frame at 30 frames/s), `sensor-colour` (auto exposure and white
    /// balance drifting, vignetting, noise), or `all`. Combine with `--depth-noise` for
    /// a structured-light sensor's depth.
    #[arg(long, value_enum, value_name = "TRAIT,...", value_delimiter = ',')]
    pub realism: Vec<RealismArg>,
    /// How depth is written.
    #[arg(long, value_enum, default_value_t = DepthEncodingArg::F32M)]
    pub depth_encoding: DepthEncodingArg,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Also write a contact sheet of the first pair (colour, depth, rigidity, flow) as PNG.
    #[arg(long, value_name = "OUT.png")]
    pub preview: Option<std::path::PathBuf>,
    /// Instead of one sequence, write --count independent two-frame training examples as
    /// DIR/pair_NNNNNN.mcap, generated in parallel.
    #[arg(long, value_name = "DIR")]
    pub training_set: Option<std::path::PathBuf>,
    /// Number of training examples for --training-set.
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Rerun recording of the results (file, running viewer or spawned viewer).
    #[command(flatten)]
    pub viz: VizArgs,
}

/// Where the optical flow comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FlowArg {
    /// DIS (Kroeger et al. 2016) with variational refinement, forward and backward.
    Dis,
    /// Ground truth from the log's /gt/optical_flow and /gt/optical_flow_backward (oracle).
    Gt,
}

/// How the camera motion is estimated ([`PoseMethod`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseArg {
    /// Robust Gauss-Newton on the rigid, consistent correspondences (section 4.2).
    Refine,
    /// 3-point RANSAC on the 3D-3D correspondences, refined on its inliers (baseline).
    Ransac,
    /// The RTN's own camera motion (section 4.1), unrefined and unaligned: table 2's
    /// "Our RTN Pose" row. The output mask is the network's, thresholded and snapped to
    /// the depth edges; nothing checks it against a motion.
    Rtn,
}

impl From<PoseArg> for PoseMethod {
    fn from(p: PoseArg) -> Self {
        match p {
            PoseArg::Refine => PoseMethod::Refine,
            PoseArg::Ransac => PoseMethod::Ransac,
            PoseArg::Rtn => PoseMethod::Rtn,
        }
    }
}

/// OpenCV's DIS presets, or a choice between two of them by image size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DisPresetArg {
    /// Medium below 640×480 pixels, fast from 640×480 up: fast costs much less time and,
    /// after the dense alignment, gives about the same camera motion; medium gives the
    /// better optical flow (docs/processing.md, "Optical flow")
    Auto,
    /// Quarter resolution, 12 iterations, no variational refinement.
    Ultrafast,
    /// Quarter resolution, 16 iterations, 5 variational iterations.
    Fast,
    /// Half resolution, stride 3, 25 iterations, 5 variational iterations.
    Medium,
}

/// DIS settings: a preset, and any parameter overridden on top of it.
#[derive(Debug, Args, Clone)]
pub struct DisArgs {
    /// DIS preset (OpenCV's values), or `auto` to choose by image size [default: auto
    /// for process, live and stage; medium for flow]
    #[arg(long, value_enum)]
    pub preset: Option<DisPresetArg>,
    /// Patch side, pixels.
    #[arg(long)]
    pub patch_size: Option<usize>,
    /// Distance between patches, pixels.
    #[arg(long)]
    pub patch_stride: Option<usize>,
    /// Finest pyramid scale (0 = full resolution).
    #[arg(long)]
    pub finest_scale: Option<usize>,
    /// Gradient-descent iterations per patch.
    #[arg(long)]
    pub gd_iterations: Option<usize>,
    /// Variational refinement fixed-point iterations (0 = off).
    #[arg(long)]
    pub variational_iterations: Option<usize>,
    /// Variational smoothness weight alpha.
    #[arg(long)]
    pub variational_alpha: Option<f32>,
    /// Variational colour-constancy weight delta.
    #[arg(long)]
    pub variational_delta: Option<f32>,
    /// Variational gradient-constancy weight gamma.
    #[arg(long)]
    pub variational_gamma: Option<f32>,
}

impl DisArgs {
    /// DIS as these flags ask for: the preset (`default` when none is given; for `auto`,
    /// medium and fast by image size) with every given parameter set on top of it.
    pub fn dis(
        &self,
        default: DisPresetArg,
    ) -> Result<crate::flow::DisOpticalFlow, crate::flow::FlowError> {
        use crate::flow::{DisOpticalFlow, DisParams, DisPreset};
        let with_overrides = |preset| self.apply(DisParams::preset(preset));
        let fixed = |preset| DisOpticalFlow::with_params(with_overrides(preset));
        match self.preset.unwrap_or(default) {
            DisPresetArg::Auto => DisOpticalFlow::auto(
                with_overrides(DisPreset::Medium),
                with_overrides(DisPreset::Fast),
            ),
            DisPresetArg::Ultrafast => fixed(DisPreset::Ultrafast),
            DisPresetArg::Fast => fixed(DisPreset::Fast),
            DisPresetArg::Medium => fixed(DisPreset::Medium),
        }
    }

    /// `p` with every parameter given on the command line replaced.
    fn apply(&self, mut p: crate::flow::DisParams) -> crate::flow::DisParams {
        if let Some(v) = self.patch_size {
            p.patch_size = v;
        }
        if let Some(v) = self.patch_stride {
            p.patch_stride = v;
        }
        if let Some(v) = self.finest_scale {
            p.finest_scale = v;
        }
        if let Some(v) = self.gd_iterations {
            p.gradient_descent_iterations = v;
        }
        if let Some(v) = self.variational_iterations {
            p.variational.fixed_point_iterations = v;
        }
        if let Some(v) = self.variational_alpha {
            p.variational.alpha = v;
        }
        if let Some(v) = self.variational_delta {
            p.variational.delta = v;
        }
        if let Some(v) = self.variational_gamma {
            p.variational.gamma = v;
        }
        p
    }
}

/// `rigidflow flow`.
#[derive(Debug, Args)]
pub struct FlowArgs {
    /// First image (PNG or JPEG).
    pub image0: PathBuf,
    /// Second image, same size.
    pub image1: PathBuf,
    /// Forward flow of IMAGE0, Middlebury .flo.
    #[arg(short, long, value_name = "OUT.flo")]
    pub output: PathBuf,
    /// Also write the backward flow (IMAGE1 → IMAGE0).
    #[arg(long, value_name = "OUT_BWD.flo")]
    pub backward: Option<PathBuf>,
    /// Also write the forward flow as a Middlebury colour-wheel PNG.
    #[arg(long, value_name = "OUT.png")]
    pub png: Option<PathBuf>,
    /// Run the computation N times after loading and print `median_ms=<ms>` (no I/O timed).
    #[arg(long, value_name = "N")]
    pub bench: Option<usize>,
    /// DIS settings.
    #[command(flatten)]
    pub dis: DisArgs,
}

/// Where the rigidity comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RigidityArg {
    /// The Rigidity-Transform Network (section 4.1): both frames' rigidity and the
    /// initial camera motion (the shipped model, or --model).
    Rtn,
    /// Ground truth from the log's /gt/rigidity (oracle).
    Gt,
    /// Every pixel treated as rigid, identity initialisation ("refine only" baseline).
    None,
}

/// Which channels join the stages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportArg {
    /// iceoryx2 publish-subscribe on shared memory (zero-copy; also between processes).
    Iceoryx2,
    /// In-process channels (no shared memory).
    Local,
}

/// The stages' settings, shared by `process`, `live` and `stage`.
#[derive(Debug, Args, Clone)]
pub struct PipelineArgs {
    /// Optical flow source.
    #[arg(long, value_enum, default_value_t = FlowArg::Dis)]
    pub flow: FlowArg,
    /// DIS settings (with --flow dis).
    #[command(flatten)]
    pub dis: DisArgs,
    /// Rigidity source: the shipped RTN (section 4.1), the log's ground truth, or none
    /// ("refine only"). See models/README.md for what the RTN does and does not do yet.
    #[arg(long, value_enum, default_value_t = RigidityArg::Rtn)]
    pub rigidity: RigidityArg,
    /// RTN model file (safetensors, from `rigidflow train`); default: the shipped
    /// models/rtn.safetensors, built into the binary.
    #[arg(long, value_name = "MODEL.safetensors")]
    pub model: Option<PathBuf>,
    /// Keep the RTN mask exactly as the network gave it: no geometric check of it against
    /// the first camera motion, no second refinement, and no calibrated decision (by
    /// default a solve on every pixel replaces the masked one where it explains the
    /// image and the network's moving pixels within the flow's own error, and moving
    /// regions the final motion explains are static; docs/processing.md, "Real
    /// sensors").
    #[arg(long)]
    pub no_rigidity_check: bool,
    /// Use the RTN masks as thresholded, without moving their boundaries to the depth
    /// edges of frame t (a guided filter on inverse depth; moving regions smaller than a
    /// third of its window stay as they are). The network's mask is blurred at its own
    /// input size (128x96); the filter removes the halo it leaves around moving objects.
    /// It sharpens the output mask and the mask the geometric check starts from after the
    /// first camera-motion estimate.
    #[arg(long)]
    pub no_depth_guide: bool,
    /// The output mask calls a pixel rigid where the RTN is at least this sure of it
    /// (0-1, its rigid-class probability), and the geometric check did not decide
    /// otherwise. The network, trained with a class-balanced loss, leans to "moving";
    /// the camera-motion estimate always uses its own 0.5 decision, which keeps movers
    /// out of the pose. Higher values call more pixels moving.
    #[arg(long, value_name = "P", default_value_t = 0.35, value_parser = parse_probability)]
    pub rigid_probability: f64,
    /// Draw the output mask from one more RTN pass, frame t → t+1 at this network input
    /// size (e.g. 256x192; the shipped model's own is 128x96): masks that follow the moving
    /// objects more closely and find small ones, for the CPU time of that larger pass. The
    /// camera motion does not change: it keeps the model's size.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    pub rtn_output_size: Option<(usize, usize)>,
    /// End with the flow-based camera motion, as the paper does: no dense RGB-D alignment
    /// of the rigid region (photometric and depth error, Tukey-weighted, coarse to fine)
    /// after it. The alignment corrects the pose where the optical flow of the static
    /// scene is poor; its pose is kept only when it explains the images better. It is off
    /// with `--flow gt`: oracle flow is exact, and the alignment's own floor on rendered,
    /// aliased images would only add error.
    #[arg(long)]
    pub no_dense_alignment: bool,
    /// Camera-motion estimator: the refinement of section 4.2, the 3-point RANSAC baseline,
    /// or the RTN's own pose unrefined (table 2's "Our RTN Pose"; needs --rigidity rtn;
    /// its output mask is the network's, unchecked).
    #[arg(long, value_enum, default_value_t = PoseArg::Refine)]
    pub pose: PoseArg,
    /// Seed of the RANSAC baseline (the output is deterministic for a seed).
    #[arg(long, default_value_t = 0)]
    pub ransac_seed: u64,
    /// Channels between the stages (the output is byte-identical either way).
    #[arg(long, value_enum, default_value_t = TransportArg::Iceoryx2)]
    pub transport: TransportArg,
    /// Worker threads of the numeric stages (default: one per core; the output does not
    /// depend on it).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// What to write per pair: names and groups, comma-separated; `-NAME` takes one out
    /// (`default,scene_flow`, `all,-images`; docs/outputs.md gives what each costs a
    /// pair). Default: `rigidity` (mono8 mask, exact), `camera_motion`
    /// (TransformStamped C1), `stats` (PairStats), `tf` (the trajectory world → camera on
    /// /tf), `camera_info` (for viewers to place the images), `points` (PointCloud2 of
    /// frame t: x, y, z, scene flow, rigid; see --point-stride) and `rigidity_image` (JPEG
    /// of the mask over the colour image). A flag away: `optical_flow_image`, `ego_flow_image`,
    /// `projected_scene_flow_image` (JPEG, colour wheel; group `images` with
    /// `rigidity_image`), and the raw fields of equations 3-5 for programs,
    /// `optical_flow`, `ego_flow`, `projected_scene_flow` (32FC2) and `scene_flow`
    /// (32FC3) (group `fields`: 36 bytes a pixel, barely compressible). `all`: everything.
    #[arg(long, value_name = "LIST", default_value = "default", value_parser = crate::outputs::OutputSet::parse)]
    pub outputs: crate::outputs::OutputSet,
    /// The point cloud (`--outputs points`) takes one pixel in N×N: every Nth pixel of
    /// every Nth row with valid depth, 25 bytes a point (float coordinates and scene
    /// flow, a rigid byte). Default: at most about 20 000 points a frame (2 at 320×240, 4
    /// at 640×480), about 0.5 MB a pair.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub point_stride: Option<u16>,
    /// Watchdog: a stage (or the log reader, or the output writer) busy on one pair for
    /// longer than this is reported by name and pair, and the run ends with exit 3,
    /// keeping the pairs finished before. Waiting for input is not counted.
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0, value_parser = parse_seconds)]
    pub stall_timeout_s: f64,
}

impl PipelineArgs {
    /// `--stall-timeout-s` as a duration.
    pub fn stall_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.stall_timeout_s)
    }
}

/// `rigidflow process`.
#[derive(Debug, Args)]
pub struct ProcessArgs {
    /// The RGB-D log (default: the built-in sample).
    pub input: Option<PathBuf>,
    /// Output MCAP log with the /rigidflow/* topics (default: next to the input, as
    /// IN.rigidflow.mcap).
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: Option<PathBuf>,
    /// Stage settings.
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Stream selection.
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Intrinsics instead of the log's CameraInfo.
    #[command(flatten)]
    pub intrinsics: IntrinsicsArgs,
    /// Chunk compression of the output. lz4 by default: the float motion fields hardly
    /// compress, so zstd's smaller files cost more CPU time to write than they save.
    #[arg(long, value_enum, default_value_t = CompressionArg::Lz4)]
    pub compression: CompressionArg,
    /// Do nothing when OUT already holds a complete run of this input with these
    /// settings (its provenance record: same input hash, configuration, outputs, model,
    /// version and commit); say so on stderr and exit 0. Costs one read of the input to
    /// hash it.
    #[arg(long)]
    pub skip_existing: bool,
    /// Run the flow, rigidity and pose stages as separate `rigidflow stage` processes on
    /// iceoryx2 shared memory (the output is the same bytes).
    #[arg(long, conflicts_with = "transport")]
    pub processes: bool,
    /// Rerun recording of the results (file, running viewer or spawned viewer).
    #[command(flatten)]
    pub viz: VizArgs,
}

/// `rigidflow live`.
#[derive(Debug, Args)]
pub struct LiveArgs {
    /// Replay this recorded log as the camera (default: the built-in sample).
    #[arg(long, value_name = "IN.mcap", conflicts_with = "listen")]
    pub from: Option<PathBuf>,
    /// With --from: publish frames at the log's own rate (else as fast as it reads).
    #[arg(long)]
    pub realtime: bool,
    /// Take frames from another process: it publishes `RgbdFrame` samples on the iceoryx2
    /// service `rigidflow/<RUN_ID>/input/frame` (see examples/live_publisher.rs).
    #[arg(long)]
    pub listen: bool,
    /// Name of this live run: its services are `rigidflow/<RUN_ID>/...`; results go out
    /// on `rigidflow/<RUN_ID>/pairs/pair` (see examples/live_subscriber.rs).
    #[arg(long, default_value = "live")]
    pub run_id: String,
    /// Also record the results into this MCAP.
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: Option<PathBuf>,
    /// Chunk compression of --output: lz4 by default, as for `process` (the writer runs
    /// beside the stages, so its CPU time is taken from them).
    #[arg(long, value_enum, default_value_t = CompressionArg::Lz4)]
    pub compression: CompressionArg,
    /// Pairs in the graph at once. 1: each pair has the cores to itself (the lowest
    /// latency); 2: the flow and rigidity of one pair overlap the pose stage of the one
    /// before (more pairs done, each later; docs/benchmarks.md, "Live latency").
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub pairs_in_flight: u8,
    /// Stage settings (the transport is always iceoryx2 with --listen).
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Stream selection (with --from).
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Intrinsics instead of the log's CameraInfo (with --from).
    #[command(flatten)]
    pub intrinsics: IntrinsicsArgs,
    /// Rerun recording of the results (file, running viewer or spawned viewer).
    #[command(flatten)]
    pub viz: VizArgs,
}

/// Which stage `rigidflow stage` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StageName {
    /// Forward and backward optical flow.
    Flow,
    /// RTN rigidity and initial pose (or ground truth, or none).
    Rigidity,
    /// Refinement and composition.
    Pose,
}

/// `rigidflow stage`.
#[derive(Debug, Args)]
pub struct StageArgs {
    /// The stage to run.
    #[arg(value_enum)]
    pub name: StageName,
    /// The run whose services to join (printed by `process --processes`).
    #[arg(long)]
    pub run_id: String,
    /// The input log, for stages that read ground truth from it (--flow gt, --rigidity gt).
    #[arg(long, value_name = "IN.mcap")]
    pub input: Option<PathBuf>,
    /// Live channels (drop the oldest) instead of offline ones (block).
    #[arg(long)]
    pub live: bool,
    /// Stage settings (must match the other stages of the run).
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// `rigidflow eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Logs written by `rigidflow process`. With several, each is scored against its own
    /// --gt and the groups pool the pairs of all of them (the paper's tables over a test
    /// split); a table per log follows.
    #[arg(value_name = "OUT.mcap", required = true, num_args = 1..)]
    pub outputs: Vec<PathBuf>,
    /// The log with ground truth and the RGB-D stream: one per output, in the same order
    /// (`--gt A.mcap B.mcap` or `--gt A.mcap --gt B.mcap`). Either synth ground truth
    /// (/gt/*, from `rigidflow synth`: flow, EF, PSF, RPE, rigidity IoU) or only camera
    /// poses on /tf (world from the colour camera's optical frame, e.g. TUM's
    /// groundtruth.txt via `rigidflow import tum`): then each pair's motion is scored
    /// against the poses interpolated at its two image stamps (RPE per pair and over
    /// --rpe-window-s windows, with the pair's rigid fraction); a stamp more than 20 ms
    /// outside the poses, or in a gap of more than 50 ms between them, skips its pair.
    /// All --gt logs must be of one kind.
    #[arg(long, value_name = "GT.mcap", required = true, num_args = 1..)]
    pub gt: Vec<PathBuf>,
    /// Score an output even when its provenance record does not name the --gt log as
    /// its input (by default such an output, or one without a record, is refused with
    /// exit 2: a swapped order or a stale output).
    #[arg(long)]
    pub no_provenance_check: bool,
    /// Print the per-pair and grouped metrics as JSON instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Poses ground truth: the window of the trajectory RPE, seconds (TUM's
    /// `evaluate_rpe.py --fixed_delta --delta S --delta_unit s`): each frame against the
    /// first frame at least S later, along the composed pair motions.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub rpe_window_s: f64,
    /// Stream selection in the ground-truth log.
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Rerun recording of the results (file, running viewer or spawned viewer).
    #[command(flatten)]
    pub viz: VizArgs,
}

/// `rigidflow train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Where to write the model (safetensors).
    #[arg(
        short,
        long,
        value_name = "MODEL.safetensors",
        default_value = "models/rtn.safetensors"
    )]
    pub output: PathBuf,
    /// Optimiser steps in total [default: 2400]. With --resume the total to reach
    /// (default: the checkpoint's), so a finished run can be continued to more steps.
    #[arg(long, value_name = "N")]
    pub steps: Option<usize>,
    /// Pairs per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Peak Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Seed of the data, the initialisation and the batch order.
    #[arg(long, default_value_t = 2019)]
    pub seed: u64,
    /// Distinct synthetic pairs held in memory.
    #[arg(long, default_value_t = 3600)]
    pub pairs: usize,
    /// Channel-width multiplier (1.0 = the paper's 32…1024 channels).
    #[arg(long, default_value_t = 0.25)]
    pub width_multiplier: f32,
    /// Network input width (multiple of 32).
    #[arg(long, default_value_t = 128)]
    pub input_width: usize,
    /// Network input height (multiple of 32).
    #[arg(long, default_value_t = 96)]
    pub input_height: usize,
    /// Frame intervals of the training pairs, cycled over them (the paper's keyframes
    /// 1, 2, 5: frames t and t+k, i.e. larger motions).
    #[arg(long, value_name = "K,...", value_delimiter = ',', default_values_t = [1usize, 2, 5])]
    pub frame_intervals: Vec<usize>,
    /// Fraction of identical-view examples: one frame twice, all-rigid target, identity
    /// pose (the paper's 0.2).
    #[arg(long, value_name = "P", default_value_t = 0.2)]
    pub identical_view_fraction: f64,
    /// Probability of each trait of real recordings in a training pair, drawn
    /// independently: static furniture near the camera, hand-held turns (frame
    /// intervals 1 and 2 only) and sensor colour (see `synth --realism`).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub realism_probability: f64,
    /// Which traits --realism-probability draws (as `synth --realism`).
    #[arg(long, value_enum, value_name = "TRAIT,...", value_delimiter = ',', default_values_t = [RealismArg::All])]
    pub realism_traits: Vec<RealismArg>,
    /// Fraction of pairs whose camera pauses while the movers go on.
    #[arg(long, value_name = "P", default_value_t = 0.2)]
    pub static_camera_fraction: f64,
    /// Where to train: cpu, cuda, cuda:N or metal (a GPU needs a build with
    /// `--features cuda` or `--features metal`).
    #[arg(long, default_value = "cpu")]
    pub device: crate::rtn::DeviceSpec,
    /// A checkpoint every N steps and at the end (0: only at the end).
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Folder of the checkpoints and of validation.csv [default: the output with the
    /// extension .ckpt, e.g. models/rtn.ckpt].
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Checkpoints kept; older ones are deleted (0 keeps all).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub keep_checkpoints: usize,
    /// Continue a run from a checkpoint: its step-N.safetensors (or .json) file, or a
    /// checkpoint folder (its newest). The training settings come from the checkpoint;
    /// only --steps (the total), --restart-lr, --device, -o and the checkpoint and
    /// validation flags apply. Same settings: bit-identical to an uninterrupted run.
    #[arg(long, value_name = "CKPT")]
    pub resume: Option<PathBuf>,
    /// With --resume and a larger --steps than the checkpoint's run: the learning rate
    /// the re-planned cosine decay starts from (default: where the old decay stood,
    /// its 5 % floor for a finished run).
    #[arg(long, value_name = "LR", requires = "resume")]
    pub restart_lr: Option<f64>,
    /// Validate every N steps and at the end (0: only at the end).
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub validate_every: usize,
    /// Pairs of the fixed validation set (seeded apart from the training pairs; 0: no
    /// validation).
    #[arg(long, value_name = "N", default_value_t = 24)]
    pub validation_pairs: usize,
    /// Do not train: validate this model on the fixed validation set that the other
    /// settings make (--seed, --pairs, --frame-intervals, --static-camera-fraction and
    /// --validation-pairs, as a run with them validates; the network's shape and input
    /// size come from the model) and print the report. With the defaults, the shipped
    /// model's own validation set.
    #[arg(long, value_name = "MODEL.safetensors", conflicts_with = "resume")]
    pub validate: Option<PathBuf>,
}

/// `rigidflow adapt`.
#[derive(Debug, Args)]
pub struct AdaptArgs {
    /// Real RGB-D logs of the camera to adapt to (MCAP, as `process` reads them). Their
    /// pairs are labelled by the geometry of the default `process` run with --model:
    /// pixels the pair's camera motion explains within the flow's own error are static,
    /// pixels whose consistent flow misses it by far are moving, the rest set no target.
    #[arg(required = true, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Where to write the adapted model (safetensors; `process --model` takes it).
    #[arg(short, long, value_name = "MODEL.safetensors")]
    pub output: PathBuf,
    /// The model to start from (and to label with); default: the shipped one.
    #[arg(long, value_name = "MODEL.safetensors")]
    pub model: Option<PathBuf>,
    /// At most this many real pairs, spread evenly over the logs' pairs (each takes
    /// about 0.6 MB of memory and one `process` pair of time to label).
    #[arg(long, value_name = "N", default_value_t = 400)]
    pub max_pairs: usize,
    /// Optimiser steps.
    #[arg(long, value_name = "N", default_value_t = 300)]
    pub steps: usize,
    /// Pairs per step.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub batch: usize,
    /// Real pairs per step; the rest are synthetic pairs with exact targets, which keep
    /// what the network knows of movers.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub real_per_batch: usize,
    /// Peak Adam learning rate (cosine decay to 5 % of it).
    #[arg(long, default_value_t = 2e-4)]
    pub lr: f64,
    /// Seed of the synthetic pairs and of the batch draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Synthetic pairs held in memory (the shipped recipe's generator).
    #[arg(long, value_name = "N", default_value_t = 600)]
    pub synth_pairs: usize,
    /// Where to run the fine-tuning: cpu, cuda, cuda:N or metal.
    #[arg(long, default_value = "cpu")]
    pub device: crate::rtn::DeviceSpec,
    /// Folder of the checkpoints [default: the output with the extension .ckpt].
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// A checkpoint every N steps and at the end (0: only at the end).
    #[arg(long, value_name = "N", default_value_t = 50)]
    pub checkpoint_every: usize,
    /// Checkpoints kept; older ones are deleted (0 keeps all).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub keep_checkpoints: usize,
    /// Continue the run whose checkpoints are in the checkpoint folder (its newest; the
    /// same logs and settings). With the same --steps the result is bit-identical to an
    /// uninterrupted run; a larger --steps continues it with a new decay.
    #[arg(long)]
    pub resume: bool,
    /// Synthetic validation pairs scored before and after (the shipped recipe's
    /// validation set; 0: none): what the adaptation costs on synthetic scenes.
    #[arg(long, value_name = "N", default_value_t = 24)]
    pub validation_pairs: usize,
    /// Also write each labelled pair's targets as a picture into DIR (frame t at the
    /// network size: static green, moving red, no target dark), to see what the
    /// network is taught.
    #[arg(long, value_name = "DIR")]
    pub targets_png: Option<PathBuf>,
    /// Stream selection.
    #[command(flatten)]
    pub stream: StreamArgs,
    /// Intrinsics instead of the logs' CameraInfo.
    #[command(flatten)]
    pub intrinsics: IntrinsicsArgs,
}

/// The pipeline settings of a plain `process` run with `--model model`.
pub fn default_pipeline_args(model: Option<PathBuf>) -> PipelineArgs {
    #[derive(clap::Parser)]
    struct Defaults {
        #[command(flatten)]
        pipeline: PipelineArgs,
    }
    let mut pipeline = <Defaults as clap::Parser>::parse_from(["rigidflow"]).pipeline;
    pipeline.model = model;
    pipeline
}

/// A size `WxH` in pixels, both sides at least 1.
fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let parsed = s
        .split_once(['x', 'X', '×'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("{s:?} is not a size WxH such as 256x192")),
    }
}

/// A duration in seconds: positive and finite, at most a day.
fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= 86_400.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a duration in (0, 86400] seconds")),
        Err(e) => Err(e.to_string()),
    }
}

/// A probability in (0, 1].
fn parse_probability(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(p) if p > 0.0 && p <= 1.0 => Ok(p),
        Ok(p) => Err(format!("{p} is not a probability in (0, 1]")),
        Err(e) => Err(e.to_string()),
    }
}

/// The command-line spelling of a value-enum value.
pub fn value_name<T: clap::ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

impl EvalArgs {
    /// The combinations clap cannot check: `Err` says what is wrong (bad arguments).
    pub fn check(&self) -> Result<(), String> {
        if self.outputs.len() != self.gt.len() {
            return Err(format!(
                "{} output logs but {} --gt logs: give one ground truth per output, in order",
                self.outputs.len(),
                self.gt.len()
            ));
        }
        if self.outputs.len() > 1 && self.viz.wants_recording() {
            return Err("--rrd, --connect and --spawn record one log: give one output".into());
        }
        if !(self.rpe_window_s.is_finite() && self.rpe_window_s > 0.0) {
            return Err(format!(
                "--rpe-window-s {}: the window must be a positive number of seconds",
                self.rpe_window_s
            ));
        }
        Ok(())
    }
}

impl PipelineArgs {
    /// The combinations clap cannot check: `Err` says what is wrong (bad arguments).
    pub fn check(&self) -> Result<(), String> {
        if self.rtn_output_size.is_some() && self.rigidity != RigidityArg::Rtn {
            return Err("--rtn-output-size needs --rigidity rtn (it sizes an RTN pass)".into());
        }
        if self.pose == PoseArg::Rtn && self.rigidity != RigidityArg::Rtn {
            return Err("--pose rtn needs --rigidity rtn (the pose is the network's)".into());
        }
        Ok(())
    }

    /// These settings as command-line flags, for the stage processes that
    /// `process --processes` starts (they must run with the parent's settings).
    pub fn to_cli_args(&self) -> Vec<String> {
        let mut a = self.shaping_args(|m| m.to_string_lossy().into_owned());
        if let Some(t) = self.threads {
            a.extend(["--threads".into(), t.to_string()]);
        }
        a.extend(["--stall-timeout-s".into(), self.stall_timeout_s.to_string()]);
        a
    }

    /// The settings that shape the output, as arguments (for its provenance record):
    /// [`PipelineArgs::to_cli_args`] without the ones that change only how it runs
    /// (threads, watchdog), the model by its file name (its hash is recorded beside).
    pub fn output_config_args(&self) -> Vec<String> {
        self.shaping_args(|m| {
            m.file_name()
                .unwrap_or(m.as_os_str())
                .to_string_lossy()
                .into_owned()
        })
    }

    /// The flags of every setting that changes the output, the model file as
    /// `model_arg` names it.
    fn shaping_args(&self, model_arg: impl Fn(&std::path::Path) -> String) -> Vec<String> {
        let mut a = vec![
            "--flow".into(),
            value_name(&self.flow),
            "--preset".into(),
            value_name(&self.dis.preset.unwrap_or(DisPresetArg::Auto)),
            "--rigidity".into(),
            value_name(&self.rigidity),
            "--pose".into(),
            value_name(&self.pose),
            "--ransac-seed".into(),
            self.ransac_seed.to_string(),
            "--rigid-probability".into(),
            self.rigid_probability.to_string(),
        ];
        if let Some((w, h)) = self.rtn_output_size {
            a.extend(["--rtn-output-size".into(), format!("{w}x{h}")]);
        }
        let d = &self.dis;
        let overrides: [(&str, Option<String>); 8] = [
            ("--patch-size", d.patch_size.map(|v| v.to_string())),
            ("--patch-stride", d.patch_stride.map(|v| v.to_string())),
            ("--finest-scale", d.finest_scale.map(|v| v.to_string())),
            ("--gd-iterations", d.gd_iterations.map(|v| v.to_string())),
            (
                "--variational-iterations",
                d.variational_iterations.map(|v| v.to_string()),
            ),
            (
                "--variational-alpha",
                d.variational_alpha.map(|v| v.to_string()),
            ),
            (
                "--variational-delta",
                d.variational_delta.map(|v| v.to_string()),
            ),
            (
                "--variational-gamma",
                d.variational_gamma.map(|v| v.to_string()),
            ),
        ];
        for (flag, value) in overrides {
            if let Some(v) = value {
                a.extend([flag.to_string(), v]);
            }
        }
        if let Some(m) = &self.model {
            a.extend(["--model".into(), model_arg(m)]);
        }
        if self.no_rigidity_check {
            a.push("--no-rigidity-check".into());
        }
        if self.no_depth_guide {
            a.push("--no-depth-guide".into());
        }
        if self.no_dense_alignment {
            a.push("--no-dense-alignment".into());
        }
        a.extend(["--outputs".into(), self.outputs.to_string()]);
        if let Some(n) = self.point_stride {
            a.extend(["--point-stride".into(), n.to_string()]);
        }
        a
    }
}

/// Arguments of `rigidflow bench`.
#[derive(Debug, Args)]
#[command(
    after_help = "The tables are Markdown, on stdout; progress and the children's \
failures on stderr. Every figure is a whole process as a user runs it: `process LOG -o OUT \
--threads N` and `live --from LOG --realtime -o OUT` on synth logs this binary renders. \
Compare figures only between runs of the same bench (or the same hour) on the same \
machine: use --compare to time an older binary interleaved with this one."
)]
pub struct BenchArgs {
    /// Image sizes of the `process` runs, WxH, comma-separated.
    #[arg(long, value_name = "WxH,...", value_delimiter = ',', value_parser = parse_size,
          default_value = "320x240,640x480,1280x720")]
    pub sizes: Vec<(usize, usize)>,
    /// `--threads` counts of the `process` runs, comma-separated.
    #[arg(
        long,
        value_name = "N,...",
        value_delimiter = ',',
        default_value = "2,1",
        value_parser = clap::value_parser!(u16).range(1..=1024)
    )]
    pub threads: Vec<u16>,
    /// Rates of the `live` runs, frames a second, comma-separated.
    #[arg(
        long,
        value_name = "FPS,...",
        value_delimiter = ',',
        default_value = "15,30"
    )]
    pub live_fps: Vec<f64>,
    /// No `live` runs (only `process`).
    #[arg(long)]
    pub no_live: bool,
    /// Image size of the `live` runs.
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "640x480")]
    pub live_size: (usize, usize),
    /// `--pairs-in-flight` of the `live` runs, comma-separated: 1 (the lowest latency) and
    /// 2 (the most pairs).
    #[arg(
        long,
        value_name = "N,...",
        value_delimiter = ',',
        default_value = "1,2",
        value_parser = clap::value_parser!(u8).range(1..=2)
    )]
    pub live_pairs_in_flight: Vec<u8>,
    /// Pairs a log (it has one frame more).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub pairs: u32,
    /// Runs of each setting; the tables give the medians.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub runs: u32,
    /// Scene preset of the synth logs.
    #[arg(long, value_enum, default_value_t = PresetArg::High)]
    pub preset: PresetArg,
    /// Seed of the synth logs.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Another rigidflow binary to time the same way, run by run after this one; the
    /// table adds its wall time over this one's.
    #[arg(long, value_name = "BINARY")]
    pub compare: Option<PathBuf>,
    /// Keep the logs here (and reuse them on the next bench) instead of a temporary
    /// folder removed at the end.
    #[arg(long, value_name = "DIR")]
    pub work_dir: Option<PathBuf>,
}

impl BenchArgs {
    /// The preset's name on the command line.
    pub fn preset_name(&self) -> &'static str {
        match self.preset {
            PresetArg::Low => "low",
            PresetArg::Mid => "mid",
            PresetArg::High => "high",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flags_parse_as_documented() {
        // --connect alone takes the default URL, --connect=URL another; sinks exclude
        // each other; scale and JPEG quality are range-checked.
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            viz: VizArgs,
        }
        let v = Cli::try_parse_from(["x", "--connect"]).unwrap().viz;
        assert_eq!(v.connect.as_deref(), Some(DEFAULT_CONNECT_URL));
        assert!(v.wants_recording());
        let v = Cli::try_parse_from(["x", "--connect=rerun+http://h:1/proxy"])
            .unwrap()
            .viz;
        assert_eq!(v.connect.as_deref(), Some("rerun+http://h:1/proxy"));
        assert!(Cli::try_parse_from(["x", "--rrd", "a.rrd", "--spawn"]).is_err());
        assert!(Cli::try_parse_from(["x", "--viz-scale", "0"]).is_err());
        assert!(Cli::try_parse_from(["x", "--viz-jpeg", "101"]).is_err());
        let v = Cli::try_parse_from(["x"]).unwrap().viz;
        assert!(!v.wants_recording());
        assert_eq!((v.viz_scale, v.viz_points_stride), (1, 4));
    }
}
