//! Per-operator time of a descriptor model in tract: `cargo run --release --example profile_model -- MODEL.onnx [RUNS] [TOP] [THREADS]`
//! (TOP: how many of the slowest operators to list, default 40; THREADS: default 1). The inputs are
//! zeros of the shapes the model declares (a split model's parts too).

use std::collections::HashMap;
use std::time::Instant;

use tract_onnx::prelude::*;

fn main() -> TractResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: profile_model MODEL.onnx [RUNS] [TOP] [THREADS]");
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let top: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(40);
    let threads: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let model = tract_onnx::onnx().model_for_path(path)?.into_typed()?;
    let inputs = (0..model.inputs.len())
        .map(|i| {
            let shape = model.input_fact(i)?.shape.as_concrete().map(|s| s.to_vec());
            Ok(Tensor::zero::<f32>(&shape.ok_or_else(|| anyhow::anyhow!("input {i} has no concrete shape"))?)?.into())
        })
        .collect::<TractResult<TVec<TValue>>>()?;
    let model = model.into_optimized()?;
    let options = RunOptions {
        executor: (threads > 1).then(|| multithread::Executor::multithread(threads)),
        ..Default::default()
    };
    let plan = model.into_runnable_with_options(&options)?;
    let mut state = TypedSimpleState::new(&plan)?;
    let mut per_op: HashMap<String, (f64, usize)> = HashMap::new();
    let mut totals = Vec::new();
    for run in 0..runs {
        let start = Instant::now();
        let mut times: Vec<(String, f64)> = Vec::new();
        state.run_plan_with_eval(inputs.clone(), |ctx, op_state, node, inputs| {
            let t = Instant::now();
            let r = tract_core::plan::eval(ctx, op_state, node, inputs);
            times.push((format!("{} {}", node.op().name(), node.name), t.elapsed().as_secs_f64() * 1e3));
            r
        })?;
        totals.push(start.elapsed().as_secs_f64() * 1e3);
        if run > 0 {
            for (name, ms) in times {
                let e = per_op.entry(name).or_default();
                e.0 += ms / (runs - 1) as f64;
                e.1 += 1;
            }
        }
    }
    let mut rows: Vec<_> = per_op.into_iter().collect();
    rows.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    println!("run totals (ms): {totals:.1?}");
    for (name, (ms, n)) in rows.iter().take(top) {
        println!("{ms:9.2} ms  {:5} calls/run  {name}", n / (runs - 1).max(1));
    }
    Ok(())
}
