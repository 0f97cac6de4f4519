//! MPI Sintel folders (Butler et al., ECCV 2012): `frame_XXXX.png` colour, `.dpt` depth
//! (float32 tag 202021.25, int32 width, int32 height, row-major float32 depths) and,
//! when present, `.cam` camera files (tag, 3×3 intrinsics and 3×4 world-to-camera
//! extrinsics, float64 row-major). Frames are stamped at `--fps` from frame number 0.

use std::path::{Path, PathBuf};

use super::{DepthFile, ImportError, ImportItem, ImportPlan};
use crate::camera::{Intrinsics, Se3};
use crate::frame::{sanitize_depth_m, DepthImage, Plane};

/// The tag that opens `.dpt`, `.cam` and `.flo` files.
pub const TAG: f32 = 202021.25;
/// Largest `.dpt` side accepted, pixels.
const MAX_SIDE: i32 = 16_384;

fn bad(path: &Path, detail: impl Into<String>) -> ImportError {
    ImportError::Parse {
        path: path.to_path_buf(),
        line: 0,
        detail: detail.into(),
    }
}

/// Reads a Sintel `.dpt` depth file (sizes checked against the file length before
/// anything is allocated).
pub fn read_dpt(path: &Path) -> Result<DepthImage, ImportError> {
    let bytes = std::fs::read(path).map_err(|cause| ImportError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    if bytes.len() < 12 {
        return Err(bad(
            path,
            format!("{} bytes is too short for a .dpt header", bytes.len()),
        ));
    }
    let tag = f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
    if tag != TAG {
        return Err(bad(
            path,
            format!("not a .dpt file (tag {tag}, expected {TAG})"),
        ));
    }
    let w = i32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]);
    let h = i32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if !(1..=MAX_SIDE).contains(&w) || !(1..=MAX_SIDE).contains(&h) {
        return Err(bad(path, format!("implausible size {w}×{h}")));
    }
    let (w, h) = (w as usize, h as usize);
    let need = 12 + w * h * 4;
    if bytes.len() != need {
        return Err(bad(
            path,
            format!("{w}×{h} needs {need} bytes, the file has {}", bytes.len()),
        ));
    }
    let data = bytes[12..]
        .chunks_exact(4)
        .map(|b| sanitize_depth_m(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
        .collect();
    Ok(Plane {
        width: w,
        height: h,
        data,
    })
}

/// A Sintel `.cam` file: intrinsics and `camera_from_world`.
pub fn read_cam(path: &Path) -> Result<(Intrinsics, Se3), ImportError> {
    let bytes = std::fs::read(path).map_err(|cause| ImportError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    if bytes.len() != 4 + 9 * 8 + 12 * 8 {
        return Err(bad(
            path,
            format!("a .cam file has 172 bytes, this one {}", bytes.len()),
        ));
    }
    if f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) != TAG {
        return Err(bad(path, "not a .cam file (bad tag)"));
    }
    let f = |i: usize| {
        let o = 4 + i * 8;
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[o..o + 8]);
        f64::from_le_bytes(b)
    };
    let k = Intrinsics::new(f(0), f(4), f(2), f(5));
    if !k.is_valid() {
        return Err(bad(path, "invalid intrinsics"));
    }
    let m = |r: usize, c: usize| f(9 + r * 4 + c);
    let rows = [
        [m(0, 0), m(0, 1), m(0, 2), m(0, 3)],
        [m(1, 0), m(1, 1), m(1, 2), m(1, 3)],
        [m(2, 0), m(2, 1), m(2, 2), m(2, 3)],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let camera_from_world = super::se3_from_rows(&rows)
        .ok_or_else(|| bad(path, "extrinsics are not a rigid transform"))?;
    Ok((k, camera_from_world))
}

fn frame_number(name: &str) -> Option<u64> {
    name.strip_prefix("frame_")?
        .strip_suffix(".png")?
        .parse()
        .ok()
}

/// Reads a Sintel folder. `intrinsics` is required when the frames have no `.cam`.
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
    let entries = std::fs::read_dir(dir).map_err(|cause| ImportError::Io {
        path: dir.to_path_buf(),
        cause,
    })?;
    let mut frames: Vec<(u64, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            frame_number(&name).map(|n| (n, e.path()))
        })
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(folder("not a Sintel folder: no frame_XXXX.png".to_string()));
    }
    let mut items = Vec::new();
    let mut k_from_cam = None;
    for (n, png) in &frames {
        let stamp_ns = (*n as f64 * 1e9 / fps).round() as u64;
        let dpt = png.with_extension("dpt");
        if !dpt.is_file() {
            return Err(folder(format!(
                "{} has no depth file {}",
                png.display(),
                dpt.display()
            )));
        }
        let cam = png.with_extension("cam");
        if cam.is_file() {
            let (k, camera_from_world) = read_cam(&cam)?;
            k_from_cam.get_or_insert(k);
            items.push(ImportItem::Pose {
                stamp_ns,
                world_from_camera: camera_from_world.inverse(),
            });
        }
        items.push(ImportItem::Color {
            stamp_ns,
            path: png.clone(),
        });
        items.push(ImportItem::Depth {
            stamp_ns,
            path: dpt,
            format: DepthFile::SintelDpt,
        });
    }
    let k = intrinsics.or(k_from_cam).ok_or_else(|| {
        folder("the frames have no .cam files: give the intrinsics with --fx --fy --cx --cy (market_5: 1120 1120 511.5 217.5)".to_string())
    })?;
    Ok(ImportPlan::new(dir, items, k))
}
