//! Optical flow (the flow stage of ARCHITECTURE.md "The pipeline").
//!
//! The paper's framework is "not tied to any particular algorithm" (Lv et al., ECCV 2018,
//! section 4): every method implements [`OpticalFlow`]. The default method is DIS
//! (Kroeger et al., "Fast Optical Flow using Dense Inverse Search", ECCV 2016) with its
//! variational refinement, following OpenCV's `DISOpticalFlow` ([`dis`],
//! [`variational`]). Beside it: forward-backward consistency (paper section 4.2,
//! [`consistency`]), Middlebury `.flo` I/O ([`flo`]), the Middlebury colour coding
//! ([`color_wheel`]) and the ground truth a log carries as a flow source
//! ([`ground_truth`]).

pub mod color_wheel;
pub mod consistency;
mod densify;
pub mod dis;
pub mod flo;
pub(crate) mod gray;
pub mod ground_truth;
mod par;
mod patch_search;
mod simd;
#[cfg(test)]
mod test_scenes;
pub mod variational;

pub use color_wheel::flow_to_color;
pub use dis::{DisOpticalFlow, DisParams, DisPreset};
pub use flo::{read_flo, write_flo};
pub use variational::VariationalParams;

use crate::frame::{ColorImage, FlowField, RgbdFrame};

/// A dense optical-flow method: two colour frames in, the forward flow of `frame0` out.
///
/// The flow at pixel `(x, y)` of `frame0` is `(du, dv)` in pixels, so that the pixel is
/// seen at `(x + du, y + dv)` in `frame1`. Object safe, so the pipeline can hold a
/// `Box<dyn OpticalFlow>` and share it between threads.
pub trait OpticalFlow: Send + Sync {
    /// Dense forward flow of `frame0` towards `frame1` (same size as the frames).
    fn compute(&self, frame0: &ColorImage, frame1: &ColorImage) -> Result<FlowField, FlowError>;
}

/// Why a flow computation or a flow file operation failed.
#[derive(Debug, thiserror::Error)]
pub enum FlowError {
    /// The two frames do not have the same size.
    #[error("frame sizes differ: {width0}x{height0} vs {width1}x{height1}")]
    SizeMismatch {
        /// Columns of the first frame.
        width0: usize,
        /// Rows of the first frame.
        height0: usize,
        /// Columns of the second frame.
        width1: usize,
        /// Rows of the second frame.
        height1: usize,
    },
    /// A frame (or flow field) has no pixels.
    #[error("empty image ({width}x{height})")]
    EmptyImage {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// A plane whose pixel buffer does not hold `width * height` pixels.
    #[error("malformed image: {width}x{height} with {len} pixels")]
    MalformedImage {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Pixels actually held.
        len: usize,
    },
    /// The frames are too small for the patch size at the finest pyramid scale.
    #[error(
        "image {width}x{height} is too small for {patch_size}-pixel patches at scale {finest_scale}"
    )]
    ImageTooSmall {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Patch side, pixels.
        patch_size: usize,
        /// Finest pyramid scale (0 = full resolution).
        finest_scale: usize,
    },
    /// A parameter outside its valid range, or an unknown preset name.
    #[error("bad parameter {name}: {reason}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A `.flo` stream that is not a valid Middlebury flow file.
    #[error("invalid .flo data: {0}")]
    InvalidFlo(String),
    /// Reading or writing a stream failed.
    #[error("flow I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A flow source other than a method (the ground truth of a log) could not deliver.
    #[error("{0}")]
    Source(String),
}

/// Where the pipeline gets a pair's flow from: any [`OpticalFlow`] method, computed
/// from the colour images in both directions, or the ground truth a log carries
/// ([`ground_truth::GroundTruthFlow`]), which needs the frames' stamps — hence frames,
/// not images, in and `&mut self` for sources that read as they go.
pub trait PairFlow: Send {
    /// Forward (t → t+1) and backward (t+1 → t) flow of the pair.
    fn pair_flow(
        &mut self,
        frame0: &RgbdFrame,
        frame1: &RgbdFrame,
    ) -> Result<(FlowField, FlowField), FlowError>;
}

impl<T: OpticalFlow> PairFlow for T {
    fn pair_flow(
        &mut self,
        frame0: &RgbdFrame,
        frame1: &RgbdFrame,
    ) -> Result<(FlowField, FlowField), FlowError> {
        forward_backward(self, &frame0.color, &frame1.color)
    }
}

/// Forward flow (`frame0` → `frame1`) and backward flow (`frame1` → `frame0`) of a pair,
/// the two computed in parallel with `rayon::join` (the input of the paper's
/// forward-backward occlusion test, section 4.2).
pub fn forward_backward(
    flow: &dyn OpticalFlow,
    frame0: &ColorImage,
    frame1: &ColorImage,
) -> Result<(FlowField, FlowField), FlowError> {
    let (forward, backward) = rayon::join(
        || flow.compute(frame0, frame1),
        || flow.compute(frame1, frame0),
    );
    Ok((forward?, backward?))
}

#[cfg(test)]
mod tests {
    use super::test_scenes::{epe_inside, Motion, Scene};
    use super::*;

    #[test]
    fn the_trait_is_object_safe_and_shareable() {
        // Proves that `dyn OpticalFlow` can be boxed and sent to other threads.
        fn assert_send_sync<T: Send + Sync + ?Sized>() {}
        assert_send_sync::<dyn OpticalFlow>();
        let boxed: Box<dyn OpticalFlow> = Box::new(DisOpticalFlow::new(DisPreset::Ultrafast));
        let scene = Scene::new(64, 48, 1, Motion::Translation { du: 1.0, dv: 0.0 });
        assert!(boxed.compute(&scene.frame0, &scene.frame1).is_ok());
    }

    #[test]
    fn forward_backward_equals_the_two_single_computations() {
        // Proves the parallel helper computes exactly (bit for bit) the forward flow and
        // the flow of the swapped pair, in that order.
        let dis = DisOpticalFlow::new(DisPreset::Fast);
        let scene = Scene::new(96, 64, 3, Motion::Translation { du: 2.5, dv: -1.0 });
        let (fwd, bwd) = forward_backward(&dis, &scene.frame0, &scene.frame1).unwrap();
        assert_eq!(fwd, dis.compute(&scene.frame0, &scene.frame1).unwrap());
        assert_eq!(bwd, dis.compute(&scene.frame1, &scene.frame0).unwrap());
        // And the backward flow really points back: its EPE against -(du, dv) is small.
        let back_gt = FlowField::filled(96, 64, [-2.5, 1.0]);
        assert!(epe_inside(&bwd, &back_gt) < 0.3);
    }

    #[test]
    fn forward_backward_passes_errors_through() {
        // Proves a size mismatch in either direction is reported, not swallowed.
        let dis = DisOpticalFlow::new(DisPreset::Ultrafast);
        let a = ColorImage::filled(64, 48, [0, 0, 0]);
        let b = ColorImage::filled(64, 40, [0, 0, 0]);
        assert!(matches!(
            forward_backward(&dis, &a, &b),
            Err(FlowError::SizeMismatch { .. })
        ));
    }
}
