//! `bench`: inference time of the model on BEV images (median and p99 over repeated runs).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use bevplace_edge::bev::BevImage;

use super::{median, ModelArgs};

/// Arguments of `bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// BEV images to cycle through (default: the shipped fixture scenes).
    #[arg(long = "image")]
    images: Vec<PathBuf>,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct Report {
    model: String,
    threads: usize,
    runs: usize,
    inference_ms_median: f64,
    inference_ms_p99: f64,
}

/// Run `bench`.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    let paths = if args.images.is_empty() {
        ["scene_a", "scene_b", "scene_c"]
            .iter()
            .map(|n| PathBuf::from(format!("models/fixtures/bevplace-ref/{n}.png")))
            .collect()
    } else {
        args.images.clone()
    };
    let images = paths.iter().map(|p| BevImage::read_png(p)).collect::<Result<Vec<_>, _>>()?;
    let mut model = args.model.load()?;
    let mut out = model.new_descriptor();
    model.describe_into(&images[0], &mut out)?;
    let mut times = Vec::with_capacity(args.runs);
    for i in 0..args.runs {
        let start = Instant::now();
        model.describe_into(&images[i % images.len()], &mut out)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let p99 = {
        let mut sorted = times.clone();
        sorted.sort_by(f64::total_cmp);
        sorted[((sorted.len() as f64 * 0.99).ceil() as usize).clamp(1, sorted.len()) - 1]
    };
    let report = Report {
        model: args.model.model.display().to_string(),
        threads: model.spec().threads,
        runs: args.runs,
        inference_ms_median: median(&mut times),
        inference_ms_p99: p99,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{}: inference median {:.1} ms, p99 {:.1} ms over {} runs, {} threads",
            report.model, report.inference_ms_median, report.inference_ms_p99, report.runs, report.threads
        );
    }
    Ok(())
}
