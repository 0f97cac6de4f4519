//! `rigidflow` with no command: the main job on the built-in sample, a five-frame TUM
//! RGB-D excerpt at 160×120 written by Foxglove's Python MCAP writer
//! (`samples/tum_fr1_160x120.mcap`, made by `scripts/make_sample.py`). It is embedded in
//! the binary (`crate::app::sample`) so the command works from any directory. The sample
//! is processed with the defaults of `rigidflow process`, and the camera motion of each
//! pair is printed.

use std::path::Path;

use anyhow::Context;

use super::Outcome;
use crate::app::sample::{sample_dir, write_sample};
use crate::cli::{Cli, Command};
use crate::log::ros::{self, decode_cdr};
use crate::log::scan::se3_of;
use crate::log::{topics, LogReader};

fn print_pairs(out: &Path) -> anyhow::Result<()> {
    let reader = LogReader::open(out)?;
    let mut motions = std::collections::BTreeMap::new();
    let mut stats = Vec::new();
    for m in reader.messages()? {
        let m = m?;
        if m.channel.topic == topics::STATS {
            stats.push(decode_cdr::<ros::PairStats>(&m.data)?.into_summary());
        } else if m.channel.topic == topics::CAMERA_MOTION {
            let t: ros::TransformStamped = decode_cdr(&m.data)?;
            let pose = se3_of(&t.transform).context("camera motion is not a rigid transform")?;
            motions.insert(t.header.stamp.to_ns().unwrap_or(0), pose);
        }
    }
    println!("pair  stamp (s)             translation (cm)   rotation (°)   points  inliers  residual (px)");
    for (i, (stamp, points, inliers, residual)) in stats.iter().enumerate() {
        let Some(c1) = motions.get(stamp) else {
            continue;
        };
        println!(
            "{i:>4}  {:>20.6}  {:>16.2}  {:>13.3}  {points:>7}  {inliers:>7}  {residual:>13.3}",
            *stamp as f64 * 1e-9,
            c1.translation.vector.norm() * 100.0,
            c1.rotation.angle().to_degrees()
        );
    }
    Ok(())
}

/// Runs the main job on the built-in sample.
pub fn run() -> anyhow::Result<Outcome> {
    let input = write_sample()?;
    let output = sample_dir().join("tum_fr1_160x120.rigidflow.mcap");
    eprintln!(
        "rigidflow: no command given; processing the built-in sample (samples/tum_fr1_160x120.mcap) — see --help for the commands"
    );
    let cli = Cli::parse_args([
        "rigidflow",
        "process",
        &input.to_string_lossy(),
        "-o",
        &output.to_string_lossy(),
    ])?;
    let Some(Command::Process(args)) = cli.command else {
        anyhow::bail!("internal: the sample command line did not parse as process");
    };
    let outcome = super::process::run(&args)?;
    print_pairs(&output)?;
    println!(
        "\nthe camera motion C1 of each pair (frame t → t+1 camera coordinates); all results are in {}\n\
         inspect it with: rigidflow inspect {}",
        output.display(),
        output.display()
    );
    Ok(outcome)
}
