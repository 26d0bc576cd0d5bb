//! The group CNN's convolutions behind tract's operator interface: [`swap_group_convolutions`]
//! replaces each 3x3 convolution the fast export writes as row products (tools/export/graph_fast.py:
//! per output map row and column group a `Slice` of the rows it reads, a `MatMul` with a Toeplitz
//! weight, the bias `Add`, maybe a `Relu`, all `Concat`ed) with one [`ProjectGroupConv3x3`] node
//! that reads the rows in place ([`GroupConv3x3`]).
//!
//! Where the convolution ends a residual block (`Relu(Add(conv, Add(MatMul(x, W), b)))`, graph_fast.py
//! `branch`) the node takes the shortcut's input, its sum and the ReLU too.
//!
//! It matches the decluttered typed graph, recovers the 3 x 3 kernel from the products' weights and
//! checks every weight value against it (the taps outside the kernel must be zeros): a graph that
//! is not such a convolution is left alone.

use tract_core::internal::*;
use tract_core::ops::array::{Slice, TypedConcat};
use tract_core::ops::binary::TypedBinOp;
use tract_core::ops::einsum::EinSum;
use tract_core::ops::math::{Add, Max};

use tract_linalg::multithread::Executor;

use super::conv5::Threads;
use super::group::{GroupConv3x3, CELLS};

/// A tract operator that runs [`GroupConv3x3`] on [n, 5, 5, cin] f32 rows (and, with a shortcut,
/// its input [25 n, cin']) into `output_shape` ([n, 25 cout] or [25 n, cout]), on the threads of the
/// plan's executor, or on the calling thread where the plan is single-threaded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProjectGroupConv3x3 {
    conv: GroupConv3x3,
    output_shape: [usize; 2],
}

impl Op for ProjectGroupConv3x3 {
    fn name(&self) -> StaticName {
        "ProjectGroupConv3x3".into()
    }

    op_as_typed_op!();
}

impl EvalOp for ProjectGroupConv3x3 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs[0].try_as_plain_ram()?;
        let input = input.as_slice::<f32>()?;
        let shortcut = inputs.get(1).map(|s| s.try_as_plain_ram()).transpose()?;
        let shortcut = shortcut.as_ref().map(|s| s.as_slice::<f32>()).transpose()?;
        // SAFETY: f32 has no invalid bit patterns, and the kernel writes every output value.
        let mut output = unsafe { Tensor::uninitialized::<f32>(&self.output_shape)? };
        {
            let mut view = output.try_as_plain_ram_mut()?;
            let executor = tract_linalg::multithread::current_tract_executor();
            let threads = match &executor {
                Executor::MultiThread(pool) if pool.current_num_threads() > 1 => Threads::Pool(pool),
                _ => Threads::One,
            };
            self.conv.run(input, shortcut, view.as_slice_mut::<f32>()?, threads)?;
        }
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for ProjectGroupConv3x3 {
    fn output_facts(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        Ok(tvec!(f32::fact(self.output_shape)))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        Ok(tvec!((Cost::FMA(f32::datum_type()), self.conv.multiply_adds().into())))
    }

    as_op!();
}

/// A constant's shape and values.
type Konst = (Vec<usize>, Vec<f32>);

/// The concrete f32 values of a constant outlet.
fn konst(model: &TypedModel, outlet: OutletId) -> TractResult<Option<Konst>> {
    let fact = model.outlet_fact(outlet)?;
    let Some(value) = &fact.konst else { return Ok(None) };
    if value.datum_type() != f32::datum_type() {
        return Ok(None);
    }
    let plain = value.try_as_plain_ram()?;
    Ok(Some((value.shape().to_vec(), plain.as_slice::<f32>()?.to_vec())))
}

/// `node` as a binary op of kind `M` with a constant second operand: (first operand, constant).
fn bin_with_const<M: tract_core::ops::binary::BinMiniOp>(
    model: &TypedModel,
    node: &TypedNode,
) -> TractResult<Option<(OutletId, Konst)>> {
    let Some(op) = node.op_as::<TypedBinOp>() else { return Ok(None) };
    if !op.0.is::<M>() || node.inputs.len() != 2 {
        return Ok(None);
    }
    Ok(konst(model, node.inputs[1])?.map(|k| (node.inputs[0], k)))
}

