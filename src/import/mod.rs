//! Importers: folders of public RGB-D data sets (TUM RGB-D, MPI Sintel, Redwood/Open3D)
//! turned into logs of the input contract (ARCHITECTURE.md "Data contract"): colour `Image`,
//! depth `Image`, `CameraInfo`, and `/tf` camera poses when the folder has them.
//!
//! An importer parses the folder's index files into an [`ImportPlan`] (cheap, no pixels
//! loaded); [`write_plan`] then loads one image at a time and writes it.

pub mod redwood;
pub mod sintel;
pub mod tum;

use std::path::{Path, PathBuf};

use crate::camera::{Intrinsics, Se3};
use crate::frame::{ColorImage, DepthImage, Plane};
use crate::log::{LogError, LogWriter, OutputCompression};

/// Topic of the imported colour images (the RealSense ROS 2 name).
pub const COLOR_TOPIC: &str = "/camera/color/image_raw";
/// Topic of the imported depth images, registered to colour.
pub const DEPTH_TOPIC: &str = "/camera/aligned_depth_to_color/image_raw";
/// Topic of the camera info.
pub const CAMERA_INFO_TOPIC: &str = "/camera/color/camera_info";
/// Topic of the camera poses.
pub const TF_TOPIC: &str = "/tf";
/// Optical frame id of the imported camera.
pub const CAMERA_FRAME: &str = "camera_color_optical_frame";
/// Parent frame of the camera poses.
pub const WORLD_FRAME: &str = "world";

/// Why a folder could not be imported; each names the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A file could not be read.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        cause: std::io::Error,
    },
    /// A file's content is not what the format says.
    #[error("{}:{line}: {detail}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line, 0 when not line-oriented.
        line: usize,
        /// What is wrong.
        detail: String,
    },
    /// An image could not be decoded or has the wrong size.
    #[error("{}: {detail}", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The folder lacks what the format needs.
    #[error("{}: {detail}", path.display())]
    Folder {
        /// The folder.
        path: PathBuf,
        /// What is missing.
        detail: String,
    },
    /// Writing the log failed.
    #[error(transparent)]
    Log(#[from] LogError),
}

/// How depth is stored in the depth files of a data set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthFile {
    /// 16-bit PNG; metres = value / `units_per_m` (TUM 5000, Redwood 1000).
    Png16 {
        /// Stored units per metre.
        units_per_m: f32,
    },
    /// Sintel `.dpt` float32 depth.
    SintelDpt,
}

/// One thing to write, in stamp order.
#[derive(Clone, Debug)]
pub enum ImportItem {
    /// A colour image file.
    Color {
        /// Header stamp, nanoseconds.
        stamp_ns: u64,
        /// Image file.
        path: PathBuf,
    },
    /// A depth file.
    Depth {
        /// Header stamp, nanoseconds.
        stamp_ns: u64,
        /// Depth file.
        path: PathBuf,
        /// Its format.
        format: DepthFile,
    },
    /// A camera pose, world from camera.
    Pose {
        /// Stamp, nanoseconds.
        stamp_ns: u64,
        /// Maps camera coordinates into world coordinates.
        world_from_camera: Se3,
    },
}

impl ImportItem {
    fn stamp_ns(&self) -> u64 {
        match self {
            ImportItem::Color { stamp_ns, .. }
            | ImportItem::Depth { stamp_ns, .. }
            | ImportItem::Pose { stamp_ns, .. } => *stamp_ns,
        }
    }
}

/// Everything an importer found in a folder.
#[derive(Clone, Debug)]
pub struct ImportPlan {
    /// The folder.
    pub source: PathBuf,
    /// Items sorted by stamp (stable: colour before depth before pose at equal stamps).
    pub items: Vec<ImportItem>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl ImportPlan {
    /// Builds a plan, sorting `items` by stamp (stably).
    pub fn new(source: &Path, mut items: Vec<ImportItem>, intrinsics: Intrinsics) -> Self {
        items.sort_by_key(|i| i.stamp_ns());
        Self {
            source: source.to_path_buf(),
            items,
            intrinsics,
        }
    }

    /// Number of colour images.
    pub fn color_count(&self) -> usize {
        self.items
            .iter()
            .filter(|i| matches!(i, ImportItem::Color { .. }))
            .count()
    }
}

/// How depth is written to the log.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DepthEncoding {
    /// `16UC1` millimetres (RealSense's encoding; rounds to 1 mm, up to 65.5 m).
    #[default]
    U16Mm,
    /// `32FC1` metres (exact).
    F32M,
}

