//! The BEVPlace descriptor model: an exported ONNX graph run with tract.

mod descriptor;
#[cfg(feature = "onnx")]
mod onnx;

pub use descriptor::{Descriptor, DescriptorFault, NORM_TOLERANCE};
#[cfg(feature = "onnx")]
pub use onnx::{DescriptorModel, ModelError, ModelPlan, ModelSpec};
