//! `bench`: inference time of the model on BEV images (median and p99 over repeated runs), or with
//! `--capture` every stage of the scan path over a replayed capture (see `bench_capture`).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::bev::BevImage;

use super::{bench_capture, median, ModelArgs};

/// Arguments of `bench`.
#[derive(Args)]
pub(crate) struct BenchArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// BEV images to cycle through (default: the shipped fixture scenes).
    #[arg(long = "image")]
    images: Vec<PathBuf>,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// Time every stage over this capture (pcap, pcapng or raw payloads) instead of images.
    #[arg(long)]
    capture: Option<PathBuf>,
    /// Run configuration giving the sensor, BEV, map and outputs for `--capture` (its model is
    /// replaced by `--model`).
    #[arg(long, default_value = "config/replay-demo.toml")]
    config: PathBuf,
    /// Replays of the capture for `--capture`.
    #[arg(long, default_value_t = 1)]
    passes: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Time the model twice in this one invocation, with the project's kernels and with tract's
    /// own (two loads), in alternating rounds of 5 runs each (`--runs` runs each).
    #[arg(long)]
    compare_kernels: bool,
}

#[derive(serde::Serialize)]
struct StageReport {
    model: String,
    capture: String,
    threads: usize,
    scans: usize,
    stages: Vec<StageLine>,
    inference_ms_median: f64,
    total_ms_median: f64,
    total_ms_p99: f64,
    peak_rss_kb: Option<u64>,
}

#[derive(serde::Serialize)]
struct StageLine {
    stage: &'static str,
    median_ms: f64,
    p99_ms: f64,
}

/// The process's peak resident set (VmHWM, kB), where the system says (Linux).
pub(super) fn peak_rss_kb() -> Option<u64> {
    status_kb("VmHWM:")
}

/// A kB field of /proc/self/status (Linux).
pub(super) fn status_kb(field: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find_map(|l| l.strip_prefix(field))?.trim().trim_end_matches("kB").trim().parse().ok()
}

fn p99(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((sorted.len() as f64 * 0.99).ceil() as usize).clamp(1, sorted.len()) - 1]
}

