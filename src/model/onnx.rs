//! Loading, checking and running the exported descriptor model with tract: one ONNX graph, or a
//! split model's folder (`split.rs`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use sha2::{Digest, Sha256};
use tract_hir::infer::Factoid;
use tract_onnx::prelude::*;

use super::kernels::Kernels;
use super::split::{self, SplitPlan, SplitRunner};
use super::{Descriptor, DescriptorFault, ModelSpec};
use crate::bev::BevImage;

/// Errors of the descriptor model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The ONNX file could not be read or parsed.
    #[error("cannot load model {path}: {reason}")]
    Load {
        /// The file.
        path: PathBuf,
        /// What failed (tract's message chain).
        reason: String,
    },
    /// The graph does not have the input or output the configuration expects.
    #[error("model {path} does not fit the configuration: {reason}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// The image given to the model has the wrong size.
    #[error("BEV image is {got_h}x{got_w}, the model expects {want_h}x{want_w}")]
    ImageSize {
        /// Image rows.
        got_h: usize,
        /// Image columns.
        got_w: usize,
        /// Model rows.
        want_h: usize,
        /// Model columns.
        want_w: usize,
    },
    /// Inference failed.
    #[error("inference failed: {0}")]
    Run(String),
    /// The model ran, but its output is not a finite unit-norm descriptor.
    #[error("model {path} gave no valid descriptor: {fault}")]
    Descriptor {
        /// The file.
        path: PathBuf,
        /// What is wrong with the output.
        fault: DescriptorFault,
    },
}

/// A loaded, checked and optimised descriptor model: loaded once, shared by every worker, each of
/// which runs it with its own [`DescriptorModel`] state.
#[derive(Clone)]
pub struct ModelPlan {
    spec: ModelSpec,
    plan: Plan,
    path: PathBuf,
    sha256: [u8; 32],
}

#[derive(Clone)]
enum Plan {
    Graph(Arc<TypedSimplePlan>),
    Split(Arc<SplitPlan>),
}

/// A descriptor model ready to run: a shared [`ModelPlan`] with this worker's reusable run states
/// and input buffer.
pub struct DescriptorModel {
    spec: ModelSpec,
    runner: Runner,
    input: Arc<Tensor>,
    path: PathBuf,
}

enum Runner {
    Graph(TypedSimpleState),
    Split(SplitRunner),
}

fn load_error(path: &Path) -> impl Fn(TractError) -> ModelError + '_ {
    move |e| ModelError::Load { path: path.to_path_buf(), reason: format!("{e:#}") }
}

