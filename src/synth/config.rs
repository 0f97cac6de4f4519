//! What to generate: the preset (the paper's non-rigid buckets, section 6.1), the seed,
//! the image size and intrinsics, the frame rate and the sensor options, and the errors
//! the generator reports for a configuration it cannot honour.

use std::fmt;
use std::str::FromStr;

use crate::camera::Intrinsics;

/// How much of the image independently moving things cover on average; the buckets of
/// the paper's evaluation split (section 6.1: "NR region < 10 %, 10-40 %, > 40 %").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SynthPreset {
    /// Fewer than 10 % of the pixels non-rigid on average.
    Low,
    /// Between 10 % and 40 % of the pixels non-rigid on average.
    Mid,
    /// More than 40 % of the pixels non-rigid on average.
    High,
}

impl SynthPreset {
    /// All presets, low to high.
    pub const ALL: [SynthPreset; 3] = [SynthPreset::Low, SynthPreset::Mid, SynthPreset::High];

    /// The bucket of the mean non-rigid pixel fraction this preset promises,
    /// `[lower, upper)` as fractions of the image.
    pub fn non_rigid_bucket(self) -> (f64, f64) {
        match self {
            SynthPreset::Low => (0.0, 0.10),
            SynthPreset::Mid => (0.10, 0.40),
            SynthPreset::High => (0.40, 1.0),
        }
    }

    /// The lower-case name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SynthPreset::Low => "low",
            SynthPreset::Mid => "mid",
            SynthPreset::High => "high",
        }
    }
}

impl fmt::Display for SynthPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SynthPreset {
    type Err = SynthError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "low" => Ok(SynthPreset::Low),
            "mid" | "medium" => Ok(SynthPreset::Mid),
            "high" => Ok(SynthPreset::High),
            _ => Err(SynthError::UnknownPreset(s.to_string())),
        }
    }
}

/// Everything that determines a synthetic sequence: equal configurations give
/// bit-identical sequences.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// Non-rigid bucket.
    pub preset: SynthPreset,
    /// Seed of every random choice (scene, trajectory, movers, sensor noise).
    pub seed: u64,
    /// Number of frames (pairs are `frames - 1`).
    pub frames: usize,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Pinhole intrinsics of the rendered camera.
    pub intrinsics: Intrinsics,
    /// Frame rate; motions are defined in seconds, so a lower rate means larger motion
    /// per frame (like the paper's "keyframe n" subsampling).
    pub fps: f64,
    /// When true, `depth_m` of each frame follows a Kinect/RealSense-like sensor model
    /// (axial noise and disparity quantisation growing with depth², holes at range
    /// limits, grazing angles, projector shadows and edges); `depth_exact_m` stays
    /// exact either way.
    pub depth_noise: bool,
    /// Probability that a pair keeps the camera pose identical (the camera pauses while
    /// the movers go on); the paper trains with 20 % such pairs (section 4.1).
    pub static_camera_fraction: f64,
    /// What of a real recording the sequence also imitates (all off by default: the
    /// held-out sequences of models/README.md are rendered without).
    pub realism: Realism,
}

/// Traits of real RGB-D recordings the generator can add on top of its rooms (each
/// drawn from a random stream of its own, so switching one on leaves every other
/// random choice of the sequence as it was).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Realism {
    /// Static furniture between the camera and the room: a desk with things on it,
    /// low cabinets, chairs and boxes 0.8-2.5 m from the camera, so near does not mean
    /// moving (real rooms are seen at about 1.3 m, `synth`'s walls at about 3 m).
    pub near_structure: bool,
    /// A hand-held camera that turns and sways: up to about 4° and 5 cm a frame at
    /// 30 frames/s (TUM fr1 turns 2.5-3.4° a frame), on top of the slow path.
    pub handheld_turns: bool,
    /// Colour of a consumer camera: auto exposure and white balance that drift between
    /// frames, vignetting and sensor noise.
    pub sensor_colour: bool,
}

impl Realism {
    /// Every trait on.
    pub const ALL: Realism = Realism {
        near_structure: true,
        handheld_turns: true,
        sensor_colour: true,
    };
}

/// Smallest image side the renderer accepts.
pub const MIN_SIDE: usize = 8;
/// Largest image side the renderer accepts.
pub const MAX_SIDE: usize = 8192;
/// Largest number of frames of one sequence.
pub const MAX_FRAMES: usize = 1_000_000;

impl SynthConfig {
    /// Defaults for everything but the preset, seed and length: 320×240, the Kinect-like
    /// intrinsics 525/525/319.5/239.5 scaled to that size, 30 frames/s, exact depth and
    /// a camera that always moves.
    pub fn new(preset: SynthPreset, seed: u64, frames: usize) -> Self {
        let (width, height) = (320, 240);
        Self {
            preset,
            seed,
            frames,
            width,
            height,
            intrinsics: Self::default_intrinsics(width, height),
            fps: 30.0,
            depth_noise: false,
            static_camera_fraction: 0.0,
            realism: Realism::default(),
        }
    }

