//! The project's kernels behind tract's operator interface: [`swap_convolutions`] replaces the
//! typed graph's 5x5 convolutions that [`Conv5x5`] computes with a [`ProjectConv5x5`] node, before
//! tract optimises the graph.

use tract_core::internal::*;
use tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec};
use tract_core::ops::nn::DataFormat;

use tract_linalg::multithread::Executor;

use super::conv5::{Conv5x5, Threads};

/// A tract operator that runs [`Conv5x5`] on a [1, cin, h, w] f32 input, on the threads of the
/// plan's executor (what tract's own products run on: the model's thread budget), or on the
/// calling thread where the plan is single-threaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProjectConv5x5 {
    conv: Conv5x5,
    output_shape: [usize; 4],
}

impl Op for ProjectConv5x5 {
    fn name(&self) -> StaticName {
        "ProjectConv5x5".into()
    }

    op_as_typed_op!();
}

impl EvalOp for ProjectConv5x5 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs[0].try_as_plain_ram()?;
        let input = input.as_slice::<f32>()?;
        // SAFETY: f32 has no invalid bit patterns, and the kernel writes every output value.
        let mut output = unsafe { Tensor::uninitialized::<f32>(&self.output_shape)? };
        {
            let mut view = output.try_as_plain_ram_mut()?;
            let executor = tract_linalg::multithread::current_tract_executor();
            let threads = match &executor {
                Executor::MultiThread(pool) if pool.current_num_threads() > 1 => Threads::Pool(pool),
                _ => Threads::One,
            };
            self.conv.run(input, view.as_slice_mut::<f32>()?, threads)?;
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for ProjectConv5x5 {
    fn output_facts(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        Ok(tvec!(f32::fact(self.output_shape)))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        Ok(tvec!((Cost::FMA(f32::datum_type()), self.conv.multiply_adds().into())))
    }

    as_op!();
}

/// The [`Conv5x5`] that computes `node`, if it is a float 5x5 convolution, stride 1, dilation 1,
/// zero padding 2, one group, NCHW with batch 1 and a concrete shape, constant OIHW weights and a
/// zero bias.
fn project_conv(model: &TypedModel, node: &TypedNode) -> TractResult<Option<ProjectConv5x5>> {
    let Some(conv) = node.op_as::<Conv>() else { return Ok(None) };
    let spec = &conv.pool_spec;
    let ones = |v: &Option<TVec<usize>>| v.as_ref().is_none_or(|v| v.iter().all(|&s| s == 1));
    let padded = matches!(&spec.padding, PaddingSpec::Explicit(b, a) if b[..] == [2, 2] && a[..] == [2, 2]);
    if conv.q_params.is_some()
        || conv.group != 1
        || conv.kernel_fmt != KernelFormat::OIHW
        || spec.data_format != DataFormat::NCHW
        || spec.kernel_shape[..] != [5, 5]
        || !padded
        || !ones(&spec.strides)
        || !ones(&spec.dilations)
        || node.inputs.len() != 3
    {
        return Ok(None);
    }
    let input = model.outlet_fact(node.inputs[0])?;
    let Some(shape) = input.shape.as_concrete() else { return Ok(None) };
    if input.datum_type != f32::datum_type() || shape.len() != 4 || shape[0] != 1 {
        return Ok(None);
    }
    let (kernel, bias) = (model.outlet_fact(node.inputs[1])?, model.outlet_fact(node.inputs[2])?);
    let (Some(kernel), Some(bias)) = (&kernel.konst, &bias.konst) else { return Ok(None) };
    if kernel.datum_type() != f32::datum_type() || bias.datum_type() != f32::datum_type() {
        return Ok(None);
    }
    let bias = bias.try_as_plain_ram()?;
    if bias.as_slice::<f32>()?.iter().any(|&b| b != 0.0) {
        return Ok(None);
    }
    let (cin, h, w) = (shape[1], shape[2], shape[3]);
    let weights = kernel.try_as_plain_ram()?;
    let weights = weights.as_slice::<f32>()?;
    let cout = spec.output_channels;
    if spec.input_channels != cin || kernel.shape() != [cout, cin, 5, 5] {
        return Ok(None);
    }
    Ok(Some(ProjectConv5x5 { conv: Conv5x5::new(cin, cout, h, w, weights)?, output_shape: [1, cout, h, w] }))
}

/// Replaces the convolutions of `model` that [`Conv5x5`] computes and that it measured faster
/// than tract's on their shape at `threads` threads ([`Conv5x5::faster_than_tract`]) with a
/// [`ProjectConv5x5`]; returns how many.
pub fn swap_convolutions(model: &mut TypedModel, threads: usize) -> TractResult<usize> {
    swap_where(model, |conv| conv.faster_than_tract(threads))
}

/// The convolutions of `model` that [`Conv5x5`] computes: node id and kernel, in evaluation order.
pub fn convolutions(model: &TypedModel) -> TractResult<Vec<(usize, Conv5x5)>> {
    let mut found = vec![];
    for id in model.eval_order()? {
        if let Some(op) = project_conv(model, &model.nodes[id])? {
            found.push((id, op.conv));
        }
    }
    Ok(found)
}

/// Replaces the convolutions of `model` that [`Conv5x5`] computes and `choose` picks with a
/// [`ProjectConv5x5`]; returns how many.
pub fn swap_where(model: &mut TypedModel, choose: impl Fn(&Conv5x5) -> bool) -> TractResult<usize> {
    let mut swapped = 0;
    for id in model.eval_order()? {
        let node = &model.nodes[id];
        match project_conv(model, node)? {
            Some(op) if choose(&op.conv) => {
                let input = node.inputs[0];
                TypedModelPatch::replace_single_op(model, node, &[input], op)?.apply(model)?;
                swapped += 1;
            }
            _ => {}
        }
    }
    Ok(swapped)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    /// The shipped seeded fast model with the project's convolutions (all of them, whichever is
    /// faster) against tract's own, on one input of values 0..255 from a fixed sequence.
    #[test]
    fn swapped_model_gives_tracts_descriptor() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bevplace-ref-fast.onnx");
        let typed = tract_onnx::onnx().model_for_path(&path).expect("model").into_typed().expect("typed");
        let mut swapped = typed.clone();
        assert_eq!(swap_where(&mut swapped, |_| true).expect("swap"), 100, "the light CNN's 4 convolutions x 25 warps");
        let mut s = 1u32;
        let values: Vec<f32> = (0..151 * 151)
            .map(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                (s >> 24) as f32
            })
            .collect();
        let input = Tensor::from_shape(&[1, 1, 151, 151], &values).expect("input");
        let run = |m: TypedModel| -> Vec<f32> {
            let plan = crate::model::optimize_with(m, crate::model::kernels::Kernels::Tract)
                .expect("optimize")
                .into_runnable()
                .expect("plan");
            let out = plan.run(tvec![input.clone().into()]).expect("run").remove(0);
            out.try_as_plain_ram().expect("plain").as_slice::<f32>().expect("f32").to_vec()
        };
        let (ours, theirs) = (run(swapped), run(typed));
        let dot: f64 = ours.iter().zip(&theirs).map(|(a, b)| *a as f64 * *b as f64).sum();
        let norm = |v: &[f32]| v.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
        let cosine = dot / (norm(&ours) * norm(&theirs));
        let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        println!("swapped vs tract's convolutions: cosine {cosine:.10}, max abs diff {diff:.2e}");
        assert!(cosine >= 0.99999 && diff <= 1e-4, "cosine {cosine}, max abs diff {diff}");
    }

    /// The gate: with AVX-512F every convolution of the shipped fast graph but the six on 4 x 4
    /// images goes to the project's kernel; on aarch64 the first layer's 25 and the 35 of the
    /// others on images of 38 x 38 and more (15 of 16 -> 32, 20 of 32 -> 32); elsewhere none.
    #[test]
    fn swaps_only_where_ours_measured_faster() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bevplace-ref-fast.onnx");
        let mut typed = tract_onnx::onnx().model_for_path(&path).expect("model").into_typed().expect("typed");
        let small = convolutions(&typed).expect("convolutions").iter().filter(|(_, c)| c.shape().2 == 4).count();
        assert_eq!(small, 6);
        let avx512 = crate::model::kernels::avx512f_here();
        let expected = if cfg!(target_arch = "aarch64") {
            60
        } else if avx512 {
            100 - small
        } else {
            0
        };
        for threads in [1, 2] {
            let swapped = swap_convolutions(&mut typed.clone(), threads).expect("swap");
            assert_eq!(swapped, expected, "{threads} threads");
        }
        let first_layer =
            |m: &TypedModel| convolutions(m).expect("convolutions").iter().filter(|(_, c)| c.shape().0 == 2).count();
        let before = first_layer(&typed);
        swap_convolutions(&mut typed, 2).expect("swap");
        // The first layer stays tract's only where no convolution is swapped (x86-64 without AVX-512F).
        assert_eq!(first_layer(&typed), if expected == 0 { before } else { 0 }, "first layer left to tract");
    }
}
