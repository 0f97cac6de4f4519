//! TUM RGB-D folders (Sturm et al., IROS 2012): `rgb.txt` and `depth.txt` list
//! `timestamp filename` lines, depth PNGs hold metres × 5000, and an optional
//! `groundtruth.txt` holds `timestamp tx ty tz qx qy qz qw` camera poses in the world.

use std::path::Path;

use super::{parse_seconds_ns, read_text, DepthFile, ImportError, ImportItem, ImportPlan};
use crate::camera::{Intrinsics, Se3};

/// Intrinsics of TUM's freiburg1 Kinect (the data set's published calibration).
pub const FR1_INTRINSICS: Intrinsics = Intrinsics {
    fx: 517.3,
    fy: 516.5,
    cx: 318.6,
    cy: 255.3,
};

/// Depth PNG units per metre in TUM RGB-D.
pub const DEPTH_UNITS_PER_M: f32 = 5000.0;

fn data_lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>, ImportError> {
    let text = read_text(path)?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split_whitespace().map(str::to_string).collect()))
        .collect())
}

fn list(dir: &Path, name: &str) -> Result<Vec<(u64, std::path::PathBuf)>, ImportError> {
    let path = dir.join(name);
    let mut out = Vec::new();
    for (line, fields) in data_lines(&path)? {
        let parse = |detail: String| ImportError::Parse {
            path: path.clone(),
            line,
            detail,
        };
        let [stamp, file] = fields.as_slice() else {
            return Err(parse(format!(
                "expected `timestamp filename`, got {} fields",
                fields.len()
            )));
        };
        let stamp_ns =
            parse_seconds_ns(stamp).ok_or_else(|| parse(format!("bad timestamp `{stamp}`")))?;
        let file_path = dir.join(file);
        if !file_path.is_file() {
            return Err(parse(format!("{} does not exist", file_path.display())));
        }
        out.push((stamp_ns, file_path));
    }
    if out.is_empty() {
        return Err(ImportError::Parse {
            path,
            line: 0,
            detail: "lists no images".to_string(),
        });
    }
    Ok(out)
}

/// Reads a TUM RGB-D folder into a plan, with `intrinsics` (use [`FR1_INTRINSICS`] for
/// freiburg1 sequences).
pub fn plan(dir: &Path, intrinsics: Intrinsics) -> Result<ImportPlan, ImportError> {
    for f in ["rgb.txt", "depth.txt"] {
        if !dir.join(f).is_file() {
            return Err(ImportError::Folder {
                path: dir.to_path_buf(),
                detail: format!("not a TUM RGB-D folder: it has no {f}"),
            });
        }
    }
    let mut items = Vec::new();
    for (stamp_ns, path) in list(dir, "rgb.txt")? {
        items.push(ImportItem::Color { stamp_ns, path });
    }
    for (stamp_ns, path) in list(dir, "depth.txt")? {
        items.push(ImportItem::Depth {
            stamp_ns,
            path,
            format: DepthFile::Png16 {
                units_per_m: DEPTH_UNITS_PER_M,
            },
        });
    }
    let gt = dir.join("groundtruth.txt");
    if gt.is_file() {
        for (line, fields) in data_lines(&gt)? {
            let parse = |detail: String| ImportError::Parse {
                path: gt.clone(),
                line,
                detail,
            };
            if fields.len() != 8 {
                return Err(parse(format!(
                    "expected `timestamp tx ty tz qx qy qz qw`, got {} fields",
                    fields.len()
                )));
            }
            let stamp_ns = parse_seconds_ns(&fields[0])
                .ok_or_else(|| parse(format!("bad timestamp `{}`", fields[0])))?;
            let mut v = [0f64; 7];
            for (slot, f) in v.iter_mut().zip(&fields[1..]) {
                *slot = f
                    .parse()
                    .ok()
                    .filter(|x: &f64| x.is_finite())
                    .ok_or_else(|| parse(format!("bad number `{f}`")))?;
            }
            let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
            if (q.norm() - 1.0).abs() > 1e-2 {
                return Err(parse(format!("quaternion has norm {:.4}, not 1", q.norm())));
            }
            let world_from_camera = Se3::from_parts(
                nalgebra::Translation3::new(v[0], v[1], v[2]),
                nalgebra::UnitQuaternion::from_quaternion(q),
            );
            items.push(ImportItem::Pose {
                stamp_ns,
                world_from_camera,
            });
        }
    }
    Ok(ImportPlan::new(dir, items, intrinsics))
}
