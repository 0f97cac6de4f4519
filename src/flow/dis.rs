//! DIS optical flow (Kroeger, Timofte, Dai, Van Gool, "Fast Optical Flow using Dense
//! Inverse Search", ECCV 2016, Algorithm 1), following OpenCV's `DISOpticalFlow`:
//! grayscale frames, an area-averaged image pyramid from the coarsest scale (chosen from
//! the image and patch size as OpenCV does) down to `finest_scale`, and on every scale
//! the inverse patch search (`patch_search.rs`), densification
//! (`densify.rs`) and variational refinement ([`super::variational`]); the flow
//! is carried between scales by bilinear upsampling and finally resized to the input
//! resolution.
//!
//! The presets are OpenCV's `DISOpticalFlow::create(PRESET_*)` (modules/video/src/
//! dis_flow.cpp): patch size 8 for all; ultrafast: finest scale 2, stride 4, 12
//! gradient-descent iterations, no refinement; fast: scale 2, stride 4, 16 iterations,
//! 5 refinement iterations; medium: scale 1, stride 3, 25 iterations, 5 refinement
//! iterations; refinement α = 20, δ = 5, γ = 10 (5 SOR iterations, ω = 1.6, ζ = 0.1,
//! ε = 0.01, see [`DIS_REFINEMENT_EPSILON`]) for all, mean normalisation and spatial
//! propagation on.

use std::fmt;
use std::str::FromStr;

use super::densify::densify;
use super::gray::{resize_area, resize_flow, to_gray, GrayImage, ScaleFrames};
use super::patch_search::{border_for, inverse_search, PatchGrid, SearchSettings};
use super::variational::{refine, VariationalParams};
use super::{FlowError, OpticalFlow};
use crate::frame::{ColorImage, FlowField, Plane};

/// ε of the refinement inside OpenCV's DIS. Its output matches ours exactly (to float
/// rounding) with ε = 0.01, not with the 0.001 a standalone `VariationalRefinement`
/// uses (measured with OpenCV 4.14 and 5.1, single scale, every term on and off).
pub const DIS_REFINEMENT_EPSILON: f32 = 0.01;

/// Largest accepted patch side, pixels.
const MAX_PATCH_SIZE: usize = 128;
/// Largest accepted finest scale (the frames are shrunk by 2^finest_scale).
const MAX_FINEST_SCALE: usize = 16;

/// OpenCV's three DIS presets, fastest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DisPreset {
    /// Quarter resolution, no variational refinement.
    Ultrafast,
    /// Quarter resolution with variational refinement.
    Fast,
    /// Half resolution, denser patches, more iterations, with refinement.
    Medium,
}

impl DisPreset {
    /// All presets, fastest first.
    pub const ALL: [DisPreset; 3] = [DisPreset::Ultrafast, DisPreset::Fast, DisPreset::Medium];

    /// The lower-case name (`"ultrafast"`, `"fast"`, `"medium"`).
    pub fn name(self) -> &'static str {
        match self {
            DisPreset::Ultrafast => "ultrafast",
            DisPreset::Fast => "fast",
            DisPreset::Medium => "medium",
        }
    }
}

impl fmt::Display for DisPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for DisPreset {
    type Err = FlowError;

    /// Parses `"ultrafast"`, `"fast"` or `"medium"` (ASCII case ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        DisPreset::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| FlowError::BadParameter {
                name: "preset",
                reason: format!("unknown DIS preset {s:?} (ultrafast, fast, medium)"),
            })
    }
}

