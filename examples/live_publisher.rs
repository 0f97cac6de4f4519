//! Publishes RGB-D frames into a running `rigidflow live --listen` (the camera side of
//! the live pipeline), here from a recorded log at its own rate. Copy this into any
//! program that has frames: build a `rigidflow::frame::RgbdFrame` (colour RGB8, depth in
//! metres with 0 = invalid, intrinsics, stamp) and send it on the run's `input` topic.
//!
//!     rigidflow live --listen --run-id cam0 &
//!     cargo run --release --example live_publisher -- LOG.mcap cam0
//!
//! `--loop` replays the log over and over (stamps go on increasing), until killed: the
//! source of the live soak (tests/soak.rs).

use std::time::{Duration, Instant};

use rigidflow::frame::RgbdFrame;
use rigidflow::log::rgbd::RgbdReader;
use rigidflow::log::scan::scan;
use rigidflow::log::{LogReader, RgbdOptions};
use rigidflow::pipeline::graph::GraphConfig;
use rigidflow::pipeline::transport::Transport;

fn main() -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let (flags, args): (Vec<String>, Vec<String>) =
        std::env::args().skip(1).partition(|a| a.starts_with("--"));
    let looping = flags.iter().any(|f| f == "--loop");
    let mut args = args.into_iter();
    let log_path: std::path::PathBuf = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: live_publisher LOG.mcap [RUN_ID] [--loop]"))?
        .into();
    let run_id = args.next().unwrap_or_else(|| "live".into());
    let reader = LogReader::open(&log_path)?;
    let log = scan(&reader, |_| {})?;
    let streams = log.rgbd_streams(&log_path, &RgbdOptions::default())?;
    // The live pipeline's channel settings: every side of a service must use the same.
    let transport = Transport::iceoryx2(&run_id)?;
    let mut publisher =
        transport.publisher::<RgbdFrame>("input", &GraphConfig::live().channel())?;
    publisher.wait_for_subscribers(1, Duration::from_secs(30))?;
    let mut clock: Option<(Instant, u64)> = None;
    let mut sent = 0;
    // Each replay is shifted to start one frame interval after the previous one ended.
    let mut offset_ns = 0u64;
    loop {
        let mut last_ns = None;
        let mut first_ns = None;
        for frame in RgbdReader::new(&reader, &streams)? {
            let mut frame = frame?;
            first_ns.get_or_insert(frame.stamp_ns);
            last_ns = Some(frame.stamp_ns);
            frame.stamp_ns += offset_ns;
            let (t0, s0) = *clock.get_or_insert((Instant::now(), frame.stamp_ns));
            let due = t0 + Duration::from_nanos(frame.stamp_ns.saturating_sub(s0));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            publisher.send(&frame)?;
            sent += 1;
        }
        let (Some(first), Some(last), true) = (first_ns, last_ns, looping) else {
            break;
        };
        let frames = streams.pairs.len().max(2) as u64;
        offset_ns += (last - first) + (last - first) / (frames - 1);
    }
    publisher.finish()?;
    println!("published {sent} frames on rigidflow/{run_id}/input/frame");
    Ok(())
}
