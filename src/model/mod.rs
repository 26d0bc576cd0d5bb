//! The BEVPlace descriptor model: an exported ONNX graph run with tract.

mod descriptor;
mod onnx;

pub use descriptor::Descriptor;
pub use onnx::{DescriptorModel, ModelError, ModelSpec};