/// Every parameter of DIS; [`DisParams::preset`] gives OpenCV's presets and `default()`
/// OpenCV's constructor values (equal to the fast preset).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DisParams {
    /// Patch side θps, pixels.
    pub patch_size: usize,
    /// Distance between patch origins, pixels (θov = 1 − stride / size).
    pub patch_stride: usize,
    /// Finest pyramid scale θf processed (0 = full resolution); the flow is upsampled
    /// from there.
    pub finest_scale: usize,
    /// Gradient-descent iterations per patch θit (split over the two propagation
    /// sweeps when spatial propagation is on).
    pub gradient_descent_iterations: usize,
    /// Compare patches after subtracting their means.
    pub use_mean_normalization: bool,
    /// Start each patch from the best of its own and its visited neighbours' flow.
    pub use_spatial_propagation: bool,
    /// Variational refinement on every scale (`fixed_point_iterations == 0`: none).
    pub variational: VariationalParams,
}

impl Default for DisParams {
    fn default() -> Self {
        Self::preset(DisPreset::Fast)
    }
}

impl DisParams {
    /// OpenCV's parameters for `preset`.
    pub fn preset(preset: DisPreset) -> Self {
        let (finest_scale, patch_stride, gradient_descent_iterations, refinement_iterations) =
            match preset {
                DisPreset::Ultrafast => (2, 4, 12, 0),
                DisPreset::Fast => (2, 4, 16, 5),
                DisPreset::Medium => (1, 3, 25, 5),
            };
        Self {
            patch_size: 8,
            patch_stride,
            finest_scale,
            gradient_descent_iterations,
            use_mean_normalization: true,
            use_spatial_propagation: true,
            variational: VariationalParams {
                fixed_point_iterations: refinement_iterations,
                epsilon: DIS_REFINEMENT_EPSILON,
                ..VariationalParams::default()
            },
        }
    }

    /// Checks every value is in its valid range.
    pub fn validate(&self) -> Result<(), FlowError> {
        let bad =
            |name: &'static str, reason: String| Err(FlowError::BadParameter { name, reason });
        if !(2..=MAX_PATCH_SIZE).contains(&self.patch_size) {
            return bad(
                "patch_size",
                format!("{} not in 2..={MAX_PATCH_SIZE}", self.patch_size),
            );
        }
        if !(1..=self.patch_size).contains(&self.patch_stride) {
            return bad(
                "patch_stride",
                format!("{} not in 1..=patch_size", self.patch_stride),
            );
        }
        if self.finest_scale > MAX_FINEST_SCALE {
            return bad(
                "finest_scale",
                format!("{} > {MAX_FINEST_SCALE}", self.finest_scale),
            );
        }
        self.variational.validate()
    }
}

/// From this many pixels up (640 × 480), [`DisOpticalFlow::auto`] uses its `large`
/// settings: the default pairs medium (half resolution) below with fast (quarter
/// resolution) from here, so the finest searched level stays near 320 × 240 or less, and
/// at 640 × 480 fast takes about a fifth of medium's time (docs/benchmarks.md, "Optical
/// flow presets").
pub const AUTO_LARGE_FROM_PIXELS: usize = 640 * 480;

/// The DIS method: one parameter set, or one for small and one for large images.
#[derive(Clone, Debug)]
pub struct DisOpticalFlow {
    small: DisParams,
    /// Settings for images of at least this many pixels, if they differ.
    large: Option<(usize, DisParams)>,
}

impl DisOpticalFlow {
    /// DIS with one of OpenCV's presets.
    pub fn new(preset: DisPreset) -> Self {
        Self {
            small: DisParams::preset(preset),
            large: None,
        }
    }

    /// DIS with custom parameters, checked.
    pub fn with_params(params: DisParams) -> Result<Self, FlowError> {
        params.validate()?;
        Ok(Self {
            small: params,
            large: None,
        })
    }

    /// DIS whose settings follow the image size: `small` below
    /// [`AUTO_LARGE_FROM_PIXELS`], `large` from there up (both checked). With OpenCV's
    /// medium and fast presets this is rigidflow's default, `--preset auto`.
    pub fn auto(small: DisParams, large: DisParams) -> Result<Self, FlowError> {
        small.validate()?;
        large.validate()?;
        Ok(Self {
            small,
            large: Some((AUTO_LARGE_FROM_PIXELS, large)),
        })
    }