/// `(Add(bias))? <- EinSum axes (x, const weights)` ending in `node`: the product's node, its weights
/// and the bias (zeros where tract dropped a zero bias's Add), or `None` when `node` is not that or
/// the bias is not [1, the weights' last axis].
fn biased_product<'m>(
    model: &'m TypedModel,
    mut node: &'m TypedNode,
    axes: &str,
) -> TractResult<Option<(&'m TypedNode, Konst, Vec<f32>)>> {
    let bias = bin_with_const::<Add>(model, node)?;
    if let Some((input, ..)) = &bias {
        node = model.node(input.node);
    }
    let Some(einsum) = node.op_as::<EinSum>() else { return Ok(None) };
    if einsum.q_params.is_some()
        || einsum.operating_dt != f32::datum_type()
        || einsum.axes.to_string() != axes
        || node.inputs.len() != 2
    {
        return Ok(None);
    }
    let Some((w_shape, weights)) = konst(model, node.inputs[1])? else { return Ok(None) };
    let Some(&cout) = w_shape.last() else { return Ok(None) };
    let bias = match bias {
        Some((_, (shape, values))) if shape[..] == [1, cout] => values,
        Some(_) => return Ok(None),
        None => vec![0.0; cout],
    };
    Ok(Some((node, (w_shape, weights), bias)))
}

/// One product of a convolution: output cells `first..first + count` of one map row.
struct Part {
    /// The rows' outlet before the slices: [n, 5, 5, cin].
    source: OutletId,
    /// Map rows and columns the product reads.
    rows: (usize, usize),
    cols: (usize, usize),
    /// [rows, cols, cin, count cout] weights.
    weights: Vec<f32>,
    bias: Vec<f32>,
    relu: bool,
}

/// The product feeding `outlet`: `(Max(0))? <- (Add(bias))? <- EinSum mbak,bakn->mn (Slice rows (Slice
/// cols)? source, const weights)`, or `None`.
fn part(model: &TypedModel, outlet: OutletId) -> TractResult<Option<Part>> {
    let mut node = model.node(outlet.node);
    let mut relu = false;
    if let Some((input, (_, zero))) = bin_with_const::<Max>(model, node)? {
        if zero.len() != 1 || zero[0] != 0.0 {
            return Ok(None);
        }
        relu = true;
        node = model.node(input.node);
    }
    let Some((node, (w_shape, weights), bias)) = biased_product(model, node, "mbak,bakn->mn")? else {
        return Ok(None);
    };
    if w_shape.len() != 4 {
        return Ok(None);
    }
    let (mut rows, mut cols) = (None, None);
    let mut source = node.inputs[0];
    while let Some(slice) = model.node(source.node).op_as::<Slice>() {
        let (Ok(start), Ok(end)) = (slice.start.to_usize(), slice.end.to_usize()) else { return Ok(None) };
        let range = match slice.axis {
            1 => &mut rows,
            2 => &mut cols,
            _ => return Ok(None),
        };
        if range.replace((start, end)).is_some() {
            return Ok(None);
        }
        source = model.node(source.node).inputs[0];
    }
    let (rows, cols) = (rows.unwrap_or((0, 5)), cols.unwrap_or((0, 5)));
    if [rows.1 - rows.0, cols.1 - cols.0] != w_shape[..2] {
        return Ok(None);
    }
    Ok(Some(Part { source, rows, cols, weights, bias, relu }))
}

