//! Bird's-eye-view density images: the representation the model eats.

mod image;
mod preset;
pub mod projection;
pub mod voxel;

pub use image::{BevImage, ImageError};
pub use preset::{describe as describe_projection, Preset};
pub use projection::{BevParamError, BevParams, BevProjector, CellIndex, Ground, ProjectionStats};
pub use voxel::{VoxelDownsampler, VoxelOrigin};
