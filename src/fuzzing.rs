//! Fuzz entry points (issue 9): one function per decoder family, each taking arbitrary
//! bytes and running them through the code that reads untrusted input, as a user's run
//! would. None may panic, hang or allocate beyond the configured limits; errors are the
//! expected outcome and are ignored.
//!
//! They are called by the cargo-fuzz targets in `fuzz/` (libFuzzer, coverage-guided, on
//! nightly) and by `tests/fuzz.rs` (stable: every corpus file plus seeded mutations as an
//! ordinary test, and a timed mutation run with `--ignored`).
//!
//! Targets that need a file (the MCAP reader and the importers read paths) write the
//! bytes to a per-thread scratch file first.

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use crate::log::{ros, LogReader, RgbdOptions, RgbdReader};
use crate::pipeline::messages::decode_any;
use crate::pipeline::wire::WireLimits;

/// The decoder families, by the name the fuzz targets and `tests/fuzz.rs` use.
pub const TARGETS: [&str; 5] = [
    "mcap_log",
    "cdr_messages",
    "image_payload",
    "wire_sample",
    "importers",
];

/// Runs the target called `name` on `data`; `false` for an unknown name.
pub fn run_target(name: &str, data: &[u8]) -> bool {
    match name {
        "mcap_log" => mcap_log(data),
        "cdr_messages" => cdr_messages(data),
        "image_payload" => image_payload(data),
        "wire_sample" => wire_sample(data),
        "importers" => importers(data),
        _ => return false,
    }
    true
}

/// A thread's scratch directory, removed when the thread ends.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

thread_local! {
    static SCRATCH: RefCell<Option<Scratch>> = const { RefCell::new(None) };
}

/// This thread's scratch directory (made on first use).
fn scratch_dir() -> Option<PathBuf> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.is_none() {
            let dir = std::env::temp_dir().join(format!(
                "rigidflow-fuzz-{}-{}",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&dir).ok()?;
            *s = Some(Scratch(dir));
        }
        s.as_ref().map(|d| d.0.clone())
    })
}

/// `data` written to `name` in this thread's scratch directory.
fn scratch_file(name: &str, data: &[u8]) -> Option<PathBuf> {
    let path = scratch_dir()?.join(name);
    std::fs::write(&path, data).ok()?;
    Some(path)
}

/// An MCAP file: open (summary, indexes), the header scan, RGB-D stream discovery, and
/// every frame decoded (CDR, raw and compressed images, camera info), as `process` reads
/// its input.
pub fn mcap_log(data: &[u8]) {
    let Some(path) = scratch_file("in.mcap", data) else {
        return;
    };
    read_log(&path);
}

fn read_log(path: &Path) {
    let Ok(reader) = LogReader::open(path) else {
        return;
    };
    let Ok(log) = crate::log::scan::scan(&reader, |_| {}) else {
        return;
    };
    let Ok(streams) = log.rgbd_streams(path, &RgbdOptions::default()) else {
        return;
    };
    if let Ok(frames) = RgbdReader::new(&reader, &streams) {
        for frame in frames.take(64) {
            let _ = frame;
        }
    }
}

/// A CDR message body decoded as each ROS 2 type the reader accepts, and the images
/// among them decoded to planes.
pub fn cdr_messages(data: &[u8]) {
    if let Ok(img) = ros::decode_cdr::<ros::Image>(data) {
        let _ = crate::log::image::decode_color(&img);
        let _ = crate::log::image::decode_depth(&img);
        let _ = crate::log::image::decode_mono8(&img);
        let _ = crate::log::image::decode_f32::<2>(&img);
    }
    if let Ok(img) = ros::decode_cdr::<ros::CompressedImage>(data) {
        let _ = crate::log::image::decode_compressed_color(&img);
        let _ = crate::log::image::decode_compressed_depth(&img);
    }
    let _ = ros::decode_cdr::<ros::CameraInfo>(data);
    let _ = ros::decode_cdr::<ros::TransformStamped>(data);
    let _ = ros::decode_cdr::<ros::TfMessage>(data);
    let _ = ros::decode_cdr::<ros::PairStats>(data);
}

