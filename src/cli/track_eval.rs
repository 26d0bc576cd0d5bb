//! `track-eval`: a recorded drive replayed frame by frame at 10 Hz on a simulated clock through the
//! tracker, with the global path's fixes arriving as late as they would on the robot.
//!
//! Clock: frame k of the drive is at k x 100 ms. The global path takes one frame at a time: started at
//! frame k (when it is free, and with `--global-every N` at least N frames after the previous start),
//! its fix becomes available at frame k + ceil(L / 100 ms), L the inference time (measured on this
//! machine, median) plus the measured retrieval and registration of that query, or `--global-latency-ms`.
//! At each frame the fixes that became available are offered to the tracker first, then the frame is
//! tracked and its fix scored.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use crate::dataset::{read_poses, FrameRange};
use crate::eval::{quantile, relative_drift};
use crate::fix::Fix;
use crate::fix::NoFixReason;
use crate::localizer::{Inference, StageTimes};
use crate::register::{wrap_angle, Pose2};
use crate::track::{GlobalCounts, GlobalOutcome, TrackInput};

use super::drive::{point_iterations, point_stats, track_drive, FRAME_S};
use super::input::{frame_points, Frames, InputArgs};
use super::ModelArgs;

/// Arguments of `track-eval`.
#[derive(Args)]
pub(crate) struct TrackEvalArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Map file (the database part of the sequence).
    #[arg(long, required_unless_present = "odometry_only")]
    map: Option<PathBuf>,
    #[command(flatten)]
    input: InputArgs,
    /// Poses of the frames, KITTI layout.
    #[arg(long)]
    poses: PathBuf,
    /// Frames of the drive, end-exclusive (default: all).
    #[arg(long)]
    frames: Option<FrameRange>,
    /// Start a global fix at most every N frames (default: whenever the global path is free).
    #[arg(long)]
    global_every: Option<usize>,
    /// Latency of every global fix (ms) instead of the measured one.
    #[arg(long)]
    global_latency_ms: Option<f64>,
    /// A `[track]`, `[map]` or `[model]` setting, `section.key=value` (repeatable); the rest are the
    /// defaults of `run`.
    #[arg(long = "set")]
    set: Vec<String>,
    /// Descriptor cache folder.
    #[arg(long, default_value = crate::eval::DEFAULT_CACHE_DIR)]
    cache_dir: PathBuf,
    /// Write track.csv and trajectory.png into this folder.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Only the odometry: no model, map or global fixes; prints its drift and cost.
    #[arg(long)]
    odometry_only: bool,
}

/// The odometry's figures both summaries report: KITTI drift against the poses, cost and breaks.
#[derive(serde::Serialize)]
struct OdometryFigures {
    drift_translation_pct: f64,
    drift_yaw_deg_per_100m: f64,
    drift_pairs: usize,
    track_ms_median: f64,
    track_ms_p99: f64,
    track_breaks: usize,
    /// What the odometry ran on: `points` or `images`.
    odometry_input: &'static str,
    /// The point odometry's ground at the last segment's start: the sensor's height above it (m)
    /// and its tilt (degrees).
    ground_height_m: Option<f64>,
    ground_tilt_deg: Option<f64>,
    /// Voxels in the point odometry's local map at the end, and points it refused when full.
    point_map_voxels: Option<usize>,
    point_map_refused: Option<u64>,
    /// The point registrations' work a scan, in iterations over its registered set (median, p99,
    /// max): a cost that does not depend on the machine or its load.
    point_iterations_median: Option<f64>,
    point_iterations_p99: Option<f64>,
    point_iterations_max: Option<f64>,
}

impl OdometryFigures {
    fn new(
        truth: &[Pose2],
        odometry: &[Option<(u32, Pose2)>],
        track_ms: &[f64],
        iterations: &[f64],
        breaks: usize,
        points: Option<crate::track::lidar::PointStats>,
    ) -> Self {
        let work = |q: f64| points.map(|_| quantile(iterations, q));
        let (drift_translation_pct, drift_yaw_deg_per_100m, drift_pairs) = relative_drift(truth, odometry);
        let ground = points.and_then(|p| p.ground);
        OdometryFigures {
            drift_translation_pct,
            drift_yaw_deg_per_100m,
            drift_pairs,
            track_ms_median: quantile(track_ms, 0.5),
            track_ms_p99: quantile(track_ms, 0.99),
            track_breaks: breaks,
            odometry_input: if points.is_some() { "points" } else { "images" },
            ground_height_m: ground.map(|g| g.height_m),
            ground_tilt_deg: ground.map(|g| g.tilt_rad().to_degrees()),
            point_map_voxels: points.map(|p| p.map_voxels),
            point_map_refused: points.map(|p| p.map_refused),
            point_iterations_median: work(0.5),
            point_iterations_p99: work(0.99),
            point_iterations_max: work(1.0),
        }
    }
}

