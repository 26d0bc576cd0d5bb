//! Marked work for counting guest instructions under qemu-user (tools/bench/qemu_insn): between
//! two `getpid` calls whose first argument is a label, the plugin's `mark=` option prints the count
//! so far. One thread throughout (the plugin's count is exact for a single-threaded guest).
//!
//! `qemu_count describe MODEL OUT.npy [--tract-kernels] IMAGE...`: the model loaded once
//! (`model.threads = 1`), then for image i marks 2i, its descriptor, mark 2i + 1; writes the
//! descriptors as float32 [N, D].
//!
//! `qemu_count convs MODEL [REPS]`: every distinct shape of the model's 5x5 convolutions, random
//! input and weights, as a one-node graph planned with tract's `Conv` and with `ProjectConv5x5`,
//! each run once unmarked, then REPS (default 1) runs between marks 4s, 4s + 1 (tract's) and
//! 4s + 2, 4s + 3 (the project's) for shape s; prints one line per shape naming its marks.
//!
//! `qemu_count profile MODEL [--tract-kernels]`: the ONNX file optimised as the loader does
//! (`model::optimize_with`, one thread), zeros of its declared input shapes, one run unmarked,
//! then one run with marks 2n, 2n + 1 around node n's evaluation; prints `node n KIND FMA NAME`
//! for each node (FMA: multiply-adds by tract's cost model) and `empty 2m 2m+1` for a pair of
//! marks with nothing between (the marks' own cost).
//!
//! `qemu_count groups MODEL [REPS]`: the same for every distinct shape of the model's group
//! convolutions (keypoints, channels, ReLU, fused shortcut): tract's slices, products and
//! concatenation as the fast export writes them, and the same graph with `ProjectGroupConv3x3`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bevplace_edge::bev::BevImage;
use bevplace_edge::model::kernels::conv5::{conv5x5_model, plan_with_threads};
use bevplace_edge::model::kernels::group::GroupConv3x3;
use bevplace_edge::model::kernels::group_graph::{add_shortcut_model, group_conv3x3_model};
use bevplace_edge::model::kernels::group_swap::{group_convolutions, swap_group_where};
use bevplace_edge::model::kernels::swap::{convolutions, swap_where};
use bevplace_edge::model::kernels::Kernels;
use bevplace_edge::model::{DescriptorModel, ModelSpec};
use tract_onnx::prelude::*;

#[path = "support/graph_costs.rs"]
mod graph_costs;
use graph_costs::{node_fma, zero_inputs};

#[path = "support/values.rs"]
mod values;
use values::Values;

/// The marker the plugin reports: `getpid` with `label` as its (ignored) first argument.
fn mark(label: u64) {
    // SAFETY: getpid takes no arguments and cannot fail; the extra register is ignored.
    unsafe { libc::syscall(libc::SYS_getpid, label) };
}

fn describe(model: &Path, out: &Path, tract_kernels: bool, images: &[PathBuf]) -> anyhow::Result<()> {
    let spec = ModelSpec { threads: 1, project_kernels: !tract_kernels, ..ModelSpec::default() };
    let mut model = DescriptorModel::load(model, &spec)?;
    let mut values = vec![];
    for (i, path) in images.iter().enumerate() {
        let image = BevImage::read_png(path)?;
        mark(2 * i as u64);
        let descriptor = model.describe(&image)?;
        mark(2 * i as u64 + 1);
        values.extend_from_slice(descriptor.values());
        println!("image {i}: {}", path.display());
    }
    bevplace_edge::npy::write_f32(out, &[images.len(), spec.descriptor_dim], &values)?;
    Ok(())
}

fn convs(model: &Path, reps: usize) -> TractResult<()> {
    let model = tract_onnx::onnx().model_for_path(model)?.with_input_fact(0, f32::fact([1, 1, 151, 151]).into())?;
    let mut counts: BTreeMap<(usize, usize, usize, usize), usize> = BTreeMap::new();
    for (_, conv) in convolutions(&model.into_typed()?)? {
        *counts.entry(conv.shape()).or_default() += 1;
    }
    let mut draw = Values::new();
    for (s, (&(cin, cout, h, w), &count)) in counts.iter().enumerate() {
        let weights = draw.take(cout * cin * 25);
        let x: TValue = Tensor::from_shape(&[1, cin, h, w], &draw.take(cin * h * w))?.into();
        let mut swapped = conv5x5_model(cin, cout, h, w, &weights)?;
        assert_eq!(swap_where(&mut swapped, |_| true)?, 1);
        let plans = [plan_with_threads(conv5x5_model(cin, cout, h, w, &weights)?, 1)?, plan_with_threads(swapped, 1)?];
        for (k, plan) in plans.iter().enumerate() {
            let mut state = TypedSimpleState::new(plan)?;
            state.run(tvec![x.clone()])?;
            let first = 4 * s as u64 + 2 * k as u64;
            mark(first);
            for _ in 0..reps {
                state.run(tvec![x.clone()])?;
            }
            mark(first + 1);
        }
        println!("shape {cin} {cout} {h} {w} count {count} reps {reps} marks {} {}", 4 * s, 4 * s + 2);
    }
    Ok(())
}

