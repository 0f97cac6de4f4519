//! Redwood / Open3D RGB-D folders (Choi et al., CVPR 2015; Open3D's test data):
//! `color/` and `depth/` images in matching order (or as `rgbd.match` pairs them),
//! depth PNG in millimetres, `camera_*.json` intrinsics (Open3D's PinholeCameraIntrinsic,
//! column-major), and `trajectory.log` camera-to-world poses (a `i i i+1` line, then four
//! rows of a 4×4 matrix). Frames are stamped at `--fps` from frame 0.

use std::path::{Path, PathBuf};

use super::{read_text, se3_from_rows, DepthFile, ImportError, ImportItem, ImportPlan};
use crate::camera::Intrinsics;

/// Depth PNG units per metre in Redwood/Open3D data.
pub const DEPTH_UNITS_PER_M: f32 = 1000.0;

fn sorted_files(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>, ImportError> {
    let entries = std::fs::read_dir(dir).map_err(|cause| ImportError::Io {
        path: dir.to_path_buf(),
        cause,
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Parses Open3D's PinholeCameraIntrinsic JSON (`intrinsic_matrix` column-major).
pub fn read_intrinsics_json(path: &Path) -> Result<Intrinsics, ImportError> {
    let text = read_text(path)?;
    let bad = |d: &str| ImportError::Parse {
        path: path.to_path_buf(),
        line: 0,
        detail: d.to_string(),
    };
    let start = text
        .find("\"intrinsic_matrix\"")
        .ok_or_else(|| bad("no intrinsic_matrix"))?;
    let open = text[start..]
        .find('[')
        .ok_or_else(|| bad("intrinsic_matrix is not a list"))?
        + start;
    let close = text[open..]
        .find(']')
        .ok_or_else(|| bad("intrinsic_matrix list is not closed"))?
        + open;
    let values: Vec<f64> = text[open + 1..close]
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad("intrinsic_matrix holds a non-number"))?;
    let [fx, _, _, _, fy, _, cx, cy, _] = values[..] else {
        return Err(bad(&format!(
            "intrinsic_matrix has {} values, expected 9",
            values.len()
        )));
    };
    let k = Intrinsics::new(fx, fy, cx, cy);
    if !k.is_valid() {
        return Err(bad("intrinsic_matrix has non-positive focal lengths"));
    }
    Ok(k)
}

/// Parses a Redwood `trajectory.log` into camera-to-world matrices, by frame index.
pub fn read_trajectory(path: &Path) -> Result<Vec<(usize, crate::camera::Se3)>, ImportError> {
    let text = read_text(path)?;
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .collect();
    if !lines.len().is_multiple_of(5) {
        return Err(ImportError::Parse {
            path: path.to_path_buf(),
            line: lines.last().map_or(0, |l| l.0 + 1),
            detail: format!(
                "{} non-empty lines is not a whole number of 5-line poses",
                lines.len()
            ),
        });
    }
    let mut poses = Vec::new();
    for block in lines.chunks(5) {
        let err = |line: usize, d: String| ImportError::Parse {
            path: path.to_path_buf(),
            line: line + 1,
            detail: d,
        };
        let ids: Vec<&str> = block[0].1.split_whitespace().collect();
        let frame: usize = ids
            .get(2)
            .or(ids.first())
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| err(block[0].0, "expected `i i i+1`".into()))?;
        let mut m = [[0f64; 4]; 4];
        for (r, (ln, line)) in block[1..].iter().enumerate() {
            let vals: Vec<f64> = line
                .split_whitespace()
                .filter_map(|s| s.parse().ok())
                .collect();
            if vals.len() != 4 || vals.iter().any(|v| !v.is_finite()) {
                return Err(err(*ln, format!("expected 4 numbers, got `{line}`")));
            }
            m[r].copy_from_slice(&vals);
        }
        let pose = se3_from_rows(&m)
            .ok_or_else(|| err(block[1].0, "the matrix is not a rigid transform".into()))?;
        // Redwood numbers frames from the `i i i+1` line's first index.
        let index = ids.first().and_then(|s| s.parse().ok()).unwrap_or(frame);
        poses.push((index, pose));
    }
    Ok(poses)
}

/// Reads a Redwood/Open3D folder; `intrinsics` overrides the `camera_*.json`.
pub fn plan(
    dir: &Path,
    intrinsics: Option<Intrinsics>,
    fps: f64,
) -> Result<ImportPlan, ImportError> {
    let folder = |detail: String| ImportError::Folder {
        path: dir.to_path_buf(),
        detail,
    };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(folder(format!("--fps must be positive, got {fps}")));
    }
    let (color_dir, depth_dir) = (dir.join("color"), dir.join("depth"));
    if !color_dir.is_dir() || !depth_dir.is_dir() {
        return Err(folder(
            "not a Redwood folder: it needs color/ and depth/".to_string(),
        ));
    }
    let colors = sorted_files(&color_dir, &["jpg", "jpeg", "png"])?;
    let depths = sorted_files(&depth_dir, &["png"])?;
    if colors.is_empty() || colors.len() != depths.len() {
        return Err(folder(format!(
            "color/ has {} images and depth/ {}: they must pair one to one",
            colors.len(),
            depths.len()
        )));
    }
    let k = match intrinsics {
        Some(k) => k,
        None => {
            let json = sorted_files(dir, &["json"])?
                .into_iter()
                .find(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("camera"))
                })
                .ok_or_else(|| {
                    folder("no camera_*.json intrinsics: give --fx --fy --cx --cy".to_string())
                })?;
            read_intrinsics_json(&json)?
        }
    };
    let stamp = |i: usize| (i as f64 * 1e9 / fps).round() as u64;
    let mut items = Vec::new();
    for (i, (c, d)) in colors.iter().zip(&depths).enumerate() {
        items.push(ImportItem::Color {
            stamp_ns: stamp(i),
            path: c.clone(),
        });
        items.push(ImportItem::Depth {
            stamp_ns: stamp(i),
            path: d.clone(),
            format: DepthFile::Png16 {
                units_per_m: DEPTH_UNITS_PER_M,
            },
        });
    }
    let traj = dir.join("trajectory.log");
    if traj.is_file() {
        for (i, world_from_camera) in read_trajectory(&traj)? {
            if i < colors.len() {
                items.push(ImportItem::Pose {
                    stamp_ns: stamp(i),
                    world_from_camera,
                });
            }
        }
    }
    Ok(ImportPlan::new(dir, items, k))
}