#[derive(serde::Serialize)]
struct OdometrySummary {
    frames: usize,
    #[serde(flatten)]
    odometry: OdometryFigures,
    /// Median registration score of the tracked steps.
    score_median: f64,
}

#[derive(serde::Serialize)]
struct Summary {
    frames: usize,
    first_fix_frame: Option<usize>,
    fixed_fraction: f64,
    covered_frames: usize,
    error_median_m: f64,
    error_p90_m: f64,
    error_p99_m: f64,
    error_max_m: f64,
    yaw_error_median_deg: f64,
    yaw_error_p99_deg: f64,
    within_3_sigma: f64,
    /// The same for the tracked fixes alone (every fix above is one) and for the global path's fixes,
    /// scored against the truth of the scan each was computed from.
    within_3_sigma_tracked: f64,
    /// Over the covered frames only.
    within_3_sigma_tracked_covered: f64,
    within_3_sigma_global: f64,
    global_fixes: usize,
    /// Median stated position standard deviation (major axis, m) of each kind.
    sigma_median_tracked_m: f64,
    sigma_median_global_m: f64,
    #[serde(flatten)]
    odometry: OdometryFigures,
    relocalisations: u8,
    uncovered_frames: usize,
    uncovered_fixed: usize,
    uncovered_error_median_m: f64,
    uncovered_error_p90_m: f64,
    global_started: usize,
    global_latency_ms_median: f64,
    inference_ms_median: f64,
    global: GlobalCounts,
}

/// One frame of the replay.
struct Row {
    frame: usize,
    truth: Pose2,
    covered: bool,
    fix: Option<(Pose2, f64)>,
    /// Largest position standard deviation the fix stated (m).
    sigma_m: Option<f64>,
    odom: Option<(u32, Pose2)>,
    lost: Option<String>,
    global: Option<GlobalOutcome>,
}

