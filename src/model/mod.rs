//! The BEVPlace descriptor model: an exported ONNX graph run with tract.

mod descriptor;
#[cfg(feature = "onnx")]
pub mod kernels;
#[cfg(feature = "onnx")]
mod onnx;
#[cfg(feature = "onnx")]
mod optimize;
#[cfg(feature = "onnx")]
pub(crate) mod priority;
mod spec;
#[cfg(feature = "onnx")]
mod split;

pub use descriptor::{Descriptor, DescriptorFault, NORM_TOLERANCE};
#[cfg(feature = "onnx")]
pub use onnx::{model_sha256, run_options, DescriptorModel, ModelError, ModelPlan};
#[cfg(feature = "onnx")]
pub use optimize::{optimize_with, share_packed_weights};
pub use spec::ModelSpec;