/// An image payload: the first byte picks the declared encoding, the next four the
/// declared width and height (the rest is the data), decoded as a raw `sensor_msgs/Image`
/// and as a PNG / JPEG `CompressedImage` (colour and depth).
pub fn image_payload(data: &[u8]) {
    const ENCODINGS: [&str; 10] = [
        "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "16UC1", "32FC1", "32FC2", "mono16", "yuv422",
    ];
    const FORMATS: [&str; 4] = [
        "png",
        "jpeg",
        "16UC1; compressedDepth png",
        "rgb8; jpeg compressed bgr8",
    ];
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let (dims, payload) = rest.split_at(rest.len().min(4));
    let dim = |i: usize| dims.get(i).copied().unwrap_or(0) as u32;
    let (width, height) = (dim(0) | dim(1) << 8, dim(2) | dim(3) << 8);
    let encoding = ENCODINGS[pick as usize % ENCODINGS.len()];
    let bytes_per_px = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" | "32FC1" => 4,
        "16UC1" | "mono16" | "yuv422" => 2,
        "32FC2" => 8,
        _ => 1,
    };
    let step = if pick & 0x80 != 0 {
        width.saturating_mul(bytes_per_px)
    } else {
        width
            .saturating_mul(bytes_per_px)
            .saturating_add(pick as u32 & 7)
    };
    let img = ros::Image {
        header: ros::Header::default(),
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: u8::from(pick & 0x40 != 0),
        step,
        data: payload.into(),
    };
    let _ = crate::log::image::decode_color(&img);
    let _ = crate::log::image::decode_depth(&img);
    let _ = crate::log::image::decode_mono8(&img);
    let _ = crate::log::image::decode_f32::<2>(&img);
    let compressed = ros::CompressedImage {
        header: ros::Header::default(),
        format: FORMATS[pick as usize % FORMATS.len()].into(),
        data: rest.into(),
    };
    let _ = crate::log::image::decode_compressed_color(&compressed);
    let _ = crate::log::image::decode_compressed_depth(&compressed);
}

/// An iceoryx2 sample as a subscriber receives it: the first 576 bytes are the
/// `#[repr(C)]` header, the rest the payload, validated and decoded as every message
/// kind.
pub fn wire_sample(data: &[u8]) {
    let n = core::mem::size_of::<crate::pipeline::wire::SampleHeader>();
    let (header, payload) = data.split_at(data.len().min(n));
    let mut padded = [0u8; 1024];
    let header = if header.len() < n {
        padded[..header.len()].copy_from_slice(header);
        &padded[..n]
    } else {
        header
    };
    let _ = decode_any(header, payload, &WireLimits::default());
}

/// The data-set importers' parsers: the first byte picks one (Sintel `.dpt` depth and
/// `.cam` camera, Redwood intrinsics JSON and trajectory log, TUM-style 16-bit PNG depth,
/// a colour image, a Middlebury `.flo` flow, a TUM folder's list files).
pub fn importers(data: &[u8]) {
    use crate::import::{self, redwood, sintel, DepthFile};
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    match pick % 8 {
        0 => {
            if let Some(p) = scratch_file("frame.dpt", rest) {
                let _ = sintel::read_dpt(&p);
            }
        }
        1 => {
            if let Some(p) = scratch_file("frame.cam", rest) {
                let _ = sintel::read_cam(&p);
            }
        }
        2 => {
            if let Some(p) = scratch_file("intrinsic.json", rest) {
                let _ = redwood::read_intrinsics_json(&p);
            }
        }
        3 => {
            if let Some(p) = scratch_file("trajectory.log", rest) {
                let _ = redwood::read_trajectory(&p);
            }
        }
        4 => {
            if let Some(p) = scratch_file("depth.png", rest) {
                let _ = import::load_depth(
                    &p,
                    DepthFile::Png16 {
                        units_per_m: 5000.0,
                    },
                );
            }
        }
        5 => {
            if let Some(p) = scratch_file("color.png", rest) {
                let _ = import::load_color(&p);
            }
        }
        6 => {
            let _ = crate::flow::flo::read_flo(rest);
        }
        _ => tum_folder(rest),
    }
}

/// A TUM folder whose `rgb.txt`, `depth.txt` and `groundtruth.txt` are the bytes (split
/// in three at the first two 0xff bytes), planned as `import tum` does.
fn tum_folder(data: &[u8]) {
    let mut parts = data.splitn(3, |&b| b == 0xff);
    let Some(dir) = scratch_dir().map(|d| d.join("tum")) else {
        return;
    };
    if std::fs::create_dir_all(&dir).is_err() {
        return;
    }
    for name in ["rgb.txt", "depth.txt", "groundtruth.txt"] {
        let _ = std::fs::write(dir.join(name), parts.next().unwrap_or_default());
    }
    let k = crate::camera::Intrinsics::new(525.0, 525.0, 319.5, 239.5);
    let _ = crate::import::tum::plan(&dir, k);
}