/// Run `track-eval`.
pub(crate) fn run(args: &TrackEvalArgs) -> anyhow::Result<()> {
    if args.odometry_only {
        return odometry_only(args);
    }
    let map_path = args.map.as_ref().context("--map is required")?;
    let setup = super::offline_setup(&args.model, Some(map_path), &args.input, &args.set, Inference::Cached)?;
    anyhow::ensure!(setup.sections().track.enabled, "track.enabled=false: nothing to evaluate");
    let map = setup.map().context("a map")?.clone();
    let poses = read_poses(&args.poses)?;
    let Frames { indices, described, images, drive_starts, .. } =
        args.input.describe(&setup, &args.cache_dir, args.frames, 1, Some(poses.len()), |_, _| {})?;
    let inference_ms = inference_ms(&args.model, &described.times_ms, &images)?;
    let mut localizer = setup.localizer()?;
    let mut clouds = args.input.clouds()?;
    let mut schedule = setup.sections().track.global_schedule(clouds.is_some());

    let radius = map.reference_radius_m();
    let mut rows = Vec::with_capacity(images.len());
    let mut odometry = Vec::with_capacity(images.len());
    let mut track_ms = Vec::with_capacity(images.len());
    let mut iterations = Vec::with_capacity(images.len());
    let mut latencies = Vec::new();
    // Error and stated sigma of each global fix with a position.
    let mut global_fixes: Vec<(f64, f64)> = Vec::new();
    let mut pending: Vec<(usize, u64, Result<Fix, NoFixReason>)> = Vec::new();
    let mut free_at = 0usize;
    let mut last_start: Option<usize> = None;
    let mut outcomes = GlobalCounts::default();
    let mut breaks = 0;
    let time_of = |k: u64| k as f64 * FRAME_S;
    for (k, (&frame, image)) in indices.iter().zip(&images).enumerate() {
        let p = poses[frame];
        let truth = Pose2::new(p.position[0], p.position[1], p.yaw);
        let mut global = None;
        pending.sort_by_key(|g| g.0);
        while pending.first().is_some_and(|g| g.0 <= k) {
            let (_, scan, fix) = pending.remove(0);
            match localizer.correct(scan, time_of(scan), &fix) {
                Some(outcome) => {
                    outcomes.record(outcome);
                    global = Some(outcome);
                }
                None => outcomes.no_pose += 1,
            }
        }
        if k > 0 && drive_starts.contains(&k) {
            localizer.break_track();
        }
        let t = Instant::now();
        let input = TrackInput { image, points: frame_points(&mut clouds, frame)? };
        let tracked = localizer.track(k as u64, time_of(k as u64), input).context("tracking is on")?;
        track_ms.push(t.elapsed().as_secs_f64() * 1e3);
        iterations.extend(point_iterations(&localizer, &clouds));
        breaks += usize::from(tracked.lost.is_some());
        let odom = tracked.odom.map(|o| (o.segment, o.pose));
        odometry.push(odom);
        let fixed = tracked.fix.as_ref().ok();
        let fix = fixed.and_then(|f| {
            let pose = Pose2::new(f.position[0], f.position[1], f.yaw_rad?);
            Some((pose, (pose.x - truth.x).hypot(pose.y - truth.y)))
        });
        let sigma_m = fixed.map(Fix::sigma_major_m);
        let covered = !map.within(p.position, radius).is_empty();
        rows.push(Row { frame, truth, covered, fix, sigma_m, odom, lost: tracked.lost.map(|l| l.to_string()), global });

        let every = last_start.is_none_or(|s| k >= s + args.global_every.unwrap_or(1));
        let due = every && schedule.due(time_of(k as u64), fixed.is_some());
        if k >= free_at && due {
            schedule.started(time_of(k as u64));
            let mut times = StageTimes::default();
            let t = Instant::now();
            let located = localizer.global(image, Some(&described.descriptors[k]), &mut times);
            if let Ok(f) = &located {
                global_fixes.push(((f.position[0] - truth.x).hypot(f.position[1] - truth.y), f.sigma_major_m()));
            }
            let latency_ms = args.global_latency_ms.unwrap_or(inference_ms + t.elapsed().as_secs_f64() * 1e3);
            let ready = k + (latency_ms / (FRAME_S * 1e3)).ceil().max(1.0) as usize;
            pending.push((ready, k as u64, located));
            latencies.push(latency_ms);
            free_at = ready;
            last_start = Some(k);
        }
    }

    let truth: Vec<Pose2> = rows.iter().map(|r| r.truth).collect();
    let first_fix = rows.iter().position(|r| r.fix.is_some());
    let after: &[Row] = first_fix.map_or(&[], |i| &rows[i..]);
    let fixed_after = after.iter().filter(|r| r.fix.is_some()).count();
    let covered_errors: Vec<f64> = rows.iter().filter(|r| r.covered).filter_map(|r| r.fix.map(|f| f.1)).collect();
    let yaw_errors: Vec<f64> = rows
        .iter()
        .filter(|r| r.covered)
        .filter_map(|r| r.fix.map(|f| wrap_angle(f.0.yaw - r.truth.yaw).abs().to_degrees()))
        .collect();
    let uncovered: Vec<&Row> = rows.iter().filter(|r| !r.covered).collect();
    let scored = |r: &Row| r.fix.zip(r.sigma_m).map(|(f, s)| (f.1, s));
    let tracked: Vec<(f64, f64)> = rows.iter().filter_map(scored).collect();
    let tracked_covered: Vec<(f64, f64)> = rows.iter().filter(|r| r.covered).filter_map(scored).collect();
    let within =
        |fixes: &[(f64, f64)]| fixes.iter().filter(|(e, s)| *e <= 3.0 * s).count() as f64 / fixes.len().max(1) as f64;
    let sigmas = |fixes: &[(f64, f64)]| fixes.iter().map(|f| f.1).collect::<Vec<f64>>();
    let uncovered_errors: Vec<f64> = uncovered.iter().filter_map(|r| r.fix.map(|f| f.1)).collect();
    let summary = Summary {
        frames: rows.len(),
        first_fix_frame: first_fix.map(|i| rows[i].frame),
        fixed_fraction: fixed_after as f64 / after.len().max(1) as f64,
        covered_frames: rows.len() - uncovered.len(),
        error_median_m: quantile(&covered_errors, 0.5),
        error_p90_m: quantile(&covered_errors, 0.9),
        error_p99_m: quantile(&covered_errors, 0.99),
        error_max_m: quantile(&covered_errors, 1.0),
        yaw_error_median_deg: quantile(&yaw_errors, 0.5),
        yaw_error_p99_deg: quantile(&yaw_errors, 0.99),
        within_3_sigma: {
            let fixed: Vec<&Row> = rows.iter().filter(|r| r.fix.is_some()).collect();
            let inside = fixed.iter().filter(|r| r.fix.zip(r.sigma_m).is_some_and(|(f, s)| f.1 <= 3.0 * s)).count();
            inside as f64 / fixed.len().max(1) as f64
        },
        within_3_sigma_tracked: within(&tracked),
        within_3_sigma_tracked_covered: within(&tracked_covered),
        within_3_sigma_global: within(&global_fixes),
        global_fixes: global_fixes.len(),
        sigma_median_tracked_m: quantile(&sigmas(&tracked), 0.5),
        sigma_median_global_m: quantile(&sigmas(&global_fixes), 0.5),
        odometry: OdometryFigures::new(
            &truth,
            &odometry,
            &track_ms,
            &iterations,
            breaks,
            point_stats(&localizer, &clouds),
        ),
        relocalisations: localizer.tracking().map_or(0, |t| t.resets()),
        uncovered_frames: uncovered.len(),
        uncovered_fixed: uncovered_errors.len(),
        uncovered_error_median_m: quantile(&uncovered_errors, 0.5),
        uncovered_error_p90_m: quantile(&uncovered_errors, 0.9),
        global_started: latencies.len(),
        global_latency_ms_median: quantile(&latencies, 0.5),
        inference_ms_median: inference_ms,
        global: outcomes,
    };
    if let Some(dir) = &args.plots {
        write_outputs(dir, &rows)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        let s = &summary;
        println!(
            "{} frames, first fix at frame {:?}, fixed after it {:.4}; {} within the map's reference radius",
            s.frames, s.first_fix_frame, s.fixed_fraction, s.covered_frames
        );
        println!(
            "covered: error median {:.3} m, p90 {:.3} m, p99 {:.3} m, max {:.3} m; yaw median {:.3} deg; \
             {:.4} of all fixes within 3 stated sigma",
            s.error_median_m, s.error_p90_m, s.error_p99_m, s.error_max_m, s.yaw_error_median_deg, s.within_3_sigma
        );
        println!(
            "3 stated sigma cover {:.4} of the tracked fixes ({:.4} of the covered ones; sigma median {:.3} m) and \
             {:.4} of the {} global fixes (sigma median {:.3} m)",
            s.within_3_sigma_tracked,
            s.within_3_sigma_tracked_covered,
            s.sigma_median_tracked_m,
            s.within_3_sigma_global,
            s.global_fixes,
            s.sigma_median_global_m
        );
        println!(
            "uncovered: {} frames, {} fixed, error median {:.3} m, p90 {:.3} m",
            s.uncovered_frames, s.uncovered_fixed, s.uncovered_error_median_m, s.uncovered_error_p90_m
        );
        println!(
            "odometry alone: drift {:.3} % and {:.3} deg/100 m over {} KITTI segments; tracking {:.2} ms median, {} breaks",
            s.odometry.drift_translation_pct,
            s.odometry.drift_yaw_deg_per_100m,
            s.odometry.drift_pairs,
            s.odometry.track_ms_median,
            s.odometry.track_breaks
        );
        println!(
            "global: {} started, latency median {:.0} ms (inference {:.0} ms); {} relocalisations; outcomes {}",
            s.global_started,
            s.global_latency_ms_median,
            s.inference_ms_median,
            s.relocalisations,
            serde_json::to_string(&s.global)?
        );
    }
    Ok(())
}