    /// The default intrinsics at `width × height`: a 640×480 Kinect-like camera
    /// (fx = fy = 525, principal point at the centre) scaled to that size.
    pub fn default_intrinsics(width: usize, height: usize) -> Intrinsics {
        Intrinsics::new(525.0, 525.0, 319.5, 239.5)
            .scaled(width as f64 / 640.0, height as f64 / 480.0)
    }

    /// This configuration at another size, with the default intrinsics of that size.
    pub fn with_size(mut self, width: usize, height: usize) -> Self {
        self.width = width;
        self.height = height;
        self.intrinsics = Self::default_intrinsics(width, height);
        self
    }

    /// Checks every field; the generator calls this before it builds anything.
    pub fn validate(&self) -> Result<(), SynthError> {
        let side_ok = |s: usize| (MIN_SIDE..=MAX_SIDE).contains(&s);
        if !side_ok(self.width) || !side_ok(self.height) {
            return Err(SynthError::InvalidSize {
                width: self.width,
                height: self.height,
            });
        }
        if !self.intrinsics.is_valid() {
            return Err(SynthError::InvalidIntrinsics);
        }
        if self.frames == 0 || self.frames > MAX_FRAMES {
            return Err(SynthError::InvalidFrameCount(self.frames));
        }
        if !(self.fps.is_finite() && self.fps >= 0.1 && self.fps <= 10_000.0) {
            return Err(SynthError::InvalidFps(self.fps));
        }
        if !(0.0..=1.0).contains(&self.static_camera_fraction) {
            return Err(SynthError::InvalidFraction(self.static_camera_fraction));
        }
        Ok(())
    }
}

/// Why the generator refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SynthError {
    /// The preset name is not low, mid or high.
    #[error("unknown synth preset {0:?} (expected low, mid or high)")]
    UnknownPreset(String),
    /// Image sides outside `MIN_SIDE..=MAX_SIDE`.
    #[error("image size {width}x{height} outside {MIN_SIDE}..={MAX_SIDE} pixels per side")]
    InvalidSize {
        /// Requested width.
        width: usize,
        /// Requested height.
        height: usize,
    },
    /// Focal lengths not positive or a parameter not finite.
    #[error("intrinsics must be finite with positive focal lengths")]
    InvalidIntrinsics,
    /// Zero frames or more than `MAX_FRAMES`.
    #[error("frame count {0} outside 1..={MAX_FRAMES}")]
    InvalidFrameCount(usize),
    /// Frame rate not finite or outside 0.1..=10000.
    #[error("frame rate {0} outside 0.1..=10000 frames/s")]
    InvalidFps(f64),
    /// A fraction outside [0, 1].
    #[error("static camera fraction {0} outside [0, 1]")]
    InvalidFraction(f64),
    /// A frame index past the end of the sequence.
    #[error("frame {index} out of range for a sequence of {frames} frames")]
    FrameOutOfRange {
        /// Requested index.
        index: usize,
        /// Frames in the sequence.
        frames: usize,
    },
    /// Two views that are not consecutive frames of the same sequence.
    #[error("views {first} and {second} are not consecutive frames of this sequence")]
    NotAPair {
        /// Index of the first view.
        first: usize,
        /// Index of the second view.
        second: usize,
    },
    /// Planes handed to the preview differ in size from the frame.
    #[error("plane of {got_width}x{got_height} where {width}x{height} was expected")]
    PlaneSizeMismatch {
        /// Expected width.
        width: usize,
        /// Expected height.
        height: usize,
        /// Width found.
        got_width: usize,
        /// Height found.
        got_height: usize,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_print_their_names() {
        // Proves the CLI spelling round-trips and unknown names are an error, not a panic.
        for p in SynthPreset::ALL {
            assert_eq!(p.name().parse::<SynthPreset>(), Ok(p));
        }
        assert_eq!("HIGH".parse::<SynthPreset>(), Ok(SynthPreset::High));
        assert!(matches!(
            "extreme".parse::<SynthPreset>(),
            Err(SynthError::UnknownPreset(_))
        ));
    }

    #[test]
    fn defaults_are_the_scaled_kinect_camera_and_bad_fields_are_refused() {
        // Proves the documented defaults and that validate() rejects each bad field.
        let c = SynthConfig::new(SynthPreset::Mid, 1, 10);
        assert_eq!((c.width, c.height), (320, 240));
        assert!((c.intrinsics.fx - 262.5).abs() < 1e-12 && (c.intrinsics.cx - 159.5).abs() < 1e-12);
        assert!(c.validate().is_ok());
        assert!(c.clone().with_size(4, 240).validate().is_err());
        assert!(SynthConfig {
            frames: 0,
            ..c.clone()
        }
        .validate()
        .is_err());
        assert!(SynthConfig {
            fps: f64::NAN,
            ..c.clone()
        }
        .validate()
        .is_err());
        assert!(SynthConfig {
            static_camera_fraction: 1.5,
            ..c.clone()
        }
        .validate()
        .is_err());
        let bad_k = Intrinsics::new(-1.0, 1.0, 0.0, 0.0);
        assert!(SynthConfig {
            intrinsics: bad_k,
            ..c
        }
        .validate()
        .is_err());
    }
}