/// The [`GroupConv3x3`] that the `Concat` `node` and the products it joins compute, and the rows
/// it reads, or `None`.
fn project_group_conv(model: &TypedModel, node: &TypedNode) -> TractResult<Option<(OutletId, GroupConv3x3)>> {
    let Some(concat) = node.op_as::<TypedConcat>() else { return Ok(None) };
    let Some(out_shape) = node.outputs[0].fact.shape.as_concrete() else { return Ok(None) };
    if concat.axis != 1
        || out_shape.len() != 2
        || out_shape[1] % CELLS != 0
        || node.outputs[0].fact.datum_type != f32::datum_type()
    {
        return Ok(None);
    }
    let (n, cout) = (out_shape[0], out_shape[1] / CELLS);
    let mut parts = vec![];
    for &input in &node.inputs {
        let Some(p) = part(model, input)? else { return Ok(None) };
        parts.push(p);
    }
    let Some(first) = parts.first() else { return Ok(None) };
    let source_fact = model.outlet_fact(first.source)?;
    let Some(in_shape) = source_fact.shape.as_concrete() else { return Ok(None) };
    if in_shape.len() != 4 || in_shape[..3] != [n, 5, 5] || source_fact.datum_type != f32::datum_type() {
        return Ok(None);
    }
    let cin = in_shape[3];
    let relu = first.relu;
    // Each kernel value and bias once found, then checked against every other place it appears.
    let mut weights: Vec<Option<f32>> = vec![None; 9 * cin * cout];
    let mut bias: Vec<Option<f32>> = vec![None; cout];
    let agree = |slot: &mut Option<f32>, v: f32| slot.replace(v).is_none_or(|old| old.to_bits() == v.to_bits());
    let mut cell = 0;
    for p in &parts {
        let width = p.bias.len();
        if p.source != first.source || p.relu != relu || width % cout != 0 {
            return Ok(None);
        }
        let count = width / cout;
        let (s, t0) = (cell / 5, cell % 5);
        // The product's cells lie in one map row and it reads every map value their taps reach.
        if count == 0
            || t0 + count > 5
            || p.rows.0 > s.saturating_sub(1)
            || p.rows.1 < (s + 2).min(5)
            || p.cols.0 > t0.saturating_sub(1)
            || p.cols.1 < (t0 + count + 1).min(5)
        {
            return Ok(None);
        }
        let (rr, cc) = (p.rows.1 - p.rows.0, p.cols.1 - p.cols.0);
        if p.weights.len() != rr * cc * cin * width {
            return Ok(None);
        }
        for r in 0..rr {
            for c in 0..cc {
                for ci in 0..cin {
                    for j in 0..count {
                        let kh = (p.rows.0 + r + 1).checked_sub(s).filter(|&k| k < 3);
                        let kw = (p.cols.0 + c + 1).checked_sub(t0 + j).filter(|&k| k < 3);
                        let row = &p.weights[((r * cc + c) * cin + ci) * width + j * cout..][..cout];
                        match (kh, kw) {
                            (Some(kh), Some(kw)) => {
                                let slots = &mut weights[((kh * 3 + kw) * cin + ci) * cout..][..cout];
                                if !slots.iter_mut().zip(row).all(|(slot, &v)| agree(slot, v)) {
                                    return Ok(None);
                                }
                            }
                            _ if row.iter().any(|&v| v != 0.0) => return Ok(None),
                            _ => {}
                        }
                    }
                }
            }
        }
        for j in 0..count {
            if !bias.iter_mut().zip(&p.bias[j * cout..][..cout]).all(|(slot, &v)| agree(slot, v)) {
                return Ok(None);
            }
        }
        cell += count;
    }
    if cell != CELLS {
        return Ok(None);
    }
    let (Some(weights), Some(bias)) =
        (weights.into_iter().collect::<Option<Vec<f32>>>(), bias.into_iter().collect::<Option<Vec<f32>>>())
    else {
        return Ok(None);
    };
    Ok(Some((first.source, GroupConv3x3::new(n, cin, cout, &weights, &bias, relu)?)))
}

/// The only consumer of `outlet`, if it has one and is not a model output.
fn only_successor(model: &TypedModel, outlet: OutletId) -> Option<&TypedNode> {
    match model.outlet_successors(outlet) {
        [inlet] if !model.outputs.contains(&outlet) => Some(model.node(inlet.node)),
        _ => None,
    }
}

