//! What the profiling examples (`profile_model`, `qemu_count profile`) share: zero inputs of a
//! model's declared shapes and each node's multiply-adds by tract's cost model.

use tract_core::ops::Cost;
use tract_onnx::prelude::*;

/// Zeros of the shapes `model` declares for its inputs.
pub fn zero_inputs(model: &TypedModel) -> TractResult<TVec<TValue>> {
    (0..model.inputs.len())
        .map(|i| {
            let shape = model.input_fact(i)?.shape.as_concrete().map(|s| s.to_vec());
            Ok(Tensor::zero::<f32>(&shape.ok_or_else(|| anyhow::anyhow!("input {i} has no concrete shape"))?)?.into())
        })
        .collect()
}

/// Multiply-adds of one node, by tract's cost model on its input facts (0 where it has none).
pub fn node_fma(model: &TypedModel, node: &TypedNode) -> TractResult<i64> {
    let facts = model.node_input_facts(node.id)?;
    let mut fma = 0;
    for (cost, count) in node.op.cost(&facts)? {
        if let Cost::FMA(_) = cost {
            fma += count.to_i64()?;
        }
    }
    Ok(fma)
}