/// `--odometry-only`: the odometry of every frame, its KITTI drift against the poses and its cost.
fn odometry_only(args: &TrackEvalArgs) -> anyhow::Result<()> {
    let mut set = args.set.clone();
    set.push("track.enabled=true".into());
    let setup = super::offline_setup(&args.model, None, &args.input, &set, Inference::Unchecked)?;
    let mut localizer = setup.localizer()?;
    let poses = read_poses(&args.poses)?;
    let frames = args.input.images(&mut localizer, args.frames, 1, Some(poses.len()))?;
    let mut clouds = args.input.clouds()?;
    let drive =
        track_drive(&mut localizer, &mut clouds, &frames.indices, &frames.images, &frames.drive_starts, |_| {})?;
    let (mut truth, mut odom, mut track_ms, mut rows) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut iterations = Vec::new();
    let mut scores = Vec::new();
    let mut breaks = 0;
    for (&frame, step) in frames.indices.iter().zip(drive) {
        let tracked = step.tracked;
        let p = poses[frame];
        let true_pose = Pose2::new(p.position[0], p.position[1], p.yaw);
        truth.push(true_pose);
        track_ms.push(step.ms);
        iterations.extend(step.iterations);
        let lost = tracked.lost.map(|l| l.to_string());
        breaks += usize::from(lost.is_some());
        scores.extend(tracked.odom.and_then(|o| o.score));
        let pose = tracked.odom.map(|o| (o.segment, o.pose));
        odom.push(pose);
        let (covered, fix, sigma_m, global) = (false, None, None, None);
        rows.push(Row { frame, truth: true_pose, covered, fix, sigma_m, odom: pose, lost, global });
    }
    if let Some(dir) = &args.plots {
        write_outputs(dir, &rows)?;
    }
    let s = OdometrySummary {
        frames: frames.indices.len(),
        odometry: OdometryFigures::new(&truth, &odom, &track_ms, &iterations, breaks, point_stats(&localizer, &clouds)),
        score_median: quantile(&scores, 0.5),
    };
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!(
            "{} frames: odometry on {} drift {:.3} % and {:.3} deg/100 m over {} KITTI segments; tracking {:.2} ms \
             median ({:.2} p99), {} breaks",
            s.frames,
            s.odometry.odometry_input,
            s.odometry.drift_translation_pct,
            s.odometry.drift_yaw_deg_per_100m,
            s.odometry.drift_pairs,
            s.odometry.track_ms_median,
            s.odometry.track_ms_p99,
            s.odometry.track_breaks
        );
    }
    Ok(())
}

