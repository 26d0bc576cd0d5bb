//! Median run time of any single-input f32 ONNX model in tract:
//! `cargo run --release --example time_model -- MODEL.onnx [RUNS] [THREADS]`.

use std::time::Instant;

use tract_onnx::prelude::*;

fn main() -> TractResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: time_model MODEL.onnx [RUNS] [THREADS]");
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let model = tract_onnx::onnx().model_for_path(path)?.into_optimized()?;
    let shape: Vec<usize> = model.input_fact(0)?.shape.as_concrete().expect("concrete input").to_vec();
    let options = RunOptions {
        executor: (threads > 1).then(|| multithread::Executor::multithread(threads)),
        ..Default::default()
    };
    let plan = model.into_runnable_with_options(&options)?;
    let mut state = TypedSimpleState::new(&plan)?;
    let input: Tensor = Tensor::zero::<f32>(&shape)?;
    let mut times = Vec::new();
    for _ in 0..runs {
        let start = Instant::now();
        state.run(tvec![input.clone().into()])?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!("{path}: median {:.2} ms over {runs} runs ({threads} threads)", times[runs / 2]);
    Ok(())
}