impl ModelPlan {
    /// Read `path` (an ONNX file, or a split model's folder or manifest), check its input
    /// `[1, 1, H, W]` f32 and output `[1, D]` f32 against `spec` and optimise it once for
    /// `spec.threads` (with the project's kernels where they are faster, unless
    /// `spec.project_kernels` is off).
    pub fn load(path: &Path, spec: &ModelSpec) -> Result<Self, ModelError> {
        let sha256 = model_sha256(path)
            .map_err(|e| ModelError::Load { path: path.to_path_buf(), reason: format!("cannot read: {e}") })?;
        let shape_error = |reason: String| ModelError::Shape { path: path.to_path_buf(), reason };
        if spec.threads == 0 {
            return Err(shape_error("threads must be at least 1".into()));
        }
        keep_no_packed_operands();
        let kernels = |threads| if spec.project_kernels { Kernels::Project { threads } } else { Kernels::Tract };
        if let Some(manifest) = split::manifest_path(path) {
            let (plan, out_shape) = SplitPlan::load(&manifest, spec.input_height, spec.input_width, kernels(1))?;
            if out_shape.as_slice() != [1, spec.descriptor_dim] {
                return Err(shape_error(format!(
                    "output {out_shape:?}, configuration expects f32 [1, {}]",
                    spec.descriptor_dim
                )));
            }
            let plan = Plan::Split(Arc::new(plan));
            return Ok(ModelPlan { spec: spec.clone(), plan, path: path.to_path_buf(), sha256 });
        }
        let mut model = tract_onnx::onnx().model_for_path(path).map_err(load_error(path))?;
        if model.inputs.len() != 1 || model.outputs.len() != 1 {
            return Err(shape_error(format!(
                "expected one input and one output, found {} and {}",
                model.inputs.len(),
                model.outputs.len()
            )));
        }
        let want_in = [1, 1, spec.input_height, spec.input_width];
        let declared = model.input_fact(0).map_err(load_error(path))?.clone();
        let declared_shape = declared.shape.concretize();
        if let Some(dims) = &declared_shape {
            let dims: Vec<Option<i64>> = dims.iter().map(|d| d.to_i64().ok()).collect();
            let fits = dims.len() == 4 && dims.iter().zip(want_in).all(|(d, w)| d.is_none_or(|d| d == w as i64));
            if !fits {
                return Err(shape_error(format!("input shape {dims:?}, configuration expects {want_in:?}")));
            }
        }
        if let Some(dt) = declared.datum_type.concretize() {
            if dt != f32::datum_type() {
                return Err(shape_error(format!("input type {dt:?}, expected f32")));
            }
        }
        model.set_input_fact(0, f32::fact(want_in).into()).map_err(load_error(path))?;
        let typed = model.into_typed().map_err(load_error(path))?;
        let out = typed.output_fact(0).map_err(load_error(path))?;
        let out_shape: Vec<Option<i64>> = out.shape.iter().map(|d| d.to_i64().ok()).collect();
        if out.datum_type != f32::datum_type() || out_shape != [Some(1), Some(spec.descriptor_dim as i64)] {
            return Err(shape_error(format!(
                "output {:?} {:?}, configuration expects f32 [1, {}]",
                out.datum_type, out_shape, spec.descriptor_dim
            )));
        }
        let optimized = super::optimize_with(typed, kernels(spec.threads)).map_err(load_error(path))?;
        let options = RunOptions {
            executor: (spec.threads > 1).then(|| super::priority::inference_executor(spec.threads)),
            ..run_options()
        };
        let plan = optimized.into_runnable_with_options(&options).map_err(load_error(path))?;
        Ok(ModelPlan { spec: spec.clone(), plan: Plan::Graph(plan), path: path.to_path_buf(), sha256 })
    }

    /// Run states of its own on this plan (one per worker; a split model's start its lanes' threads).
    pub fn instance(&self) -> Result<DescriptorModel, ModelError> {
        let path = &self.path;
        let runner = match &self.plan {
            Plan::Graph(plan) => Runner::Graph(TypedSimpleState::new(plan).map_err(load_error(path))?),
            Plan::Split(plan) => Runner::Split(
                SplitRunner::new(plan, self.spec.threads)
                    .map_err(|reason| ModelError::Load { path: path.clone(), reason })?,
            ),
        };
        let want_in = [1, 1, self.spec.input_height, self.spec.input_width];
        let input = Arc::new(Tensor::zero::<f32>(&want_in).map_err(load_error(path))?);
        Ok(DescriptorModel { spec: self.spec.clone(), runner, input, path: path.clone() })
    }

    /// What the model was checked against.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// The ONNX file or split model folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model's [`model_sha256`] (what a map records of its model).
    pub(crate) fn sha256(&self) -> &[u8; 32] {
        &self.sha256
    }
}

impl DescriptorModel {
    /// Load a plan for `path` (see [`ModelPlan::load`]) and make one run state on it.
    pub fn load(path: &Path, spec: &ModelSpec) -> Result<Self, ModelError> {
        ModelPlan::load(path, spec)?.instance()
    }

    /// What the model was checked against.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// The ONNX file or split model folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A descriptor buffer of the right length.
    pub fn new_descriptor(&self) -> Descriptor {
        Descriptor::zeros(self.spec.descriptor_dim)
    }