/// Median inference time (ms): of the descriptors computed in this run, or measured on a few frames.
fn inference_ms(model: &ModelArgs, computed_ms: &[f64], images: &[crate::bev::BevImage]) -> anyhow::Result<f64> {
    let mut times = computed_ms.to_vec();
    if times.len() < 5 {
        let mut m = model.load()?;
        for image in images.iter().take(5) {
            let t = Instant::now();
            m.describe(image)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    anyhow::ensure!(!times.is_empty(), "no frames to time the model on");
    Ok(super::median(&mut times))
}

fn write_outputs(dir: &std::path::Path, rows: &[Row]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut csv = std::fs::File::create(dir.join("track.csv"))?;
    writeln!(
        csv,
        "frame,true_x,true_y,true_yaw_deg,covered,x,y,yaw_deg,error_m,global,segment,odom_x,odom_y,odom_yaw_deg,lost,sigma_m"
    )?;
    for r in rows {
        let (x, y, yaw, e) = match r.fix {
            Some((p, e)) => (p.x.to_string(), p.y.to_string(), p.yaw.to_degrees().to_string(), e.to_string()),
            None => Default::default(),
        };
        let g = r.global.map(|g| format!("{g:?}")).unwrap_or_default();
        let o =
            r.odom.map(|(s, p)| format!("{s},{},{},{}", p.x, p.y, p.yaw.to_degrees())).unwrap_or_else(|| ",,,".into());
        writeln!(
            csv,
            "{},{},{},{},{},{x},{y},{yaw},{e},{g},{o},{},{}",
            r.frame,
            r.truth.x,
            r.truth.y,
            r.truth.yaw.to_degrees(),
            r.covered,
            r.lost.as_deref().unwrap_or(""),
            r.sigma_m.map(|v| v.to_string()).unwrap_or_default()
        )?;
    }
    let truth: Vec<(f64, f64)> = rows.iter().map(|r| (r.truth.x, r.truth.y)).collect();
    let ours: Vec<(f64, f64, f64)> = rows.iter().filter_map(|r| r.fix.map(|(p, e)| (p.x, p.y, e))).collect();
    super::plots::trajectory(&dir.join("trajectory.png"), &truth, &ours, 1.5);
    Ok(())
}
