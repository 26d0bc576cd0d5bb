//! The project's 5x5 convolution (`model::kernels`) against tract's own `Conv`, in one invocation:
//! `cargo run --release --example conv_bench -- [MODEL.onnx] [ROUNDS] [REPS]` (defaults: the shipped
//! seeded fast model, 5 rounds of 3 runs). Every distinct shape of the model's 5x5 convolutions, at
//! 1 and 2 threads, random input and weights. Three ways, in alternating rounds of REPS runs:
//! tract's `Conv` in a planned one-node graph; the same graph with the node swapped for the
//! project's (`ProjectConv5x5`: on the plan's executor, as in the loaded model); and (2 threads)
//! the kernel called directly with a thread started per call. Printed per shape: median ms of each,
//! GFLOP/s, tract / ours, the max abs difference from tract's relative to the largest output; then
//! the sum over the model's convolutions (each shape times its count).

use std::collections::BTreeMap;
use std::time::Instant;

use bevplace_edge::model::kernels::conv5::{conv5x5_model, plan_with_threads, Conv5x5, Threads};
use bevplace_edge::model::kernels::swap::{convolutions, swap_where};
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
    let model = tract_onnx::onnx().model_for_path(path)?.with_input_fact(0, f32::fact([1, 1, 151, 151]).into())?;
    let mut counts: BTreeMap<(usize, usize, usize, usize), usize> = BTreeMap::new();
    for (_, conv) in convolutions(&model.into_typed()?)? {
        *counts.entry(conv.shape()).or_default() += 1;
    }
    println!(
        "{path}: {} convolutions, {} shapes; {rounds} rounds of {reps} runs",
        counts.values().sum::<usize>(),
        counts.len()
    );
    println!("| cin -> cout, rows x cols (count) | threads | tract ms | ours ms | ours, thread spawned per call, ms | tract GFLOP/s | ours GFLOP/s | tract / ours | max abs diff / max abs |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut draw = Values::new();
    // Per thread count: summed ms over the model's convolutions (tract, ours, spawned).
    let mut sums: BTreeMap<usize, [f64; 3]> = BTreeMap::new();
    for (&(cin, cout, h, w), &count) in &counts {
        let weights = draw.take(cout * cin * 25);
        let input = draw.take(cin * h * w);
        let x: TValue = Tensor::from_shape(&[1, cin, h, w], &input)?.into();
        let gflop = 2.0 * (cout * cin * 25 * h * w) as f64 / 1e9;
        for threads in [1, 2] {
            let tract_plan = plan_with_threads(conv5x5_model(cin, cout, h, w, &weights)?, threads)?;
            let mut swapped = conv5x5_model(cin, cout, h, w, &weights)?;
            assert_eq!(swap_where(&mut swapped, |_| true)?, 1);
            let ours_plan = plan_with_threads(swapped, threads)?;
            let (mut tract_state, mut ours_state) =
                (TypedSimpleState::new(&tract_plan)?, TypedSimpleState::new(&ours_plan)?);
            let conv = Conv5x5::new(cin, cout, h, w, &weights)?;
            let mut spawned_out = vec![0.0f32; cout * h * w];
            let (mut t_tract, mut t_ours, mut t_spawn) = (vec![], vec![], vec![]);
            let (mut theirs, mut ours) = (vec![], vec![]);
            for _ in 0..rounds {
                for _ in 0..reps {
                    let start = Instant::now();
                    let out = tract_state.run(tvec![x.clone()])?.remove(0);
                    t_tract.push(start.elapsed().as_secs_f64() * 1e3);
                    theirs = values(&out)?;
                }
                for _ in 0..reps {
                    let start = Instant::now();
                    let out = ours_state.run(tvec![x.clone()])?.remove(0);
                    t_ours.push(start.elapsed().as_secs_f64() * 1e3);
                    ours = values(&out)?;
                }
                if threads > 1 {
                    for _ in 0..reps {
                        let start = Instant::now();
                        conv.run(&input, &mut spawned_out, Threads::Spawn(threads))?;
                        t_spawn.push(start.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
            let max_diff = |v: &[f32]| v.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            let diff = if threads > 1 { max_diff(&ours).max(max_diff(&spawned_out)) } else { max_diff(&ours) };
            let scale = theirs.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
            let (a, b) = (median(t_tract), median(t_ours));
            let c = if threads > 1 { median(t_spawn) } else { f64::NAN };
            let sum = sums.entry(threads).or_default();
            sum[0] += a * count as f64;
            sum[1] += b * count as f64;
            sum[2] += if threads > 1 { c } else { b } * count as f64;
            let spawned = if threads > 1 { format!("{c:.3}") } else { "-".into() };
            println!(
                "| {cin} -> {cout}, {h} x {w} ({count}) | {threads} | {a:.3} | {b:.3} | {spawned} | {:.1} | {:.1} | {:.2}x | {diff:.1e} / {scale:.2} |",
                gflop / (a / 1e3),
                gflop / (b / 1e3),
                a / b,
            );
        }
    }
    for (threads, [a, b, c]) in sums {
        println!("all of the model's convolutions, {threads} thread(s): tract {a:.1} ms, ours {b:.1} ms ({:.2}x), ours spawning threads {c:.1} ms", a / b);
    }
    Ok(())
}
