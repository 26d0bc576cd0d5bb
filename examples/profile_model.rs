//! Per-operator time of a descriptor model in tract: `cargo run --release --example profile_model -- MODEL.onnx [RUNS] [TOP] [THREADS] [tract|conv5]`
//! (TOP: how many of the slowest nodes to list, default 40; THREADS: default 1; `tract`: tract's own
//! kernels everywhere, without the project's, `model::kernels`; `conv5`: the project's 5x5
//! convolutions only, tract's products in the group CNN). The inputs are
//! zeros of the shapes the model declares (a split model's parts too); the graph is optimised as the
//! loader does (`model::optimize_with`, `model::run_options`). First a table per operator kind: time a
//! run, share, nodes, the multiply-adds tract's cost model gives the kind's nodes (GFLOP = 2 x FMA)
//! and the rate; then the same per kind and node-name stem, then the TOP slowest nodes. The first run is a warm-up and not counted.

use std::collections::HashMap;
use std::time::Instant;

use bevplace_edge::model::kernels::Kernels;
use tract_onnx::prelude::*;

#[path = "support/graph_costs.rs"]
mod graph_costs;
use graph_costs::{node_fma, zero_inputs};

/// A node name's stem: up to its first digit, `_` or `.` (`conv_100.matmatmul` -> `conv`): what the
/// exporter named the node, so that the extractor's convolutions and the group CNN's products part.
fn stem(name: &str) -> &str {
    name.split(|c: char| c.is_ascii_digit() || c == '_' || c == '.').next().unwrap_or(name)
}

fn main() -> TractResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: profile_model MODEL.onnx [RUNS] [TOP] [THREADS] [tract|conv5]");
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3).max(2);
    let top: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(40);
    let threads: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let which = args.get(5).map_or("project", |s| s.as_str());
    let model = tract_onnx::onnx().model_for_path(path)?.into_typed()?;
    let inputs = zero_inputs(&model)?;
    let model = match which {
        "tract" => bevplace_edge::model::optimize_with(model, Kernels::Tract)?,
        "conv5" => {
            let mut model = model;
            bevplace_edge::model::kernels::swap::swap_convolutions(&mut model, threads)?;
            bevplace_edge::model::optimize_with(model, Kernels::Tract)?
        }
        _ => bevplace_edge::model::optimize_with(model, Kernels::Project { threads })?,
    };
    let fma: Vec<f64> =
        model.nodes.iter().map(|n| node_fma(&model, n).map(|f| f as f64)).collect::<TractResult<_>>()?;
    let options = RunOptions {
        executor: (threads > 1).then(|| multithread::Executor::multithread(threads)),
        ..bevplace_edge::model::run_options()
    };
    let plan = model.into_runnable_with_options(&options)?;
    let mut state = TypedSimpleState::new(&plan)?;
    // Per node id: (kind, name, ms summed over the counted runs).
    let mut per_node: HashMap<usize, (String, String, f64)> = HashMap::new();
    let mut totals = Vec::new();
    for run in 0..runs {
        let start = Instant::now();
        let mut times: Vec<(usize, String, String, f64)> = Vec::new();
        state.run_plan_with_eval(inputs.clone(), |ctx, op_state, node, inputs| {
            let t = Instant::now();
            let r = tract_core::plan::eval(ctx, op_state, node, inputs);
            times.push((node.id, node.op().name().to_string(), node.name.clone(), t.elapsed().as_secs_f64() * 1e3));
            r
        })?;
        totals.push(start.elapsed().as_secs_f64() * 1e3);
        if run > 0 {
            for (id, kind, name, ms) in times {
                per_node.entry(id).or_insert((kind, name, 0.0)).2 += ms;
            }
        }
    }
    let counted = (runs - 1) as f64;
    let total_ms: f64 = per_node.values().map(|n| n.2).sum::<f64>() / counted;
    let mut kinds: HashMap<&str, (f64, usize, f64)> = HashMap::new();
    for (id, (kind, _, ms)) in &per_node {
        let k = kinds.entry(kind.as_str()).or_default();
        k.0 += ms / counted;
        k.1 += 1;
        k.2 += fma[*id];
    }
    let mut kinds: Vec<_> = kinds.into_iter().collect();
    kinds.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    let kernels = match which {
        "tract" => "tract's kernels only",
        "conv5" => "with the project's 5x5 convolutions only",
        _ => "with the project's kernels",
    };
    println!("{path}: {threads} thread(s), {kernels}, run totals (ms): {totals:.1?}");
    println!("| kind | ms a run | share | nodes | GFLOP | GFLOP/s |");
    println!("|---|---|---|---|---|---|");
    for (kind, (ms, nodes, fma)) in &kinds {
        let gflop = 2.0 * fma / 1e9;
        let rate = if *fma > 0.0 { format!("{:.1}", gflop / (ms / 1e3)) } else { "-".into() };
        println!("| {kind} | {ms:.2} | {:.1}% | {nodes} | {gflop:.3} | {rate} |", 100.0 * ms / total_ms);
    }
    let gflop: f64 = 2.0 * fma.iter().sum::<f64>() / 1e9;
    println!("| all | {total_ms:.2} | 100% | {} | {gflop:.3} | {:.1} |", per_node.len(), gflop / (total_ms / 1e3));
    let mut stems: HashMap<(&str, &str), (f64, usize, f64)> = HashMap::new();
    for (id, (kind, name, ms)) in &per_node {
        let s = stems.entry((kind.as_str(), stem(name))).or_default();
        s.0 += ms / counted;
        s.1 += 1;
        s.2 += fma[*id];
    }
    let mut stems: Vec<_> = stems.into_iter().filter(|s| s.1 .0 >= total_ms / 200.0).collect();
    stems.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    println!("\nby kind and node-name stem (0.5% of the time or more):");
    println!("| kind | stem | ms a run | share | nodes | GFLOP | GFLOP/s |");
    println!("|---|---|---|---|---|---|---|");
    for ((kind, stem), (ms, nodes, fma)) in &stems {
        let gflop = 2.0 * fma / 1e9;
        let rate = if *fma > 0.0 { format!("{:.1}", gflop / (ms / 1e3)) } else { "-".into() };
        println!("| {kind} | {stem} | {ms:.2} | {:.1}% | {nodes} | {gflop:.3} | {rate} |", 100.0 * ms / total_ms);
    }
    println!();
    let mut rows: Vec<_> = per_node.into_iter().collect();
    rows.sort_by(|a, b| b.1 .2.total_cmp(&a.1 .2));
    for (id, (kind, name, ms)) in rows.iter().take(top) {
        let ms = ms / counted;
        let rate =
            if fma[*id] > 0.0 { format!("{:6.1} GFLOP/s", 2.0 * fma[*id] / 1e9 / (ms / 1e3)) } else { String::new() };
        println!("{ms:9.2} ms  {rate:>14}  {kind} {name}");
    }
    Ok(())
}
