//! The project's group convolution (`model::kernels::group`) against tract's products as the fast
//! export writes them, in one invocation: `cargo run --release --example group_bench -- [MODEL.onnx]
//! [ROUNDS] [REPS]` (defaults: the shipped seeded fast model, 5 rounds of 3 runs). Every distinct
//! shape of the model's group convolutions, at 1 and 2 threads, random rows, weights and bias, in
//! alternating rounds of REPS runs: tract's slices, products and concatenation (the export's
//! default column groups {0, 1}, {2}, {3, 4}; with a residual block's 1x1 shortcut, its sum and ReLU
//! where the model fuses one) in a planned graph, and the same graph with them swapped for
//! `ProjectGroupConv3x3`. Printed per shape: median ms of each, GFLOP/s of the
//! multiply-adds inside the map, tract / ours, the max abs difference from tract's relative to the
//! largest output; then the sum over the model's group convolutions.

use std::collections::BTreeMap;
use std::time::Instant;

use bevplace_edge::model::kernels::conv5::plan_with_threads;
use bevplace_edge::model::kernels::group::GroupConv3x3;
use bevplace_edge::model::kernels::group_graph::{add_shortcut_model, group_conv3x3_model};
use bevplace_edge::model::kernels::group_swap::{group_convolutions, swap_group_where};
use tract_onnx::prelude::*;

#[path = "support/values.rs"]
mod values;
use values::Values;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn values(t: &TValue) -> TractResult<Vec<f32>> {
    Ok(t.try_as_plain_ram()?.as_slice::<f32>()?.to_vec())
}

fn main() -> TractResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).map_or("models/bevplace-ref-fast.onnx", |s| s.as_str());
    let rounds: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let reps: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let model = tract_onnx::onnx().model_for_path(path)?.into_typed()?.into_decluttered()?;
    // (keypoints, cin, cout, ReLU), the shortcut's channels -> count.
    type Shape = ((usize, usize, usize, bool), Option<usize>);
    let mut counts: BTreeMap<Shape, usize> = BTreeMap::new();
    for found in group_convolutions(&model)? {
        *counts.entry((found.conv.shape(), found.conv.shortcut_channels())).or_default() += 1;
    }
    println!(
        "{path}: {} group convolutions, {} shapes; {rounds} rounds of {reps} runs",
        counts.values().sum::<usize>(),
        counts.len()
    );
    println!("| keypoints, cin -> cout (count) | threads | tract ms | ours ms | tract GFLOP/s | ours GFLOP/s | tract / ours | max abs diff / max abs |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut draw = Values::new();
    let columns: &[&[usize]] = &[&[0, 1], &[2], &[3, 4]];
    let mut sums: BTreeMap<usize, [f64; 2]> = BTreeMap::new();
    for (&((n, cin, cout, relu), shortcut), &count) in &counts {
        let (weights, bias) = (draw.take(9 * cin * cout), draw.take(cout));
        let mut inputs: TVec<TValue> = tvec![Tensor::from_shape(&[25 * n, cin], &draw.take(25 * n * cin))?.into()];
        let short = shortcut.map(|cs| (cs, draw.take(cs * cout), draw.take(cout)));
        let mut conv = GroupConv3x3::new(n, cin, cout, &weights, &bias, relu && short.is_none())?;
        if let Some((cs, w, b)) = &short {
            inputs.push(Tensor::from_shape(&[25 * n, *cs], &draw.take(25 * n * cs))?.into());
            conv = conv.with_shortcut(*cs, w, b, relu)?;
        }
        let gflop = 2.0 * conv.multiply_adds() as f64 / 1e9;
        for threads in [1, 2] {
            let mut graph = group_conv3x3_model(n, cin, cout, &weights, &bias, relu && short.is_none(), columns)?;
            if let Some((cs, w, b)) = &short {
                graph = add_shortcut_model(graph, *cs, w, b, relu)?;
            }
            let mut swapped = graph.clone();
            assert_eq!(swap_group_where(&mut swapped, |_| true)?, 1);
            let (tract_plan, ours_plan) = (plan_with_threads(graph, threads)?, plan_with_threads(swapped, threads)?);
            let (mut tract_state, mut ours_state) =
                (TypedSimpleState::new(&tract_plan)?, TypedSimpleState::new(&ours_plan)?);
            let (mut t_tract, mut t_ours, mut theirs, mut ours) = (vec![], vec![], vec![], vec![]);
            for _ in 0..rounds {
                for _ in 0..reps {
                    let start = Instant::now();
                    let out = tract_state.run(inputs.clone())?.remove(0);
                    t_tract.push(start.elapsed().as_secs_f64() * 1e3);
                    theirs = values(&out)?;
                }
                for _ in 0..reps {
                    let start = Instant::now();
                    let out = ours_state.run(inputs.clone())?.remove(0);
                    t_ours.push(start.elapsed().as_secs_f64() * 1e3);
                    ours = values(&out)?;
                }
            }
            let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            let scale = theirs.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
            let (a, b) = (median(t_tract), median(t_ours));
            let sum = sums.entry(threads).or_default();
            sum[0] += a * count as f64;
            sum[1] += b * count as f64;
            let shortcut = shortcut.map_or(String::new(), |cs| format!(" + 1x1 of {cs}"));
            let relu = if relu { " + ReLU" } else { "" };
            println!(
                "| {n}, {cin} -> {cout}{shortcut}{relu} ({count}) | {threads} | {a:.3} | {b:.3} | {:.1} | {:.1} | {:.2}x | {diff:.1e} / {scale:.2} |",
                gflop / (a / 1e3),
                gflop / (b / 1e3),
                a / b
            );
        }
    }
    for (threads, [a, b]) in sums {
        println!(
            "all of the model's group convolutions, {threads} thread(s): tract {a:.1} ms, ours {b:.1} ms ({:.2}x)",
            a / b
        );
    }
    Ok(())
}
