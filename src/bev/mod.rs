//! Bird's-eye-view density images: the representation the model eats.

mod image;
mod preset;
pub(crate) mod projection;
pub(crate) mod voxel;

pub use image::{BevImage, ImageError};
pub(crate) use preset::{describe as describe_projection, Preset};
pub use projection::{BevParamError, BevParams, BevProjector, CellIndex, Ground, ProjectionStats};
pub(crate) use voxel::VoxelOrigin;
