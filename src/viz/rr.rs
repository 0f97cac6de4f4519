//! The Rerun SDK under one short name: `re_sdk` (recording streams, sinks, blueprints,
//! spawning a viewer) and the archetypes, components and datatypes of `re_sdk_types`
//! that `viz/` logs. The `rerun` crate re-exports the same items; the tool depends on
//! the two crates it uses instead, which builds about 50 fewer crates (Cargo.toml).

pub use re_sdk::*;
pub use re_sdk_types::archetypes::{
    AnnotationContext, Arrows3D, DepthImage, EncodedImage, Image, LineStrips3D, Pinhole, Points3D,
    Scalars, SegmentationImage, Transform3D, ViewCoordinates,
};
pub use re_sdk_types::components::{self, Color, MediaType};
pub use re_sdk_types::datatypes::{ChannelDatatype, Quaternion, Rgba32};
