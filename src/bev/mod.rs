//! Bird's-eye-view density images: the representation the model eats.

mod image;

pub use image::{BevImage, ImageError};
