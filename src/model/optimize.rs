//! tract's optimisation of a typed graph, with one copy of each equal packed weight in the result.

use std::collections::HashMap;
use std::sync::Arc;

use tract_core::ops::matmul::optimized::{MatMulOperand, OptMatMul, ProtoFusedSpec};
use tract_linalg::mmm::EagerPackedInput;
use tract_linalg::pack::PackedFormat;
use tract_onnx::prelude::*;

use super::kernels::Kernels;

/// tract's optimised form of `typed`, its equal packed weights shared ([`share_packed_weights`]);
/// with [`Kernels::Project`] its 5x5 convolutions and then (in the decluttered graph) the group
/// CNN's convolutions are first given to the project's kernels where those measured faster
/// ([`super::kernels::swap::swap_convolutions`], [`super::kernels::group_swap::swap_group_convolutions`]).
pub fn optimize_with(mut typed: TypedModel, kernels: Kernels) -> TractResult<TypedModel> {
    if let Kernels::Project { threads } = kernels {
        let swapped = super::kernels::swap::swap_convolutions(&mut typed, threads)?;
        log::debug!("{swapped} convolutions run by the project's kernel");
        typed.declutter()?;
        let swapped = super::kernels::group_swap::swap_group_convolutions(&mut typed, threads)?;
        log::debug!("{swapped} group convolutions run by the project's kernel");
    }
    let mut optimized = typed.into_optimized()?;
    let dropped = share_packed_weights(&mut optimized);
    log::debug!("{dropped} packed weights were copies of another");
    Ok(optimized)
}

/// Makes the products that read equal constant weights share one packed copy; returns how many
/// copies it dropped. tract packs a constant weight for every product that reads it and bakes the
/// packed copy into the product (`OptMatMul`). The fast layout's group CNN reads each interior map
/// row's weight from three products: 14 MB of the paper model's 31 MB of packed weights were such
/// copies. Equal means the same packing and the same bytes, once the unused record at the end of
/// each panel (which tract leaves uninitialised) is zeroed.
pub fn share_packed_weights(model: &mut TypedModel) -> usize {
    let mut first: HashMap<EagerPackedInput, Arc<tract_onnx::tract_core::internal::Blob>> = HashMap::new();
    let mut dropped = 0;
    for mm in model.nodes_mut().iter_mut().filter_map(|node| node.op_as_mut::<OptMatMul>()) {
        for spec in &mut mm.micro_ops {
            let ProtoFusedSpec::AddMatMul { a, b, .. } = spec else { continue };
            for operand in [a, b] {
                let MatMulOperand::Const(value) = operand else { continue };
                let Some(value) = value.downcast_mut::<EagerPackedInput>() else { continue };
                zero_panel_padding(value);
                match first.get(value) {
                    Some(blob) if !Arc::ptr_eq(blob, &value.packed) => {
                        value.packed = blob.clone();
                        dropped += 1;
                    }
                    Some(_) => {}
                    None => {
                        first.insert(value.clone(), value.packed.clone());
                    }
                }
            }
        }
    }
    dropped
}

/// Zeroes what follows the k records of each panel of a packed weight held by nothing else (the
/// end padding record and the alignment): no kernel result depends on it.
fn zero_panel_padding(value: &mut EagerPackedInput) {
    let Some(format) = value.fact.format.downcast_ref::<PackedFormat>() else { return };
    let used = value.fact.k * format.r * format.dt.size_of();
    let panel = value.panel_bytes;
    let Some(blob) = Arc::get_mut(&mut value.packed) else { return };
    if panel == 0 || used >= panel {
        return;
    }
    for chunk in blob.as_bytes_mut().chunks_mut(panel) {
        if let Some(padding) = chunk.get_mut(used..) {
            padding.fill(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use tract_onnx::tract_core::internal::Blob;

    /// The packed weights baked into the model's products.
    fn packed_weights(model: &TypedModel) -> Vec<Arc<Blob>> {
        let mut blobs = vec![];
        for mm in model.nodes().iter().filter_map(|n| n.op_as::<OptMatMul>()) {
            for spec in &mm.micro_ops {
                let ProtoFusedSpec::AddMatMul { a, b, .. } = spec else { continue };
                for operand in [a, b] {
                    let MatMulOperand::Const(value) = operand else { continue };
                    blobs.extend(value.downcast_ref::<EagerPackedInput>().map(|v| v.packed.clone()));
                }
            }
        }
        blobs
    }

    /// Bytes of the distinct blobs among `blobs`.
    fn distinct_bytes(blobs: &[Arc<Blob>]) -> usize {
        let mut seen: Vec<&Arc<Blob>> = vec![];
        for b in blobs {
            if !seen.iter().any(|s| Arc::ptr_eq(s, b)) {
                seen.push(b);
            }
        }
        seen.iter().map(|b| b.len()).sum()
    }

    #[test]
    fn the_fast_layout_holds_each_weight_once_and_computes_the_same() -> TractResult<()> {
        // The shipped seeded model: the fast layout, whose group CNN reads each interior map row's
        // weight from three products.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bevplace-ref-fast.onnx");
        let typed = || -> TractResult<TypedModel> {
            tract_onnx::onnx()
                .model_for_path(&path)?
                .with_input_fact(0, f32::fact([1, 1, 151, 151]).into())?
                .into_typed()
        };
        let plain = typed()?.into_optimized()?;
        let shared = optimize_with(typed()?, Kernels::Tract)?;
        let (before, after) = (packed_weights(&plain), packed_weights(&shared));
        assert_eq!(before.len(), after.len());
        let (bytes_before, bytes_after) = (distinct_bytes(&before), distinct_bytes(&after));
        assert!(
            bytes_after * 10 < bytes_before * 7,
            "packed weights {bytes_before} bytes, shared {bytes_after}: expected 30% less at least"
        );

        let pixels: Vec<f32> = (0..151 * 151).map(|i| ((i * 37) % 11) as f32 / 10.0).collect();
        let input =
            || -> TractResult<TVec<TValue>> { Ok(tvec![Tensor::from_shape(&[1, 1, 151, 151], &pixels)?.into()]) };
        let want = plain.into_runnable_with_options(&crate::model::run_options())?.run(input()?)?;
        let got = shared.into_runnable_with_options(&crate::model::run_options())?.run(input()?)?;
        let values = |t: &TValue| -> TractResult<Vec<f32>> { Ok(t.try_as_plain_ram()?.as_slice::<f32>()?.to_vec()) };
        assert_eq!(values(&want[0])?, values(&got[0])?, "sharing changes no result");
        Ok(())
    }
}