    /// Compute the descriptor of `image` into `out`, reusing the input tensor and run state; an
    /// output that is not a finite unit-norm descriptor ([`Descriptor::check_unit`]) is an error.
    pub fn describe_into(&mut self, image: &BevImage, out: &mut Descriptor) -> Result<(), ModelError> {
        let (h, w) = (self.spec.input_height, self.spec.input_width);
        if image.height() != h || image.width() != w {
            return Err(ModelError::ImageSize { got_h: image.height(), got_w: image.width(), want_h: h, want_w: w });
        }
        if out.values().len() != self.spec.descriptor_dim {
            *out = self.new_descriptor();
        }
        if Arc::get_mut(&mut self.input).is_none() {
            // tract kept a reference to the previous input: start a fresh buffer.
            self.input = Arc::new(Tensor::zero::<f32>(&[1, 1, h, w]).map_err(run_error)?);
        }
        let input = Arc::get_mut(&mut self.input).ok_or_else(|| ModelError::Run("input buffer is shared".into()))?;
        let mut view = input.try_as_plain_ram_mut().map_err(run_error)?;
        let slots = view.as_slice_mut::<f32>().map_err(run_error)?;
        for (slot, &px) in slots.iter_mut().zip(image.pixels()) {
            *slot = px as f32;
        }
        let input = TValue::from_const(self.input.clone());
        let output = match &mut self.runner {
            Runner::Graph(state) => state.run(tvec![input]).map_err(run_error)?.remove(0),
            Runner::Split(runner) => runner.run(input).map_err(ModelError::Run)?,
        };
        let plain = output.try_as_plain_ram().map_err(run_error)?;
        let values = plain.as_slice::<f32>().map_err(run_error)?;
        out.values_mut().copy_from_slice(values);
        out.check_unit().map_err(|fault| ModelError::Descriptor { path: self.path.clone(), fault })
    }

    /// Compute the descriptor of `image`.
    pub fn describe(&mut self, image: &BevImage) -> Result<Descriptor, ModelError> {
        let mut out = self.new_descriptor();
        self.describe_into(image, &mut out)?;
        Ok(out)
    }
}

/// How every plan runs: in tract's plain depth-first node order. tract's default order
/// ("opt ram") counts live nodes, not bytes: in the fast graph it slices and packs the inputs of all 15
/// products of a group-CNN convolution before it runs the first, so a scan's intermediates peak at
/// 56 MiB instead of 37 (`examples/mem_profile`'s node trace, docs/model.md).
pub fn run_options() -> RunOptions {
    RunOptions { skip_order_opt_ram: true, ..Default::default() }
}

/// tract 0.23.10 lets every run state keep the packed operands of its matrix products between runs
/// (up to 64 MiB a state, `TRACT_KEPT_PACK_BYTES`) to repack them in place. Measured no faster here
/// under mimalloc, and up to 64 MiB (one graph) or 129 MiB (a split model's states) more resident
/// (docs/model.md): keep none. The environment variable still overrides this.
fn keep_no_packed_operands() {
    if let Err(e) = tract_core::knobs::set_config_global("TRACT_KEPT_PACK_BYTES", "0") {
        log::warn!("cannot limit tract's kept packs: {e:#}");
    }
}

/// SHA-256 that identifies a model: of an ONNX file's bytes, or of a split model's manifest (which
/// holds every part's SHA-256, checked at load).
pub fn model_sha256(path: &Path) -> std::io::Result<[u8; 32]> {
    file_sha256(&split::manifest_path(path).unwrap_or_else(|| path.to_path_buf()))
}

/// SHA-256 of a file, streamed.
pub(crate) fn file_sha256(path: &Path) -> std::io::Result<[u8; 32]> {
    let mut hasher = Sha256::new();
    std::io::copy(&mut std::fs::File::open(path)?, &mut hasher)?;
    Ok(hasher.finalize().into())
}

fn run_error(e: TractError) -> ModelError {
    ModelError::Run(format!("{e:#}"))
}