/// The residual end of a block after the convolution `conv` (no ReLU) whose `Concat` is `concat`:
/// `Max(Add(Reshape(concat) [25 n, cout], Add(EinSum mk,kn->mn (x, W), b)), 0)` (the ReLU and the
/// shortcut's bias may be missing): the outlet it ends in, x, and the fused kernel.
fn residual(
    model: &TypedModel,
    concat: &TypedNode,
    conv: &GroupConv3x3,
) -> TractResult<Option<(OutletId, OutletId, GroupConv3x3)>> {
    use tract_core::ops::change_axes::AxisOp;
    let (n, _, cout, relu) = conv.shape();
    let Some(reshape) = only_successor(model, OutletId::new(concat.id, 0)) else { return Ok(None) };
    let rows = [CELLS * n, cout];
    if relu || !reshape.op_is::<AxisOp>() || reshape.outputs[0].fact.shape.as_concrete() != Some(&rows[..]) {
        return Ok(None);
    }
    let Some(add) = only_successor(model, OutletId::new(reshape.id, 0)) else { return Ok(None) };
    let is_add = add.op_as::<TypedBinOp>().is_some_and(|op| op.0.is::<Add>());
    if !is_add || add.inputs.len() != 2 || add.outputs[0].fact.shape.as_concrete() != Some(&rows[..]) {
        return Ok(None);
    }
    let other = if add.inputs[0].node == reshape.id { add.inputs[1] } else { add.inputs[0] };
    let Some((node, (w_shape, weights), bias)) = biased_product(model, model.node(other.node), "mk,kn->mn")? else {
        return Ok(None);
    };
    let x = node.inputs[0];
    let cin = w_shape[0];
    if w_shape[..] != [cin, cout] || model.outlet_fact(x)?.shape.as_concrete() != Some(&[CELLS * n, cin][..]) {
        return Ok(None);
    }
    let mut end = OutletId::new(add.id, 0);
    let mut relu = false;
    if let Some(max) = only_successor(model, end) {
        if let Some((_, (_, zero))) = bin_with_const::<Max>(model, max)? {
            if zero.len() == 1 && zero[0] == 0.0 {
                (end, relu) = (OutletId::new(max.id, 0), true);
            }
        }
    }
    Ok(Some((end, x, conv.clone().with_shortcut(cin, &weights, &bias, relu)?)))
}

/// A group convolution found in a graph: the outlet it computes, its inputs (the rows it reads, [n,
/// 5, 5, cin], and a shortcut's input) and the kernel.
#[derive(Debug, Clone)]
pub struct GroupConvolution {
    pub output: OutletId,
    pub inputs: TVec<OutletId>,
    pub conv: GroupConv3x3,
}

/// The group convolution whose `Concat` is `node`, with the residual end of its block fused in
/// where there is one.
fn find(model: &TypedModel, node: &TypedNode) -> TractResult<Option<GroupConvolution>> {
    let Some((rows, conv)) = project_group_conv(model, node)? else { return Ok(None) };
    Ok(Some(match residual(model, node, &conv)? {
        Some((output, x, conv)) => GroupConvolution { output, inputs: tvec![rows, x], conv },
        None => GroupConvolution { output: OutletId::new(node.id, 0), inputs: tvec![rows], conv },
    }))
}

/// The group convolutions of the decluttered `model` that [`GroupConv3x3`] computes, in
/// evaluation order.
pub fn group_convolutions(model: &TypedModel) -> TractResult<Vec<GroupConvolution>> {
    let mut found = vec![];
    for id in model.eval_order()? {
        found.extend(find(model, &model.nodes[id])?);
    }
    Ok(found)
}

/// Replaces the group convolutions of the decluttered `model` that [`GroupConv3x3`] computes and
/// that it measured faster than tract's at `threads` threads ([`GroupConv3x3::faster_than_tract`])
/// with a [`ProjectGroupConv3x3`]; returns how many.
pub fn swap_group_convolutions(model: &mut TypedModel, threads: usize) -> TractResult<usize> {
    swap_group_where(model, |conv| conv.faster_than_tract(threads))
}

/// Replaces the group convolutions of the decluttered `model` that `choose` picks (with the
/// residual end of their block) with a [`ProjectGroupConv3x3`] reading their rows; returns how
/// many. The products, slices, concatenations and additions it bypasses are left without
/// consumers (tract's optimisation drops them).
pub fn swap_group_where(model: &mut TypedModel, choose: impl Fn(&GroupConv3x3) -> bool) -> TractResult<usize> {
    let mut swapped = 0;
    for id in model.eval_order()? {
        let node = &model.nodes[id];
        let Some(found) = find(model, node)? else { continue };
        if !choose(&found.conv) {
            continue;
        }
        let shape = model.outlet_fact(found.output)?.shape.as_concrete().map(|s| s.to_vec());
        let Some(&[a, b]) = shape.as_deref() else { continue };
        let mut patch = TypedModelPatch::default();
        let inputs = found.inputs.iter().map(|&i| patch.tap_model(model, i)).collect::<TractResult<TVec<_>>>()?;
        let op = ProjectGroupConv3x3 { conv: found.conv, output_shape: [a, b] };
        let y = patch.wire_node(format!("{}.project", node.name), op, &inputs)?;
        patch.shunt_outside(model, found.output, y[0])?;
        patch.apply(model)?;
        swapped += 1;
    }
    Ok(swapped)
}