    /// The parameters used for a `width` × `height` image.
    pub fn params_for(&self, width: usize, height: usize) -> &DisParams {
        match &self.large {
            Some((from, large)) if width.saturating_mul(height) >= *from => large,
            _ => &self.small,
        }
    }

    /// Forward flow of grayscale `gray0` towards `gray1` (what OpenCV's `calc` takes).
    pub fn compute_gray(
        &self,
        gray0: &Plane<u8>,
        gray1: &Plane<u8>,
    ) -> Result<FlowField, FlowError> {
        check_pair(
            (gray0.width, gray0.height, gray0.data.len()),
            (gray1.width, gray1.height, gray1.data.len()),
        )?;
        let (w, h) = (gray0.width, gray0.height);
        let p = self.params_for(w, h);
        let finest = p.finest_scale;
        let (fw, fh) = (w >> finest, h >> finest);
        if fw < p.patch_size || fh < p.patch_size {
            return Err(FlowError::ImageTooSmall {
                width: w,
                height: h,
                patch_size: p.patch_size,
                finest_scale: finest,
            });
        }
        let coarsest = coarsest_scale(w, h, p.patch_size).max(finest);
        let pyramid0 = pyramid(gray0, finest, coarsest);
        let pyramid1 = pyramid(gray1, finest, coarsest);
        let settings = SearchSettings {
            gradient_descent_iterations: p.gradient_descent_iterations,
            mean_normalization: p.use_mean_normalization,
            spatial_propagation: p.use_spatial_propagation,
        };
        let top = &pyramid0[coarsest - finest];
        let mut flow = vec![[0f32; 2]; top.width * top.height];
        for level in (0..=coarsest - finest).rev() {
            let (i0, i1) = (&pyramid0[level], &pyramid1[level]);
            let grid = PatchGrid::new(i0.width, i0.height, p.patch_size, p.patch_stride);
            let frames = ScaleFrames::new(i0, i1, border_for(p.patch_size));
            let sparse = inverse_search(i0, &frames, &flow, grid, settings);
            flow = densify(&frames, grid, &sparse);
            refine(i0, i1, &mut flow, &p.variational);
            if level > 0 {
                let next = &pyramid0[level - 1];
                flow = resize_flow(&flow, (i0.width, i0.height), (next.width, next.height), 2.0);
            }
        }
        let gain = (1u32 << finest) as f32;
        let data = resize_flow(&flow, (fw, fh), (w, h), gain);
        Ok(Plane {
            width: w,
            height: h,
            data,
        })
    }
}

impl OpticalFlow for DisOpticalFlow {
    fn compute(&self, frame0: &ColorImage, frame1: &ColorImage) -> Result<FlowField, FlowError> {
        check_pair(
            (frame0.width, frame0.height, frame0.data.len()),
            (frame1.width, frame1.height, frame1.data.len()),
        )?;
        self.compute_gray(&to_gray(frame0), &to_gray(frame1))
    }
}

/// Checks two planes given as (width, height, pixel count) are well-formed, non-empty
/// and of the same size.
fn check_pair(a: (usize, usize, usize), b: (usize, usize, usize)) -> Result<(), FlowError> {
    for (width, height, len) in [a, b] {
        if width.checked_mul(height) != Some(len) {
            return Err(FlowError::MalformedImage { width, height, len });
        }
    }
    if (a.0, a.1) != (b.0, b.1) {
        return Err(FlowError::SizeMismatch {
            width0: a.0,
            height0: a.1,
            width1: b.0,
            height1: b.1,
        });
    }
    if a.2 == 0 {
        return Err(FlowError::EmptyImage {
            width: a.0,
            height: a.1,
        });
    }
    Ok(())
}

/// OpenCV's coarsest scale: motions up to about a quarter of the image size, and no
/// scale smaller than one patch.
fn coarsest_scale(w: usize, h: usize, patch_size: usize) -> usize {
    // ln(x) / ln(2), as OpenCV writes it, so that the rounding matches too.
    let log2 = |x: f64| x.ln() / 2f64.ln();
    let by_motion = (log2(w.max(h) as f64 / (4.0 * patch_size as f64)) + 0.5) as i64;
    let by_patch = log2((w.min(h) / patch_size) as f64) as i64;
    by_motion.min(by_patch).max(0) as usize
}

