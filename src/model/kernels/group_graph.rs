//! The fast export's group convolution as tract's own operators, built in Rust: the baseline that
//! [`super::group_swap`] replaces, for the equality tests and `examples/group_bench`.

use tract_core::internal::*;
use tract_core::ops::array::{Slice, TypedConcat};
use tract_core::ops::einsum::EinSum;

use super::group::CELLS;

/// A graph of one group convolution as the fast export writes it (tools/export/graph_fast.py
/// `conv3`, decluttered): rows [25 n, cin] -> [25 n, cout], one product per output map row and
/// column group of `columns` (e.g. `[&[0, 1], &[2], &[3, 4]]`), with weights `[3][3][cin][cout]`
/// and bias `[cout]`: tract's own operators for what [`super::group::GroupConv3x3`] computes, the baseline of
/// the equality tests and of `examples/group_bench`.
pub fn group_conv3x3_model(
    keypoints: usize,
    cin: usize,
    cout: usize,
    weights: &[f32],
    bias: &[f32],
    relu: bool,
    columns: &[&[usize]],
) -> TractResult<TypedModel> {
    use tract_core::ops::change_axes::AxisOp;
    let n = keypoints;
    ensure!(weights.len() == 9 * cin * cout && bias.len() == cout, "weights or bias of the wrong size");
    let mut model = TypedModel::default();
    let x = model.add_source("rows", f32::fact([CELLS * n, cin]))?;
    let map = tvec![n.to_dim(), 5.to_dim(), 5.to_dim()];
    let x4 = model.wire_node("map", AxisOp::Reshape(0, tvec![(CELLS * n).to_dim()], map), &[x])?[0];
    let span = |cols: &[usize]| (cols[0].saturating_sub(1), (cols[cols.len() - 1] + 2).min(5));
    let mut col_parts = vec![];
    for (g, cols) in columns.iter().enumerate() {
        let (lo, hi) = span(cols);
        col_parts.push(if (lo, hi) == (0, 5) {
            x4
        } else {
            model.wire_node(format!("cols{g}"), Slice::new(2, lo, hi), &[x4])?[0]
        });
    }
    let zero = model.add_const("zero", tensor2(&[[0.0f32]]))?;
    let mut outs = vec![];
    for s in 0..5usize {
        let (lo, hi) = (s.saturating_sub(1), (s + 2).min(5));
        for (g, (cols, &col_part)) in columns.iter().zip(&col_parts).enumerate() {
            let (tlo, thi) = span(cols);
            let name = format!("row{s}.{g}");
            let part = model.wire_node(format!("{name}.rows"), Slice::new(1, lo, hi), &[col_part])?[0];
            let (rr, cc, width) = (hi - lo, thi - tlo, cols.len() * cout);
            let mut mat = vec![0.0f32; rr * cc * cin * width];
            for r in 0..rr {
                for c in 0..cc {
                    for (j, &t) in cols.iter().enumerate() {
                        let (Some(kh), Some(kw)) = ((lo + r + 1).checked_sub(s), (tlo + c + 1).checked_sub(t)) else {
                            continue;
                        };
                        if kh >= 3 || kw >= 3 {
                            continue;
                        }
                        for ci in 0..cin {
                            let dst = ((r * cc + c) * cin + ci) * width + j * cout;
                            mat[dst..dst + cout].copy_from_slice(&weights[((kh * 3 + kw) * cin + ci) * cout..][..cout]);
                        }
                    }
                }
            }
            let mat = model.add_const(format!("{name}.w"), Tensor::from_shape(&[rr, cc, cin, width], &mat)?)?;
            let axes = "mbak,bakn->mn".parse()?;
            let y = model.wire_node(format!("{name}.mm"), EinSum::new(axes, f32::datum_type()), &[part, mat])?[0];
            let tiled: Vec<f32> = (0..cols.len()).flat_map(|_| bias.iter().copied()).collect();
            let b = model.add_const(format!("{name}.b"), Tensor::from_shape(&[1, width], &tiled)?)?;
            let mut y = model.wire_node(format!("{name}.bias"), tract_core::ops::math::add(), &[y, b])?[0];
            if relu {
                y = model.wire_node(format!("{name}.relu"), tract_core::ops::math::max(), &[y, zero])?[0];
            }
            outs.push(y);
        }
    }
    let y = model.wire_node("concat", TypedConcat::new(1), &outs)?[0];
    let shape = (tvec![n.to_dim(), (CELLS * cout).to_dim()], tvec![(CELLS * n).to_dim(), cout.to_dim()]);
    let y = model.wire_node("out", AxisOp::Reshape(0, shape.0, shape.1), &[y])?;
    model.select_output_outlets(&y)?;
    Ok(model)
}

/// `model` (a [`group_conv3x3_model`] without ReLU) as the end of a residual block: its output
/// plus a 1x1 convolution (weights `[cin][cout]`, bias `[cout]`) of a second input [25 n, cin], then
/// ReLU if `relu` (graph_fast.py `branch`).
pub fn add_shortcut_model(
    mut model: TypedModel,
    cin: usize,
    weights: &[f32],
    bias: &[f32],
    relu: bool,
) -> TractResult<TypedModel> {
    let y = model.output_outlets()?[0];
    let shape = model.outlet_fact(y)?.shape.as_concrete().map(|s| s.to_vec());
    let Some(&[rows, cout]) = shape.as_deref() else { bail!("the output is not [25 n, cout]") };
    ensure!(weights.len() == cin * cout && bias.len() == cout, "shortcut weights or bias of the wrong size");
    let x = model.add_source("x", f32::fact([rows, cin]))?;
    let w = model.add_const("short.w", Tensor::from_shape(&[cin, cout], weights)?)?;
    let s = model.wire_node("short.mm", EinSum::new("mk,kn->mn".parse()?, f32::datum_type()), &[x, w])?[0];
    let b = model.add_const("short.b", Tensor::from_shape(&[1, cout], bias)?)?;
    let s = model.wire_node("short.bias", tract_core::ops::math::add(), &[s, b])?[0];
    let mut y = model.wire_node("residual", tract_core::ops::math::add(), &[y, s])?[0];
    if relu {
        let zero = model.add_const("residual.zero", tensor2(&[[0.0f32]]))?;
        y = model.wire_node("residual.relu", tract_core::ops::math::max(), &[y, zero])?[0];
    }
    model.select_output_outlets(&[y])?;
    Ok(model)
}