/// What [`write_plan`] wrote.
#[derive(Clone, Debug, Default)]
pub struct ImportSummary {
    /// Colour images written.
    pub color: usize,
    /// Depth images written.
    pub depth: usize,
    /// Poses written.
    pub poses: usize,
    /// Messages in the log.
    pub messages: u64,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ImportError + '_ {
    move |cause| ImportError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

/// Loads a colour image file (PNG, JPEG) as RGB8.
pub fn load_color(path: &Path) -> Result<ColorImage, ImportError> {
    let img = image::open(path).map_err(|e| ImportError::Image {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    Ok(crate::log::image::color_from_dynamic(img))
}

/// Loads a depth file in metres (invalid = 0).
pub fn load_depth(path: &Path, format: DepthFile) -> Result<DepthImage, ImportError> {
    match format {
        DepthFile::Png16 { units_per_m } => {
            let img = image::open(path).map_err(|e| ImportError::Image {
                path: path.to_path_buf(),
                detail: e.to_string(),
            })?;
            let image::DynamicImage::ImageLuma16(l) = img else {
                return Err(ImportError::Image {
                    path: path.to_path_buf(),
                    detail: format!(
                        "depth PNG must be 16-bit grey, this one is {:?}",
                        img.color()
                    ),
                });
            };
            let (w, h) = (l.width() as usize, l.height() as usize);
            let data = l
                .into_raw()
                .into_iter()
                .map(|v| f32::from(v) / units_per_m)
                .collect();
            Ok(Plane {
                width: w,
                height: h,
                data,
            })
        }
        DepthFile::SintelDpt => sintel::read_dpt(path),
    }
}

/// Writes a plan to `out`: each colour image with a `CameraInfo` at its stamp, each
/// depth image, each pose on `/tf`. `progress(done, total)` is called per item.
pub fn write_plan(
    plan: &ImportPlan,
    out: &Path,
    compression: OutputCompression,
    depth_encoding: DepthEncoding,
    mut progress: impl FnMut(usize, usize),
) -> Result<ImportSummary, ImportError> {
    let mut writer = LogWriter::create(out, compression)?;
    let result = write_items(plan, &mut writer, depth_encoding, &mut progress);
    match result {
        Ok(mut summary) => {
            summary.messages = writer.message_count();
            writer.finish()?;
            Ok(summary)
        }
        Err(e) => {
            writer.abandon();
            Err(e)
        }
    }
}

fn write_items(
    plan: &ImportPlan,
    writer: &mut LogWriter,
    depth_encoding: DepthEncoding,
    progress: &mut impl FnMut(usize, usize),
) -> Result<ImportSummary, ImportError> {
    let mut summary = ImportSummary::default();
    let mut size: Option<((usize, usize), PathBuf)> = None;
    let total = plan.items.len();
    let mut check_size = |w: usize, h: usize, path: &Path| -> Result<(), ImportError> {
        match &size {
            None => {
                size = Some(((w, h), path.to_path_buf()));
                Ok(())
            }
            Some(((sw, sh), first)) if (*sw, *sh) != (w, h) => Err(ImportError::Image {
                path: path.to_path_buf(),
                detail: format!("is {w}×{h}, but {} is {sw}×{sh}", first.display()),
            }),
            Some(_) => Ok(()),
        }
    };
    for (done, item) in plan.items.iter().enumerate() {
        match item {
            ImportItem::Color { stamp_ns, path } => {
                let color = load_color(path)?;
                check_size(color.width, color.height, path)?;
                writer.write_rgb8(COLOR_TOPIC, *stamp_ns, CAMERA_FRAME, &color)?;
                writer.write_camera_info(
                    CAMERA_INFO_TOPIC,
                    *stamp_ns,
                    CAMERA_FRAME,
                    (color.width, color.height),
                    &plan.intrinsics,
                )?;
                summary.color += 1;
            }
            ImportItem::Depth {
                stamp_ns,
                path,
                format,
            } => {
                let depth = load_depth(path, *format)?;
                check_size(depth.width, depth.height, path)?;
                match depth_encoding {
                    DepthEncoding::U16Mm => {
                        writer.write_depth_16uc1(DEPTH_TOPIC, *stamp_ns, CAMERA_FRAME, &depth)?
                    }
                    DepthEncoding::F32M => {
                        writer.write_depth_32fc1(DEPTH_TOPIC, *stamp_ns, CAMERA_FRAME, &depth)?
                    }
                }
                summary.depth += 1;
            }
            ImportItem::Pose {
                stamp_ns,
                world_from_camera,
            } => {
                writer.write_tf(
                    TF_TOPIC,
                    *stamp_ns,
                    WORLD_FRAME,
                    CAMERA_FRAME,
                    world_from_camera,
                )?;
                summary.poses += 1;
            }
        }
        progress(done + 1, total);
    }
    Ok(summary)
}

/// Reads a text file for an importer.
pub(crate) fn read_text(path: &Path) -> Result<String, ImportError> {
    std::fs::read_to_string(path).map_err(io_err(path))
}

/// Parses a decimal seconds stamp such as `1305031790.645155` into nanoseconds exactly.
pub fn parse_seconds_ns(text: &str) -> Option<u64> {
    let (int, frac) = text.split_once('.').unwrap_or((text, ""));
    if int.is_empty()
        || !int.bytes().all(|b| b.is_ascii_digit())
        || !frac.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let secs: u64 = int.parse().ok()?;
    let mut digits: String = frac.chars().take(9).collect();
    while digits.len() < 9 {
        digits.push('0');
    }
    let nanos: u64 = digits.parse().ok()?;
    secs.checked_mul(1_000_000_000)?.checked_add(nanos)
}

/// A rigid transform from a row-major 4×4 matrix, checking that its rotation part is
/// orthonormal (to 1e-4).
pub fn se3_from_rows(m: &[[f64; 4]; 4]) -> Option<Se3> {
    let r = nalgebra::Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let ortho = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if ortho.is_nan() || ortho >= 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 {
        return None;
    }
    let rot = nalgebra::UnitQuaternion::from_matrix(&r);
    Some(Se3::from_parts(
        nalgebra::Translation3::new(m[0][3], m[1][3], m[2][3]),
        rot,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_parse_exactly() {
        assert_eq!(
            parse_seconds_ns("1305031790.645155"),
            Some(1_305_031_790_645_155_000)
        );
        assert_eq!(parse_seconds_ns("12"), Some(12_000_000_000));
        assert_eq!(parse_seconds_ns("1.0000000019"), Some(1_000_000_001));
        for bad in ["", "a.1", "1.2.3", "-1.0", "1e9"] {
            assert_eq!(parse_seconds_ns(bad), None, "{bad}");
        }
    }

    #[test]
    fn se3_rejects_non_rotations() {
        let id = [
            [1.0, 0.0, 0.0, 1.0],
            [0.0, 1.0, 0.0, 2.0],
            [0.0, 0.0, 1.0, 3.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let t = se3_from_rows(&id).unwrap();
        assert_eq!(t.translation.vector, nalgebra::Vector3::new(1.0, 2.0, 3.0));
        let mut scaled = id;
        scaled[0][0] = 2.0;
        assert!(se3_from_rows(&scaled).is_none());
        let mut mirrored = id;
        mirrored[0][0] = -1.0;
        assert!(
            se3_from_rows(&mirrored).is_none(),
            "a reflection is not a rotation"
        );
    }
}