/// Images at scales `finest..=coarsest` (index 0 = finest): area-averaged down from
/// `image` by 2^finest, then halved (rounding sizes down) per scale.
fn pyramid(image: &GrayImage, finest: usize, coarsest: usize) -> Vec<GrayImage> {
    let mut levels = Vec::with_capacity(coarsest - finest + 1);
    let first = resize_area(image, image.width >> finest, image.height >> finest);
    levels.push(first);
    for _ in finest..coarsest {
        let prev = &levels[levels.len() - 1];
        let next = resize_area(prev, prev.width / 2, prev.height / 2);
        levels.push(next);
    }
    levels
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::consistency::{occlusion_mask, DEFAULT_THRESHOLD_PX};
    use crate::flow::test_scenes::{Motion, Scene};

    /// EPE of a preset on a scene.
    fn preset_epe(preset: DisPreset, scene: &Scene) -> f32 {
        let flow = DisOpticalFlow::new(preset)
            .compute(&scene.frame0, &scene.frame1)
            .unwrap();
        scene.epe(&flow)
    }

    #[test]
    fn presets_are_opencvs() {
        // Proves the preset table is OpenCV's DISOpticalFlow::create values (checked
        // against OpenCV 5.1's getters too; see the module comment).
        let uf = DisParams::preset(DisPreset::Ultrafast);
        let f = DisParams::preset(DisPreset::Fast);
        let m = DisParams::preset(DisPreset::Medium);
        let row = |p: &DisParams| {
            (
                p.patch_size,
                p.patch_stride,
                p.finest_scale,
                p.gradient_descent_iterations,
                p.variational.fixed_point_iterations,
            )
        };
        assert_eq!(row(&uf), (8, 4, 2, 12, 0));
        assert_eq!(row(&f), (8, 4, 2, 16, 5));
        assert_eq!(row(&m), (8, 3, 1, 25, 5));
        for p in [uf, f, m] {
            let v = p.variational;
            assert_eq!((v.alpha, v.delta, v.gamma), (20.0, 5.0, 10.0));
            assert_eq!((v.sor_iterations, v.omega), (5, 1.6));
            assert_eq!((v.zeta, v.epsilon), (0.1, 0.01));
            assert!(p.use_mean_normalization && p.use_spatial_propagation);
        }
        assert_eq!(DisParams::default(), f);
    }

    #[test]
    fn presets_parse_from_their_names() {
        // Proves FromStr accepts the three names (case-insensitive) and round-trips
        // Display, and rejects anything else.
        for p in DisPreset::ALL {
            assert_eq!(p.to_string().parse::<DisPreset>().unwrap(), p);
        }
        assert_eq!("Medium".parse::<DisPreset>().unwrap(), DisPreset::Medium);
        assert!(matches!(
            "slow".parse::<DisPreset>(),
            Err(FlowError::BadParameter { name: "preset", .. })
        ));
    }

    #[test]
    fn the_size_rule_uses_the_large_settings_from_640_by_480_up() {
        // Proves `auto` switches at exactly AUTO_LARGE_FROM_PIXELS, that the flow it
        // computes is the chosen preset's, bit for bit, and that bad settings are refused.
        let medium = DisParams::preset(DisPreset::Medium);
        let fast = DisParams::preset(DisPreset::Fast);
        let auto = DisOpticalFlow::auto(medium, fast).unwrap();
        assert_eq!(auto.params_for(639, 480), &medium);
        assert_eq!(auto.params_for(320, 240), &medium);
        assert_eq!(auto.params_for(640, 480), &fast);
        assert_eq!(auto.params_for(1280, 720), &fast);
        // A small image with the small rule lowered to its size: the same flow as fast.
        let rule = DisOpticalFlow {
            large: Some((96 * 64, fast)),
            ..auto.clone()
        };
        let scene = Scene::new(96, 64, 5, Motion::Translation { du: 1.5, dv: -0.5 });
        let expect = DisOpticalFlow::new(DisPreset::Fast)
            .compute(&scene.frame0, &scene.frame1)
            .unwrap();
        let got = rule.compute(&scene.frame0, &scene.frame1).unwrap();
        assert_eq!(got, expect);
        let bad = DisParams {
            patch_stride: 0,
            ..fast
        };
        assert!(DisOpticalFlow::auto(medium, bad).is_err());
    }

    #[test]
    fn coarsest_scale_follows_opencv() {
        // Proves OpenCV's rule on a few sizes (640x480: 4; 1024x436: 5; 128x96: 2).
        assert_eq!(coarsest_scale(640, 480, 8), 4);
        assert_eq!(coarsest_scale(1024, 436, 8), 5);
        assert_eq!(coarsest_scale(128, 96, 8), 2);
        assert_eq!(coarsest_scale(8, 8, 8), 0);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        // Proves every invalid input is reported with the matching error.
        let dis = DisOpticalFlow::new(DisPreset::Fast);
        let a = ColorImage::filled(64, 48, [1, 2, 3]);
        let b = ColorImage::filled(48, 64, [1, 2, 3]);
        assert!(matches!(
            dis.compute(&a, &b),
            Err(FlowError::SizeMismatch { .. })
        ));
        let empty = ColorImage::filled(0, 0, [0, 0, 0]);
        assert!(matches!(
            dis.compute(&empty, &empty),
            Err(FlowError::EmptyImage { .. })
        ));
        let mut broken = a.clone();
        broken.data.pop();
        assert!(matches!(
            dis.compute(&broken, &a),
            Err(FlowError::MalformedImage { .. })
        ));
        let tiny = ColorImage::filled(20, 20, [0, 0, 0]);
        assert!(matches!(
            dis.compute(&tiny, &tiny),
            Err(FlowError::ImageTooSmall { .. })
        ));
        let base = DisParams::default();
        for params in [
            DisParams {
                patch_size: 1,
                ..base
            },
            DisParams {
                patch_stride: 0,
                ..base
            },
            DisParams {
                patch_stride: 9,
                ..base
            },
            DisParams {
                finest_scale: 40,
                ..base
            },
        ] {
            assert!(matches!(
                DisOpticalFlow::with_params(params),
                Err(FlowError::BadParameter { .. })
            ));
        }
    }

    #[test]
    fn odd_and_minimal_sizes_work_or_are_rejected() {
        // Proves no size makes it panic: odd, tall, minimal (exactly one patch at the
        // finest scale) and too-small frames give a finite flow or ImageTooSmall.
        for (w, h) in [(8, 8), (9, 8), (17, 9), (33, 70), (131, 97), (36, 31)] {
            let scene = Scene::new(w, h, 1, Motion::Translation { du: 0.7, dv: -0.4 });
            for finest_scale in [0, 1, 2] {
                let params = DisParams {
                    finest_scale,
                    ..DisParams::preset(DisPreset::Medium)
                };
                let dis = DisOpticalFlow::with_params(params).unwrap();
                match dis.compute(&scene.frame0, &scene.frame1) {
                    Ok(flow) => {
                        assert_eq!((flow.width, flow.height), (w, h));
                        assert!(flow
                            .data
                            .iter()
                            .all(|f| f[0].is_finite() && f[1].is_finite()));
                    }
                    Err(FlowError::ImageTooSmall { .. }) => {
                        assert!((w >> finest_scale) < 8 || (h >> finest_scale) < 8);
                    }
                    Err(e) => panic!("{w}x{h} scale {finest_scale}: {e}"),
                }
            }
        }
    }

    #[test]
    fn every_switch_and_patch_size_still_tracks_a_translation() {
        // Proves the non-default paths work: no mean normalisation, no spatial
        // propagation (one sweep), a patch size other than 8 (generic kernel) and
        // full resolution all recover a (2.5, 1.5) px translation (zero-flow EPE 2.9;
        // measured 0.067, 0.085, 0.062, 0.018; bound 0.12).
        let scene = Scene::new(128, 96, 6, Motion::Translation { du: 2.5, dv: 1.5 });
        let base = DisParams::preset(DisPreset::Fast);
        for params in [
            DisParams {
                use_mean_normalization: false,
                ..base
            },
            DisParams {
                use_spatial_propagation: false,
                gradient_descent_iterations: 32,
                ..base
            },
            DisParams {
                patch_size: 12,
                patch_stride: 5,
                ..base
            },
            DisParams {
                finest_scale: 0,
                ..base
            },
        ] {
            let flow = DisOpticalFlow::with_params(params)
                .unwrap()
                .compute(&scene.frame0, &scene.frame1)
                .unwrap();
            let epe = scene.epe(&flow);
            assert!(epe < 0.12, "{params:?}: EPE {epe}");
        }
    }

    #[test]
    fn identical_frames_give_zero_flow() {
        // Proves no spurious motion: the flow of a frame to itself is exactly zero.
        let scene = Scene::new(96, 64, 2, Motion::Translation { du: 0.0, dv: 0.0 });
        for preset in DisPreset::ALL {
            let flow = DisOpticalFlow::new(preset)
                .compute(&scene.frame0, &scene.frame0)
                .unwrap();
            let max = flow
                .data
                .iter()
                .map(|f| f[0].abs().max(f[1].abs()))
                .fold(0.0, f32::max);
            assert!(max < 1e-3, "{preset}: {max}");
        }
    }

    #[test]
    fn measured_epe_bounds_per_preset() {
        // Proves each preset recovers known analytic motions of a procedural texture at
        // 128x96. Bounds are the measured EPE plus ~40%, far below the EPE of a zero
        // flow (the motion magnitude: 4.7, 0.5 and ~2.7 px), so a broken search,
        // pyramid, densification or refinement fails them.
        let cases: [(&str, Motion, [f32; 3]); 3] = [
            // Measured (ultrafast, fast, medium): 0.104, 0.074, 0.033.
            (
                "translation (4.0, -2.5)",
                Motion::Translation { du: 4.0, dv: -2.5 },
                [0.15, 0.11, 0.05],
            ),
            // Measured: 0.059, 0.103, 0.054 (OpenCV's refinement adds a little error to
            // an already sub-pixel-accurate search here; OpenCV's output is the same).
            (
                "sub-pixel (0.4, 0.3)",
                Motion::Translation { du: 0.4, dv: 0.3 },
                [0.085, 0.15, 0.08],
            ),
            (
                "rotation 3 deg + zoom 1.04",
                Motion::RotationZoom {
                    angle_deg: 3.0,
                    zoom: 1.04,
                },
                // Measured: 0.570, 0.354, 0.117.
                [0.8, 0.5, 0.17],
            ),
        ];
        for (name, motion, bounds) in cases {
            let scene = Scene::new(128, 96, 7, motion);
            for (preset, bound) in DisPreset::ALL.into_iter().zip(bounds) {
                let epe = preset_epe(preset, &scene);
                eprintln!("{name} {preset}: EPE {epe:.4} (bound {bound})");
                assert!(epe < bound, "{name} {preset}: EPE {epe} >= {bound}");
            }
        }
    }

    #[test]
    fn a_large_translation_is_found_through_the_pyramid() {
        // Proves the coarse-to-fine pyramid: a (20, -6) px translation (2.6 patch
        // sizes) is recovered at 256x192, where the presets run two or three scales
        // (measured EPE 0.097, 0.062, 0.013; bounds +40%). At 128x96 ultrafast has a
        // single scale, which cannot reach it (measured EPE 2.99 px): the coarser scale
        // is what finds the motion.
        let scene = Scene::new(256, 192, 11, Motion::Translation { du: 20.0, dv: -6.0 });
        for (preset, bound) in DisPreset::ALL.into_iter().zip([0.14, 0.09, 0.02]) {
            let epe = preset_epe(preset, &scene);
            assert!(epe < bound, "{preset}: EPE {epe} >= {bound}");
        }
        let small = Scene::new(128, 96, 11, Motion::Translation { du: 20.0, dv: -6.0 });
        let single_scale = preset_epe(DisPreset::Ultrafast, &small);
        assert!(single_scale > 1.5, "single scale EPE {single_scale}");
    }

    #[test]
    fn medium_is_at_least_as_accurate_as_ultrafast_on_a_warped_scene() {
        // Proves the preset ordering on a non-translational motion (rotation + zoom):
        // denser patches, more iterations and the refinement must not lose accuracy.
        for seed in [3, 8] {
            let scene = Scene::new(
                128,
                96,
                seed,
                Motion::RotationZoom {
                    angle_deg: -4.0,
                    zoom: 0.97,
                },
            );
            // Measured (seed 3 / 8): ultrafast 0.73 / 0.71, fast 0.52 / 0.44, medium
            // 0.16 / 0.15.
            let uf = preset_epe(DisPreset::Ultrafast, &scene);
            let fast = preset_epe(DisPreset::Fast, &scene);
            let medium = preset_epe(DisPreset::Medium, &scene);
            assert!(
                medium <= uf,
                "seed {seed}: medium {medium} > ultrafast {uf}"
            );
            assert!(fast <= uf, "seed {seed}: fast {fast} > ultrafast {uf}");
        }
    }

    #[test]
    fn backward_flow_is_consistent_with_forward_flow() {
        // Proves forward and backward flow agree: for a pure translation every pixel
        // whose target is inside the frame is visible in both, and the paper's 0.75 px
        // round-trip test must accept nearly all of them (measured 98.8%, 98.1%, 99.0%
        // for ultrafast, fast, medium; bound 96%, i.e. 2x the measured failures).
        let (w, h) = (128, 96);
        let scene = Scene::new(w, h, 4, Motion::Translation { du: 3.0, dv: 2.0 });
        for preset in DisPreset::ALL {
            let dis = DisOpticalFlow::new(preset);
            let (fwd, bwd) =
                crate::flow::forward_backward(&dis, &scene.frame0, &scene.frame1).unwrap();
            let occ = occlusion_mask(&fwd, &bwd, DEFAULT_THRESHOLD_PX);
            let (mut inside, mut consistent) = (0usize, 0usize);
            for y in 0..h - 2 {
                for x in 0..w - 3 {
                    inside += 1;
                    consistent += usize::from(*occ.at(x, y) == 0);
                }
            }
            let ratio = consistent as f32 / inside as f32;
            assert!(ratio > 0.96, "{preset}: {:.1}% consistent", 100.0 * ratio);
        }
    }

    #[test]
    fn results_are_bit_identical_with_one_and_two_threads() {
        // Proves determinism: the same frames give the same bits in a 1-thread and a
        // 2-thread rayon pool (the sequential and the parallel code paths), and on a
        // repeated run.
        let scene = Scene::new(
            160,
            120,
            9,
            Motion::RotationZoom {
                angle_deg: 2.0,
                zoom: 1.02,
            },
        );
        for preset in DisPreset::ALL {
            let dis = DisOpticalFlow::new(preset);
            let run = |threads: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap()
                    .install(|| dis.compute(&scene.frame0, &scene.frame1).unwrap())
            };
            let bits = |f: &FlowField| -> Vec<u32> {
                f.data
                    .iter()
                    .flat_map(|v| [v[0].to_bits(), v[1].to_bits()])
                    .collect()
            };
            let one = bits(&run(1));
            assert_eq!(one, bits(&run(2)), "{preset}: 1 vs 2 threads");
            assert_eq!(one, bits(&run(2)), "{preset}: repeated 2-thread run");
        }
    }
}
