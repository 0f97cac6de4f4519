//! Reading a 1 GB RGB-D log: throughput and peak memory (issue: foundation, "Measure and
//! report"). Writes `target/bench-read-1gb.mcap` (640×480 rgb8 + 16UC1 depth + CameraInfo
//! per frame, uncompressed chunks) once, then times the header pass and the decoding
//! pass that every command runs, and prints MB/s and peak RSS (VmHWM, reset after
//! writing). Run: `cargo bench --bench read_log [-- --size-mb N --compression zstd]`.

mod support;

use std::path::PathBuf;
use std::time::Instant;

use rigidflow::camera::Intrinsics;
use rigidflow::frame::Plane;
use rigidflow::log::rgbd::RgbdReader;
use rigidflow::log::scan::scan;
use rigidflow::log::{LogReader, LogWriter, OutputCompression, RgbdOptions};

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    rigidflow::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let size_mb: u64 = arg("--size-mb")
        .and_then(|v| v.parse().ok())
        .unwrap_or(1024);
    let compression = match arg("--compression").as_deref() {
        Some("zstd") => OutputCompression::Zstd,
        Some("lz4") => OutputCompression::Lz4,
        _ => OutputCompression::None,
    };
    let (w, h) = (640usize, 480usize);
    let frame_bytes = (w * h * 5) as u64;
    let frames = (size_mb << 20) / frame_bytes;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!(
        "target/bench-read-{size_mb}mb-{compression:?}.mcap"
    ));
    if !path.exists() {
        eprintln!("writing {} ({frames} frames)...", path.display());
        let k = Intrinsics::new(525.0, 525.0, 319.5, 239.5);
        let mut writer = LogWriter::create(&path, compression).expect("create");
        for t in 0..frames {
            let stamp = 1_000_000_000 + t * 33_333_333;
            let color = Plane::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|i| [(i + t as usize) as u8, (i / w) as u8, 7])
                    .collect(),
            )
            .unwrap();
            let depth = Plane::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|i| 0.5 + ((i + t as usize) % 4000) as f32 * 1e-3)
                    .collect(),
            )
            .unwrap();
            writer
                .write_rgb8("/camera/color/image_raw", stamp, "cam", &color)
                .unwrap();
            writer
                .write_depth_16uc1(
                    "/camera/aligned_depth_to_color/image_raw",
                    stamp,
                    "cam",
                    &depth,
                )
                .unwrap();
            writer
                .write_camera_info("/camera/color/camera_info", stamp, "cam", (w, h), &k)
                .unwrap();
        }
        writer.finish().expect("finish");
    }
    let file_mb = std::fs::metadata(&path).unwrap().len() as f64 / 1e6;
    // Reset the peak-RSS counter so only reading is measured.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let base = peak_rss_mb();

    let (t0, c0) = (Instant::now(), support::thread_cpu_s());
    let reader = LogReader::open(&path).unwrap();
    let s = scan(&reader, |_| {}).unwrap();
    let scan_s = t0.elapsed().as_secs_f64();
    let scan_cpu = support::thread_cpu_s() - c0;
    let streams = s.rgbd_streams(&path, &RgbdOptions::default()).unwrap();
    let (t1, c1) = (Instant::now(), support::thread_cpu_s());
    let mut n = 0usize;
    let mut checksum = 0f64;
    for f in RgbdReader::new(&reader, &streams).unwrap() {
        let f = f.unwrap();
        checksum += f64::from(f.depth_m.data[n % (w * h)]);
        n += 1;
    }
    let decode_s = t1.elapsed().as_secs_f64();
    let decode_cpu = support::thread_cpu_s() - c1;
    println!("file: {} ({file_mb:.0} MB, {compression:?} chunks, {n} RGB-D frames, checksum {checksum:.1})", path.display());
    println!(
        "header pass: {scan_s:.2} s = {:.0} MB/s wall, {:.0} MB/CPU-s",
        file_mb / scan_s,
        file_mb / scan_cpu
    );
    println!(
        "decode pass: {decode_s:.2} s = {:.0} MB/s ({:.0} frames/s)",
        file_mb / decode_s,
        n as f64 / decode_s
    );
    println!("decode pass CPU: {:.0} MB/CPU-s", file_mb / decode_cpu);
    println!(
        "both passes: {:.0} MB/s wall, {:.0} MB/CPU-s",
        file_mb / (scan_s + decode_s),
        file_mb / (scan_cpu + decode_cpu)
    );
    println!(
        "peak_rss_mb={:.1} (before reading {base:.1})",
        peak_rss_mb()
    );
}
