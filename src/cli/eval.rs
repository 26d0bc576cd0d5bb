//! `eval`: localisation quality of a map on a query set (recall, precision-recall, position errors).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use sha2::{Digest, Sha256};

use bevplace_edge::dataset::{read_positions, FrameRange};
use bevplace_edge::eval::{error_stats, evaluate_queries, precision_recall, write_plots};
use bevplace_edge::map::Map;

use super::input::{Frames, InputArgs};
use super::ModelArgs;

/// Arguments of `eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Map file.
    #[arg(long)]
    map: PathBuf,
    #[command(flatten)]
    input: InputArgs,
    /// Poses of the queries, KITTI layout.
    #[arg(long)]
    poses: PathBuf,
    /// Query frames, end-exclusive (default: all).
    #[arg(long)]
    frames: Option<FrameRange>,
    /// Evaluation radius (m): a query is answerable when a map entry lies within it, and its
    /// top-1 is correct within it (the paper's protocol: 5 m).
    #[arg(long, default_value_t = 5.0)]
    positive_m: f64,
    /// Descriptor cache folder.
    #[arg(long, default_value = "target/descriptor-cache")]
    cache_dir: PathBuf,
    /// Write pr.csv, errors.csv, cdf.csv and the PNG plots (cdf, pr, distances) into this folder.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct Summary {
    queries: usize,
    answerable: usize,
    recall_at_1: f64,
    recall_at_1pct: f64,
    max_f1: f64,
    top1_error_mean_m: f64,
    top1_error_median_m: f64,
    top1_error_p90_m: f64,
    estimate_error_mean_m: f64,
    estimate_error_median_m: f64,
    estimate_error_p90_m: f64,
    trilaterated: usize,
    reference_distance_error_p10_m: f64,
    reference_distance_error_median_m: f64,
    reference_distance_error_p90_m: f64,
    map_entries: usize,
    map_bytes: u64,
    encoding: &'static str,
}

/// Run `eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let model_bytes =
        std::fs::read(&args.model.model).with_context(|| format!("reading {}", args.model.model.display()))?;
    let map = Map::load(&args.map, Some(&Sha256::digest(&model_bytes).into()))?;
    match (args.input.projection()?, &map.header().projection) {
        (Some(query), Some(_)) => map.check_projection(&query, &args.map.display().to_string())?,
        (None, _) | (_, None) => {
            log::warn!("the projection of the map or of the queries is not recorded: they are assumed to match")
        }
    }
    let truth = read_positions(&args.poses)?;
    let Frames { indices, described, .. } =
        args.input.describe(&args.model, &args.cache_dir, args.frames, 1, truth.len(), |_, _| {})?;
    let truth: Vec<[f64; 2]> = indices.iter().map(|&i| truth[i]).collect();
    let positive_m = args.positive_m;
    let outcomes = evaluate_queries(&map, &described.descriptors, &truth, positive_m);
    let answerable: Vec<_> = outcomes.iter().filter(|o| o.has_positive).collect();
    let share = |f: &dyn Fn(&&bevplace_edge::eval::QueryOutcome) -> bool| {
        answerable.iter().filter(|o| f(o)).count() as f64 / answerable.len().max(1) as f64
    };
    let top1: Vec<f64> = answerable.iter().map(|o| o.top1_error_m).collect();
    let est: Vec<f64> = answerable.iter().filter_map(|o| o.estimate_error_m).collect();
    let (t_mean, t_med, t_p90) = error_stats(&top1);
    let (e_mean, e_med, e_p90) = error_stats(&est);
    let (curve, max_f1) = precision_recall(&outcomes);
    let mut recovery: Vec<f64> =
        answerable.iter().flat_map(|o| o.reference_distances.iter().map(|(t, r)| r - t)).collect();
    recovery.sort_by(f64::total_cmp);
    let quantile = |p: f64| recovery.get((p * recovery.len().saturating_sub(1) as f64).round() as usize).copied();
    let quantile = |p: f64| quantile(p).unwrap_or(f64::NAN);
    let summary = Summary {
        queries: outcomes.len(),
        answerable: answerable.len(),
        recall_at_1: share(&|o| o.top1_correct),
        recall_at_1pct: share(&|o| o.in_top_1pct),
        max_f1,
        top1_error_mean_m: t_mean,
        top1_error_median_m: t_med,
        top1_error_p90_m: t_p90,
        estimate_error_mean_m: e_mean,
        estimate_error_median_m: e_med,
        estimate_error_p90_m: e_p90,
        trilaterated: answerable.iter().filter(|o| o.trilaterated).count(),
        reference_distance_error_p10_m: quantile(0.1),
        reference_distance_error_median_m: quantile(0.5),
        reference_distance_error_p90_m: quantile(0.9),
        map_entries: map.entries().len(),
        map_bytes: map.file_bytes(),
        encoding: map.header().encoding.name(),
    };
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir)?;
        let mut pr = std::fs::File::create(dir.join("pr.csv"))?;
        writeln!(pr, "threshold,precision,recall")?;
        for p in &curve {
            writeln!(pr, "{},{},{}", p.threshold, p.precision, p.recall)?;
        }
        let mut errors = std::fs::File::create(dir.join("errors.csv"))?;
        writeln!(
            errors,
            "query,top_feature_distance,top1_correct,has_positive,top1_error_m,estimate_error_m,trilaterated"
        )?;
        for (i, o) in outcomes.iter().enumerate() {
            let est = o.estimate_error_m.map(|e| e.to_string()).unwrap_or_default();
            writeln!(
                errors,
                "{},{},{},{},{},{est},{}",
                indices[i], o.top_feature_distance, o.top1_correct, o.has_positive, o.top1_error_m, o.trilaterated
            )?;
        }
        let mut cdf = std::fs::File::create(dir.join("cdf.csv"))?;
        writeln!(cdf, "error_m,top1_share,estimate_share")?;
        for step in 0..=100 {
            let x = step as f64 * 0.1;
            let frac = |v: &[f64]| v.iter().filter(|&&e| e <= x).count() as f64 / v.len().max(1) as f64;
            writeln!(cdf, "{x:.1},{},{}", frac(&top1), frac(&est))?;
        }
        match write_plots(dir, &outcomes, &curve) {
            Ok(files) => {
                log::info!("plots: {}", files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "))
            }
            Err(e) => log::warn!("CSV written, PNG plots not: {e}"),
        }
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("{} queries, {} with a map entry within {positive_m} m", summary.queries, summary.answerable);
        println!(
            "recall@1 {:.4}, recall@1% {:.4}, max F1 {:.4}",
            summary.recall_at_1, summary.recall_at_1pct, summary.max_f1
        );
        println!("top-1 position error: mean {t_mean:.2} m, median {t_med:.2} m, p90 {t_p90:.2} m");
        println!(
            "estimated position error: mean {e_mean:.2} m, median {e_med:.2} m, p90 {e_p90:.2} m ({} trilaterated)",
            summary.trilaterated
        );
        println!(
            "recovered minus true reference distance: p10 {:.2} m, median {:.2} m, p90 {:.2} m",
            summary.reference_distance_error_p10_m,
            summary.reference_distance_error_median_m,
            summary.reference_distance_error_p90_m
        );
        println!("map: {} entries, {} encoding, {} bytes", summary.map_entries, summary.encoding, summary.map_bytes);
    }
    Ok(())
}
