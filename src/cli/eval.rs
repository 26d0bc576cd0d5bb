//! `eval`: localisation quality of a map on a query set (recall, precision-recall, position errors).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::bev::BevImage;
use crate::dataset::{read_poses, FrameRange, Pose};
use crate::eval::{
    describe_images, error_stats, evaluate_queries, precision_recall, within_3_sigma, SigmaShare, Within3Sigma,
    POSE_SUCCESS,
};
use crate::localizer::Inference;
use crate::register::{rotate_image, Geometry};
use crate::rng::Rng;

use super::eval_bev::open_cache;
use super::input::{Frames, InputArgs};
use super::ModelArgs;

/// Arguments of `eval`.
#[derive(Args)]
pub(crate) struct EvalArgs {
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
    #[arg(long, default_value_t = crate::eval::POSITIVE_M)]
    positive_m: f64,
    /// Descriptor cache folder.
    #[arg(long, default_value = crate::eval::DEFAULT_CACHE_DIR)]
    cache_dir: PathBuf,
    /// Largest accepted top-1 feature distance (`map.accept_feature_distance`; `inf`: accept every
    /// match); default: the configuration's.
    #[arg(long)]
    accept_feature_distance: Option<f64>,
    /// Entries registered per query (`map.register_top_k`; 0: no registration); default: the
    /// configuration's.
    #[arg(long)]
    register_top_k: Option<usize>,
    /// Largest top-1 feature distance for a position without registration
    /// (`map.accept_unregistered_feature_distance`); default: the configuration's.
    #[arg(long)]
    accept_unregistered_feature_distance: Option<f64>,
    /// Lowest accepted registration score (`map.accept_registration_score`); default: the
    /// configuration's.
    #[arg(long)]
    accept_registration_score: Option<f64>,
    /// Least lead of the accepted registration over a competing one
    /// (`map.accept_registration_margin`); default: the configuration's.
    #[arg(long)]
    accept_registration_margin: Option<f64>,
    /// A `[map]` or `[model]` setting, `section.key=value` (repeatable), as in a configuration file.
    #[arg(long = "set")]
    set: Vec<String>,
    /// Rotate each query image about its sensor by a random angle from this seed (reported in
    /// errors.csv), so that heading is checked on every heading.
    #[arg(long)]
    rotate_queries: Option<u64>,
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
    registered: usize,
    pose_success_rate: f64,
    pose_error_median_m: f64,
    pose_error_p90_m: f64,
    yaw_error_median_deg: f64,
    yaw_error_p90_deg: f64,
    register_ms_median: f64,
    locate_ms_median: f64,
    recall_at_1_reranked: f64,
    recall_at_1_accepted: f64,
    without_positive: usize,
    false_fix_rate: f64,
    false_position_rate: f64,
    wrong_pose_rate: f64,
    reference_distance_error_p10_m: f64,
    reference_distance_error_median_m: f64,
    reference_distance_error_p90_m: f64,
    within_3_sigma: Within3Sigma,
    map_entries: usize,
    map_bytes: u64,
    encoding: &'static str,
}

impl EvalArgs {
    /// The `[map]` overrides these options give, then `--set`.
    fn overrides(&self) -> Vec<String> {
        let mut sets: Vec<String> = [
            ("accept_feature_distance", self.accept_feature_distance.map(|v| v.to_string())),
            ("register_top_k", self.register_top_k.map(|v| v.to_string())),
            ("accept_unregistered_feature_distance", self.accept_unregistered_feature_distance.map(|v| v.to_string())),
            ("accept_registration_score", self.accept_registration_score.map(|v| v.to_string())),
            ("accept_registration_margin", self.accept_registration_margin.map(|v| v.to_string())),
        ]
        .into_iter()
        .filter_map(|(key, value)| value.map(|v| format!("map.{key}={v}")))
        .collect();
        sets.extend(self.set.iter().cloned());
        sets
    }
}