fn run_capture(args: &BenchArgs, capture: &std::path::Path) -> anyhow::Result<()> {
    anyhow::ensure!(args.passes > 0, "--passes must be at least 1");
    let times = bench_capture::measure(&args.model, &args.config, capture, args.passes)?;
    let column = |k: usize| times.rows.iter().map(|r| r[k]).collect::<Vec<f64>>();
    let stages: Vec<StageLine> = bench_capture::STAGES
        .iter()
        .enumerate()
        .map(|(k, &stage)| {
            let mut v = column(k);
            StageLine { stage, p99_ms: p99(&v), median_ms: median(&mut v) }
        })
        .collect();
    let mut totals: Vec<f64> = times.rows.iter().map(|r| r.iter().sum()).collect();
    let report = StageReport {
        model: args.model.model.display().to_string(),
        capture: capture.display().to_string(),
        threads: args.model.spec()?.threads,
        scans: times.rows.len(),
        inference_ms_median: stages[4].median_ms,
        total_ms_p99: p99(&totals),
        peak_rss_kb: peak_rss_kb(),
        total_ms_median: median(&mut totals),
        stages,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!("{} scans of {}, model {}, {} threads", report.scans, report.capture, report.model, report.threads);
    for s in &report.stages {
        println!("{:>10}: median {:9.3} ms, p99 {:9.3} ms", s.stage, s.median_ms, s.p99_ms);
    }
    println!("{:>10}: median {:9.3} ms, p99 {:9.3} ms", "total", report.total_ms_median, report.total_ms_p99);
    Ok(())
}

#[derive(serde::Serialize)]
struct Report {
    model: String,
    threads: usize,
    runs: usize,
    inference_ms_median: f64,
    inference_ms_p99: f64,
    peak_rss_kb: Option<u64>,
}

/// Run `bench`.
pub(crate) fn run(args: &BenchArgs) -> anyhow::Result<()> {
    if let Some(capture) = &args.capture {
        return run_capture(args, capture);
    }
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
    if args.compare_kernels {
        return compare_kernels(args, &images);
    }
    let mut model = args.model.load()?;
    let mut out = model.new_descriptor();
    model.describe_into(&images[0], &mut out)?;
    let mut times = Vec::with_capacity(args.runs);
    for i in 0..args.runs {
        let start = Instant::now();
        model.describe_into(&images[i % images.len()], &mut out)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let p99 = p99(&times);
    let report = Report {
        model: args.model.model.display().to_string(),
        threads: model.spec().threads,
        runs: args.runs,
        inference_ms_median: median(&mut times),
        inference_ms_p99: p99,
        peak_rss_kb: peak_rss_kb(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{}: inference median {:.1} ms, p99 {:.1} ms over {} runs, {} threads; peak RSS {}",
            report.model,
            report.inference_ms_median,
            report.inference_ms_p99,
            report.runs,
            report.threads,
            report.peak_rss_kb.map_or("unknown".into(), |kb| format!("{kb} kB"))
        );
    }
    Ok(())
}

#[derive(serde::Serialize)]
struct KernelsReport {
    model: String,
    threads: usize,
    runs: usize,
    project_ms_median: f64,
    tract_ms_median: f64,
    project_ms_rounds: Vec<f64>,
    tract_ms_rounds: Vec<f64>,
    /// The largest difference of a descriptor value between the two, over the images.
    max_abs_diff: f32,
}

/// `--compare-kernels`: the model loaded with the project's kernels and with tract's only, timed in
/// alternating rounds (ABBA order) on the same images.
fn compare_kernels(args: &BenchArgs, images: &[BevImage]) -> anyhow::Result<()> {
    const ROUND: usize = 5;
    let spec = args.model.spec()?;
    let load = |project_kernels| -> anyhow::Result<crate::model::DescriptorModel> {
        let spec = crate::model::ModelSpec { project_kernels, ..spec.clone() };
        Ok(crate::model::DescriptorModel::load(&args.model.model, &spec)?)
    };
    let mut models = [load(true)?, load(false)?];
    crate::memory::steady();
    let mut outs = [models[0].new_descriptor(), models[1].new_descriptor()];
    let mut max_abs_diff = 0.0f32;
    for image in images {
        for (model, out) in models.iter_mut().zip(&mut outs) {
            model.describe_into(image, out)?;
        }
        let diff = outs[0].values().iter().zip(outs[1].values()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        max_abs_diff = max_abs_diff.max(diff);
    }
    let rounds = args.runs.div_ceil(ROUND);
    let mut times = [Vec::new(), Vec::new()];
    let mut round_medians = [Vec::new(), Vec::new()];
    let mut next = 0;
    for r in 0..rounds {
        let order = if r % 2 == 0 { [0, 1] } else { [1, 0] };
        let runs = ROUND.min(args.runs - r * ROUND);
        for m in order {
            let mut round = Vec::with_capacity(runs);
            for i in 0..runs {
                let start = Instant::now();
                models[m].describe_into(&images[(next + i) % images.len()], &mut outs[m])?;
                round.push(start.elapsed().as_secs_f64() * 1e3);
            }
            times[m].extend_from_slice(&round);
            round_medians[m].push(median(&mut round));
        }
        next += runs;
    }
    let [mut project, mut tract] = times;
    let report = KernelsReport {
        model: args.model.model.display().to_string(),
        threads: spec.threads,
        runs: args.runs,
        project_ms_median: median(&mut project),
        tract_ms_median: median(&mut tract),
        project_ms_rounds: round_medians[0].clone(),
        tract_ms_rounds: round_medians[1].clone(),
        max_abs_diff,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{}, {} threads, {} runs each in rounds of {ROUND}: project's kernels median {:.1} ms (rounds {:.1?}), \
             tract's only {:.1} ms (rounds {:.1?}): {:.2}x; descriptors max abs diff {:.1e}",
            report.model,
            report.threads,
            report.runs,
            report.project_ms_median,
            report.project_ms_rounds,
            report.tract_ms_median,
            report.tract_ms_rounds,
            report.tract_ms_median / report.project_ms_median,
            report.max_abs_diff
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[cfg(target_os = "linux")]
    #[test]
    fn peak_rss_covers_a_touched_buffer() {
        let buffer = vec![1u8; 64 << 20];
        std::hint::black_box(&buffer);
        let peak = super::peak_rss_kb().expect("VmHWM on Linux");
        assert!(peak >= 64 * 1024, "peak {peak} kB with 64 MiB resident");
    }
}