fn profile(path: &Path, tract_kernels: bool) -> TractResult<()> {
    let model = tract_onnx::onnx().model_for_path(path)?.into_typed()?;
    let inputs = zero_inputs(&model)?;
    let kernels = if tract_kernels { Kernels::Tract } else { Kernels::Project { threads: 1 } };
    let model = bevplace_edge::model::optimize_with(model, kernels)?;
    let plan = model.into_runnable_with_options(&bevplace_edge::model::run_options())?;
    let mut state = TypedSimpleState::new(&plan)?;
    state.run(inputs.clone())?;
    state.run_plan_with_eval(inputs, |ctx, op_state, node, inputs| {
        mark(2 * node.id as u64);
        let outputs = tract_core::plan::eval(ctx, op_state, node, inputs);
        mark(2 * node.id as u64 + 1);
        outputs
    })?;
    let empty = 2 * plan.model().nodes.len() as u64;
    mark(empty);
    mark(empty + 1);
    for node in &plan.model().nodes {
        let fma = node_fma(plan.model(), node)?;
        println!("node {} {} {fma} {}", node.id, node.op().name(), node.name);
    }
    println!("empty {empty} {}", empty + 1);
    Ok(())
}

fn groups(model: &Path, reps: usize) -> TractResult<()> {
    let model = tract_onnx::onnx().model_for_path(model)?.into_typed()?.into_decluttered()?;
    // (keypoints, cin, cout, ReLU), the shortcut's channels -> count.
    type Shape = ((usize, usize, usize, bool), Option<usize>);
    let mut counts: BTreeMap<Shape, usize> = BTreeMap::new();
    for found in group_convolutions(&model)? {
        *counts.entry((found.conv.shape(), found.conv.shortcut_channels())).or_default() += 1;
    }
    let mut draw = Values::new();
    for (s, (&((n, cin, cout, relu), shortcut), &count)) in counts.iter().enumerate() {
        let (weights, bias) = (draw.take(9 * cin * cout), draw.take(cout));
        let rows = draw.take(25 * n * cin);
        let mut inputs: TVec<TValue> = tvec![Tensor::from_shape(&[25 * n, cin], &rows)?.into()];
        let conv_relu = relu && shortcut.is_none();
        let mut graph = group_conv3x3_model(n, cin, cout, &weights, &bias, conv_relu, &[&[0, 1], &[2], &[3, 4]])?;
        if let Some(cs) = shortcut {
            let (w, b) = (draw.take(cs * cout), draw.take(cout));
            inputs.push(Tensor::from_shape(&[25 * n, cs], &draw.take(25 * n * cs))?.into());
            graph = add_shortcut_model(graph, cs, &w, &b, relu)?;
        }
        let mut swapped = graph.clone();
        let swaps = swap_group_where(&mut swapped, |_: &GroupConv3x3| true)?;
        assert_eq!(swaps, 1);
        let mut outputs = vec![];
        for (k, plan) in [plan_with_threads(graph, 1)?, plan_with_threads(swapped, 1)?].iter().enumerate() {
            let mut state = TypedSimpleState::new(plan)?;
            state.run(inputs.clone())?;
            let first = 4 * s as u64 + 2 * k as u64;
            mark(first);
            for _ in 0..reps {
                state.run(inputs.clone())?;
            }
            mark(first + 1);
            outputs.push(state.run(inputs.clone())?.remove(0).try_as_plain_ram()?.as_slice::<f32>()?.to_vec());
        }
        let diff = outputs[0].iter().zip(&outputs[1]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        println!(
            "group {n} {cin} {cout} relu {} shortcut {} count {count} reps {reps} marks {} {} diff {diff:.1e}",
            relu as u8,
            shortcut.unwrap_or(0),
            4 * s,
            4 * s + 2
        );
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: qemu_count describe MODEL OUT.npy [--tract-kernels] IMAGE... | convs MODEL [REPS] \
                 | groups MODEL [REPS] | profile MODEL [--tract-kernels]";
    match args.first().map(String::as_str) {
        Some("describe") if args.len() >= 4 => {
            let tract_kernels = args[3] == "--tract-kernels";
            let images: Vec<PathBuf> = args[3 + tract_kernels as usize..].iter().map(PathBuf::from).collect();
            anyhow::ensure!(!images.is_empty(), "{usage}");
            describe(Path::new(&args[1]), Path::new(&args[2]), tract_kernels, &images)
        }
        Some("convs") if args.len() >= 2 => {
            let reps = args.get(2).map_or(Ok(1), |s| s.parse())?;
            convs(Path::new(&args[1]), reps).map_err(|e| anyhow::anyhow!("{e:?}"))
        }
        Some("profile") if args.len() >= 2 => {
            let tract_kernels = args.get(2).is_some_and(|a| a == "--tract-kernels");
            profile(Path::new(&args[1]), tract_kernels).map_err(|e| anyhow::anyhow!("{e:?}"))
        }
        Some("groups") if args.len() >= 2 => {
            let reps = args.get(2).map_or(Ok(1), |s| s.parse())?;
            groups(Path::new(&args[1]), reps).map_err(|e| anyhow::anyhow!("{e:?}"))
        }
        _ => anyhow::bail!("{usage}"),
    }
}