/// Run `eval`.
pub(crate) fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let setup = super::offline_setup(&args.model, Some(&args.map), &args.input, &args.overrides(), Inference::Cached)?;
    let map = setup.map().context("a map")?.clone();
    let projection = setup.bev().context("the projection")?.clone();
    let poses = read_poses(&args.poses)?;
    let Frames { indices, mut described, mut images, .. } =
        args.input.describe(&setup, &args.cache_dir, args.frames, 1, Some(poses.len()), |_, _| {})?;
    let mut truth: Vec<Pose> = indices.iter().map(|&i| poses[i]).collect();
    let mut rotations = vec![0.0; images.len()];
    if let Some(seed) = args.rotate_queries {
        let geometry = Geometry::from_bev_params(&projection);
        let mut rng = Rng::new(seed);
        let mut rotated = BevImage::zeros(geometry.rows, geometry.cols);
        for ((image, pose), angle) in images.iter_mut().zip(&mut truth).zip(&mut rotations) {
            *angle = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            rotate_image(image, &geometry, *angle, &mut rotated);
            std::mem::swap(image, &mut rotated);
            // The rotated image is what the sensor sees yawed by -angle.
            pose.yaw -= *angle;
        }
        let model = &setup.sections().model.path;
        let mut cache = open_cache(&args.cache_dir, model, setup.spec().descriptor_dim)?;
        described = describe_images(model, &setup.spec(), &images, &mut cache, |_, _| {})?;
    }
    let positive_m = args.positive_m;
    let mut localizer = setup.localizer()?;
    let locator = localizer.locator().context("a map")?;
    let outcomes = evaluate_queries(locator, &images, &described.descriptors, &truth, positive_m);
    let answerable: Vec<_> = outcomes.iter().filter(|o| o.has_positive).collect();
    let share = |f: &dyn Fn(&&crate::eval::QueryOutcome) -> bool| {
        answerable.iter().filter(|o| f(o)).count() as f64 / answerable.len().max(1) as f64
    };
    let top1: Vec<f64> = answerable.iter().map(|o| o.top1_error_m).collect();
    let est: Vec<f64> = answerable.iter().filter_map(|o| o.estimate_error_m).collect();
    let (t_mean, t_med, t_p90) = error_stats(&top1);
    let (e_mean, e_med, e_p90) = error_stats(&est);
    let (curve, max_f1) = precision_recall(&outcomes);
    let poses_ok: Vec<(f64, f64)> = answerable.iter().filter_map(|o| o.pose_error).collect();
    let pose_errors: Vec<f64> = poses_ok.iter().map(|p| p.0).collect();
    let yaw_errors: Vec<f64> = poses_ok.iter().map(|p| p.1).collect();
    let (_, pose_med, pose_p90) = error_stats(&pose_errors);
    let (_, yaw_med, yaw_p90) = error_stats(&yaw_errors);
    let mut register_ms: Vec<f64> = outcomes.iter().map(|o| o.register_time.as_secs_f64() * 1e3).collect();
    let register_ms_median = super::median(&mut register_ms);
    let mut locate_ms: Vec<f64> = outcomes.iter().map(|o| o.locate_time.as_secs_f64() * 1e3).collect();
    let locate_ms_median = super::median(&mut locate_ms);
    let without: Vec<_> = outcomes.iter().filter(|o| !o.has_positive).collect();
    let rate = |f: &dyn Fn(&crate::eval::QueryOutcome) -> bool| {
        without.iter().filter(|o| f(o)).count() as f64 / without.len().max(1) as f64
    };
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
        registered: answerable.iter().filter(|o| o.registered).count(),
        pose_success_rate: share(&|o| o.pose_error.is_some_and(|(t, y)| t < POSE_SUCCESS.0 && y < POSE_SUCCESS.1)),
        pose_error_median_m: pose_med,
        pose_error_p90_m: pose_p90,
        yaw_error_median_deg: yaw_med,
        yaw_error_p90_deg: yaw_p90,
        register_ms_median,
        locate_ms_median,
        recall_at_1_reranked: share(&|o| o.reranked_correct),
        recall_at_1_accepted: share(&|o| o.fix_error_m.is_some_and(|e| e < positive_m)),
        without_positive: without.len(),
        false_fix_rate: rate(&|o| o.registered),
        false_position_rate: rate(&|o| o.fixed),
        wrong_pose_rate: outcomes
            .iter()
            .filter(|o| o.pose_error.is_some_and(|(t, y)| t >= POSE_SUCCESS.0 || y >= POSE_SUCCESS.1))
            .count() as f64
            / outcomes.len().max(1) as f64,
        reference_distance_error_p10_m: quantile(0.1),
        reference_distance_error_median_m: quantile(0.5),
        reference_distance_error_p90_m: quantile(0.9),
        within_3_sigma: within_3_sigma(&outcomes),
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
            "query,rotation_deg,top_feature_distance,top1_correct,has_positive,top1_error_m,estimate_error_m,\
             trilaterated,registration_score,registered,pose_error_m,yaw_error_deg,reranked_correct,fix_quality,\
             fix_error_m,fix_sigmas"
        )?;
        let opt = |v: Option<f64>| v.map(|e| e.to_string()).unwrap_or_default();
        for (i, o) in outcomes.iter().enumerate() {
            writeln!(
                errors,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                indices[i],
                rotations[i].to_degrees(),
                o.top_feature_distance,
                o.top1_correct,
                o.has_positive,
                o.top1_error_m,
                opt(o.estimate_error_m),
                o.trilaterated,
                opt(o.registration_score),
                o.registered,
                opt(o.pose_error.map(|p| p.0)),
                opt(o.pose_error.map(|p| p.1)),
                o.reranked_correct,
                o.fix_quality.map(|q| format!("{q:?}")).unwrap_or_default(),
                opt(o.fix_error_m),
                opt(o.fix_sigmas)
            )?;
        }
        let mut candidates = std::fs::File::create(dir.join("candidates.csv"))?;
        writeln!(
            candidates,
            "query,has_positive,rank,entry,feature_distance,score,runner_up,x,y,yaw,entry_m,nearest_entry_m,held,error_m,yaw_error_deg,accepted"
        )?;
        for (i, o) in outcomes.iter().enumerate() {
            for (rank, c) in o.candidates.iter().enumerate() {
                writeln!(
                    candidates,
                    "{},{},{rank},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    indices[i],
                    o.has_positive,
                    c.entry,
                    c.feature_distance,
                    c.score,
                    opt(c.runner_up),
                    c.pose[0],
                    c.pose[1],
                    c.pose[2],
                    c.entry_m,
                    c.nearest_entry_m,
                    c.held,
                    c.error_m,
                    c.yaw_error_deg,
                    c.accepted
                )?;
            }
        }
        let mut cdf = std::fs::File::create(dir.join("cdf.csv"))?;
        writeln!(cdf, "error_m,top1_share,estimate_share,registered_share")?;
        for step in 0..=100 {
            let x = step as f64 * 0.1;
            let frac = |v: &[f64]| v.iter().filter(|&&e| e <= x).count() as f64 / v.len().max(1) as f64;
            writeln!(cdf, "{x:.1},{},{},{}", frac(&top1), frac(&est), frac(&pose_errors))?;
        }
        super::plots::evaluation(dir, &outcomes, &curve);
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
            "registered pose: {} of {} answerable, success (< 2 m, < 5 deg) {:.4}, error median {pose_med:.3} m / \
             p90 {pose_p90:.3} m, yaw median {yaw_med:.3} deg / p90 {yaw_p90:.3} deg, registration {register_ms_median:.2} ms a query",
            summary.registered, summary.answerable, summary.pose_success_rate
        );
        println!(
            "recall@1 after re-ranking {:.4}, of fixes given at the thresholds {:.4}; of {} queries without a positive, {:.4} registered, {:.4} given any fix; \
             registered poses off by 2 m or 5 degrees or more: {:.4} of all queries",
            summary.recall_at_1_reranked,
            summary.recall_at_1_accepted,
            summary.without_positive,
            summary.false_fix_rate,
            summary.false_position_rate,
            summary.wrong_pose_rate
        );
        println!(
            "recovered minus true reference distance: p10 {:.2} m, median {:.2} m, p90 {:.2} m",
            summary.reference_distance_error_p10_m,
            summary.reference_distance_error_median_m,
            summary.reference_distance_error_p90_m
        );
        let w = &summary.within_3_sigma;
        let kind = |s: &SigmaShare| format!("{} of {} ({:.3})", s.within, s.fixes, s.share);
        println!(
            "fixes within 3 sigma of their covariance: registered {}, estimated {}, match-only {}",
            kind(&w.registered),
            kind(&w.estimated),
            kind(&w.match_only)
        );
        println!("map: {} entries, {} encoding, {} bytes", summary.map_entries, summary.encoding, summary.map_bytes);
    }
    Ok(())
}