#[cfg(test)]
mod tests {
    use super::super::group_graph::{add_shortcut_model, group_conv3x3_model};
    use super::*;
    use crate::model::kernels::Kernels;
    use tract_onnx::prelude::*;

    /// Values in -1..1 from a fixed linear congruential sequence.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn run(model: TypedModel, inputs: &TVec<TValue>, threads: usize) -> Vec<f32> {
        let plan = crate::model::kernels::conv5::plan_with_threads(model, threads).expect("plan");
        let out = plan.run(inputs.clone()).expect("run").remove(0);
        out.try_as_plain_ram().expect("plain").as_slice::<f32>().expect("f32").to_vec()
    }

    /// The swapped graph against tract's products on random inputs, for each column grouping the
    /// exporter writes, 1 and 2 threads; the recovered kernel equals the one the graph was built from.
    #[test]
    fn swapped_graph_equals_tracts_products() {
        let groupings: [&[&[usize]]; 3] = [&[&[0, 1, 2, 3, 4]], &[&[0, 1, 2], &[3, 4]], &[&[0, 1], &[2], &[3, 4]]];
        for (n, cin, cout, relu) in [(211, 32, 64, true), (9, 64, 8, false), (5, 3, 17, true)] {
            let (w, b) = (values(9 * cin * cout, cin as u64), values(cout, 3));
            let x = values(CELLS * n * cin, n as u64);
            let input = Tensor::from_shape(&[CELLS * n, cin], &x).expect("input");
            let (ws, bs, xs) = (values(cin * cout, 5), values(cout, 6), values(CELLS * n * cin, 7));
            let shortcut_input = Tensor::from_shape(&[CELLS * n, cin], &xs).expect("input");
            for (columns, shortcut) in groupings.iter().flat_map(|c| [(c, false), (c, true)]) {
                let model = if shortcut {
                    let conv = group_conv3x3_model(n, cin, cout, &w, &b, false, columns).expect("model");
                    add_shortcut_model(conv, cin, &ws, &bs, relu).expect("residual model")
                } else {
                    group_conv3x3_model(n, cin, cout, &w, &b, relu, columns).expect("model")
                };
                let found = group_convolutions(&model).expect("match");
                assert_eq!(found.len(), 1, "{columns:?}");
                let conv = &found[0].conv;
                assert_eq!(conv.shape(), (n, cin, cout, relu));
                assert_eq!(conv.shortcut_channels(), shortcut.then_some(cin));
                let abs = |v: &[f32]| v.iter().map(|v| v.abs()).collect::<Vec<f32>>();
                let abs_xs = shortcut.then(|| abs(&xs));
                let mut scale = vec![0.0; CELLS * n * cout];
                conv.magnitudes().run(&abs(&x), abs_xs.as_deref(), &mut scale, Threads::One).expect("scale");
                let scale = scale.iter().copied().fold(0.0f32, f32::max);
                let mut swapped = model.clone();
                assert_eq!(swap_group_where(&mut swapped, |_| true).expect("swap"), 1);
                let inputs: TVec<TValue> = if shortcut {
                    tvec![input.clone().into(), shortcut_input.clone().into()]
                } else {
                    tvec![input.clone().into()]
                };
                for threads in [1, 2] {
                    let theirs = run(model.clone(), &inputs, threads);
                    let ours = run(swapped.clone(), &inputs, threads);
                    let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, d| {
                        if d.is_nan() {
                            f32::INFINITY
                        } else {
                            m.max(d)
                        }
                    });
                    // f32 sums of up to 577 terms in two orders: a few ulp of the terms' scale.
                    assert!(
                        diff <= 1e-5 * scale,
                        "{n} x {cin} -> {cout} {columns:?}, {threads} threads: max abs diff {diff}, scale {scale}"
                    );
                }
            }
        }
    }

    /// A product whose weight is not a 3x3 convolution's (one zero tap made non-zero) is left to tract.
    #[test]
    fn leaves_other_products_alone() {
        let (n, cin, cout) = (4, 2, 3);
        let model =
            group_conv3x3_model(n, cin, cout, &values(9 * cin * cout, 1), &values(cout, 2), true, &[&[0, 1, 2, 3, 4]])
                .expect("model");
        let mut changed = model.clone();
        let w = changed.node_by_name("row0.0.w").expect("weight").id;
        let mut value = changed.outlet_fact(OutletId::new(w, 0)).unwrap().konst.clone().unwrap().into_tensor();
        // Row 0's product reads map rows 0 and 1; its output column 0 never reads column 4.
        value.try_as_plain_ram_mut().unwrap().as_slice_mut::<f32>().unwrap()[4 * cin * 5 * cout] = 0.5;
        let konst = changed.add_const("bad", value).unwrap();
        let mm = changed.node_by_name("row0.0.mm").unwrap().id;
        changed.add_edge(konst, InletId::new(mm, 1)).unwrap();
        assert_eq!(group_convolutions(&model).unwrap().len(), 1);
        assert_eq!(group_convolutions(&changed).unwrap().len(), 0);
    }

    /// The shipped seeded fast model: its 12 group convolutions found (6 a branch), and the model
    /// with them swapped against tract's own products, on one input of values 0..255.
    #[test]
    fn swapped_model_gives_tracts_descriptor() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bevplace-ref-fast.onnx");
        let typed = tract_onnx::onnx().model_for_path(&path).expect("model").into_typed().expect("typed");
        let typed = typed.into_decluttered().expect("decluttered");
        let found = group_convolutions(&typed).expect("match");
        assert_eq!(found.len(), 12, "3 blocks x 2 convolutions x 2 branches");
        let residual = found.iter().filter(|f| f.conv.shortcut_channels().is_some()).count();
        assert_eq!(residual, 4, "the ends of embed1 and embed2 with their shortcuts, 2 branches");
        let mut swapped = typed.clone();
        assert_eq!(swap_group_where(&mut swapped, |_| true).expect("swap"), 12);
        let mut s = 1u32;
        let pixels: Vec<f32> = (0..151 * 151)
            .map(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                (s >> 24) as f32
            })
            .collect();
        let input = Tensor::from_shape(&[1, 1, 151, 151], &pixels).expect("input");
        let run = |m: TypedModel| -> Vec<f32> {
            let plan = crate::model::optimize_with(m, Kernels::Tract).expect("optimize").into_runnable().expect("plan");
            let out = plan.run(tvec![input.clone().into()]).expect("run").remove(0);
            out.try_as_plain_ram().expect("plain").as_slice::<f32>().expect("f32").to_vec()
        };
        let (ours, theirs) = (run(swapped), run(typed));
        let dot: f64 = ours.iter().zip(&theirs).map(|(a, b)| *a as f64 * *b as f64).sum();
        let norm = |v: &[f32]| v.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
        let cosine = dot / (norm(&ours) * norm(&theirs));
        let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        println!("swapped vs tract's group products: cosine {cosine:.10}, max abs diff {diff:.2e}");
        assert!(cosine >= 0.99999 && diff <= 1e-4, "cosine {cosine}, max abs diff {diff}");
    }

    /// The gate: with AVX-512F or on aarch64 the shipped fast graph's 12 group convolutions (841
    /// keypoints) go to the project's kernel at 1 and 2 threads, and one on 210 keypoints does not;
    /// elsewhere none.
    #[test]
    fn swaps_only_where_ours_measured_faster() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bevplace-ref-fast.onnx");
        let typed = tract_onnx::onnx().model_for_path(&path).expect("model").into_typed().expect("typed");
        let typed = typed.into_decluttered().expect("decluttered");
        let ours = crate::model::kernels::group::avx512_here() || cfg!(target_arch = "aarch64");
        for threads in [1, 2] {
            assert_eq!(swap_group_convolutions(&mut typed.clone(), threads).expect("swap"), if ours { 12 } else { 0 });
        }
        let (cin, cout) = (4, 8);
        let small = group_conv3x3_model(
            210,
            cin,
            cout,
            &values(9 * cin * cout, 1),
            &values(cout, 2),
            true,
            &[&[0, 1], &[2], &[3, 4]],
        );
        assert_eq!(swap_group_convolutions(&mut small.expect("model"), 2).expect("swap"), 0);
    }
}
