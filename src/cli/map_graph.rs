//! `map build` without `--poses`: the drive's poses from its own odometry, verified loop closures
//! and optionally GNSS positions through the pose graph (src/graph, docs/map.md "Maps without
//! poses"), and what the build writes about them: the poses, a JSON report and an SVG plot.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::MapConfig;
use crate::graph::anchor::{self, AnchorParams};
use crate::graph::gnss_log::{self, Clock, Dropped};
use crate::graph::loops::{self, Candidate, Drift, LoopParams, OdometryBetween, Refusal};
use crate::graph::solve::{optimise, SolveParams, DEFAULT_CAUCHY_C};
use crate::graph::{diagonal_information, Edge, EdgeKind, PoseGraph};
use crate::map::GeodeticOrigin;
use crate::register::{Geometry, Pose2, Registration};
use crate::track::Odom;

use super::drive::track_drive;
use super::input::{Frames, InputArgs};

/// Options of a build without poses.
#[derive(Args)]
pub(crate) struct GraphArgs {
    /// Without --poses: a frame's loop candidates are the frames at least this many before it.
    #[arg(long, default_value_t = 300)]
    loop_window: usize,
    /// Without --poses: loop candidates per frame, best by descriptor distance.
    #[arg(long, default_value_t = 2)]
    loop_top_k: usize,
    /// Without --poses: a loop's registration window and gate (m), default the map's reference
    /// radius: the two frames may lie this far apart (25 for the far side of a divided road;
    /// docs/map.md "The loop radius").
    #[arg(long)]
    loop_radius_m: Option<f64>,
    /// Without --poses: the loops' final Cauchy scale (standard deviations); 0: plain least squares.
    #[arg(long, default_value_t = DEFAULT_CAUCHY_C)]
    cauchy_c: f64,
    /// Without --poses: write the optimised poses here (KITTI layout, one line per frame of the range).
    #[arg(long)]
    write_poses: Option<PathBuf>,
    /// Without --poses: write the odometry's poses here (the graph's start), same layout.
    #[arg(long)]
    write_odometry: Option<PathBuf>,
    /// Without --poses: write the graph's report here (JSON).
    #[arg(long)]
    graph_report: Option<PathBuf>,
    /// Without --poses: write the graph before optimisation here (g2o's VERTEX_SE2 / EDGE_SE2 text,
    /// for other solvers; GNSS priors are not written).
    #[arg(long)]
    write_g2o: Option<PathBuf>,
    /// Without --poses: write the trajectory before and after the graph, with its loops (SVG).
    #[arg(long)]
    graph_plot: Option<PathBuf>,
    /// Without --poses: keep the odometry and the loops' registrations in this file (JSON) ...
    #[arg(long)]
    graph_cache: Option<PathBuf>,
    /// ... and with this, take them from it instead of computing them: the graph step alone runs
    /// again (its settings: --cauchy-c; the loop search's must be the cached run's).
    #[arg(long, requires = "graph_cache")]
    reuse: bool,
    /// Without --poses: GNSS positions as priors of the graph, from an NMEA log (GGA, with GST for
    /// the accuracy) or a CSV `time_s,lat_deg,lon_deg,sigma_m` on the scans' clock (docs/map.md,
    /// "GNSS anchoring"). The map's frame is then x east, y north at the first scan, its origin
    /// written in the map.
    #[arg(long)]
    gnss: Option<PathBuf>,
    /// With --gnss: a scan takes a position only between two samples at most this far from it (s).
    #[arg(long, default_value_t = 1.0)]
    gnss_max_gap: f64,
    /// With --gnss: the horizontal error (m) of HDOP 1, for a GGA without a GST of its time.
    #[arg(long, default_value_t = 3.0)]
    gnss_uere: f64,
    /// With --gnss: the antenna's position in the scan's frame, X,Y (m, forward and left).
    #[arg(long, default_value = "0,0", value_parser = parse_lever)]
    gnss_lever: [f64; 2],
}

fn parse_lever(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> =
        s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    match v[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err("expected X,Y in metres".into()),
    }
}

impl GraphArgs {
    /// Whether any option of a build without poses was given.
    pub(crate) fn any(&self) -> bool {
        self.write_poses.is_some()
            || self.write_odometry.is_some()
            || self.graph_report.is_some()
            || self.write_g2o.is_some()
            || self.graph_plot.is_some()
            || self.graph_cache.is_some()
            || self.gnss.is_some()
    }

    /// Whether the build is anchored to GNSS.
    pub(crate) fn anchored(&self) -> bool {
        self.gnss.is_some()
    }
}

/// The drive's poses and, with GNSS, the origin of their frame.
pub(crate) struct DrivePoses {
    pub(crate) poses: Vec<Pose2>,
    pub(crate) origin: Option<GeodeticOrigin>,
}

/// Standard deviations of an odometry step at rest: x and y (m), yaw (rad).
const STEP_FLOOR: (f64, f64) = (0.02, 0.001);
/// Standard deviations of the link across a break of the odometry (nothing is known of it).
const BREAK_SIGMA: (f64, f64) = (20.0, 1.0);
/// Added to a loop's registration covariance: x and y (m), yaw (rad).
const LOOP_FLOOR: (f64, f64) = (0.05, 0.002);
/// A loop whose final robust weight is below this was rejected by the loss.
const REJECTED_WEIGHT: f64 = 0.5;

/// A frame's odometry, as the graph uses it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Step {
    segment: u32,
    x: f64,
    y: f64,
    yaw: f64,
    /// Path length of the segment up to the frame (m).
    distance_m: f64,
}

impl Step {
    fn of(odom: &Odom) -> Self {
        Step { segment: odom.segment, x: odom.pose.x, y: odom.pose.y, yaw: odom.pose.yaw, distance_m: odom.distance_m }
    }

    fn pose(&self) -> Pose2 {
        Pose2::new(self.x, self.y, self.yaw)
    }
}

/// A registration, as the cache keeps it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Registered {
    x: f64,
    y: f64,
    yaw: f64,
    score: f64,
    covariance: [[f64; 3]; 3],
}

impl Registered {
    fn of(r: &Registration) -> Self {
        Registered { x: r.pose.x, y: r.pose.y, yaw: r.pose.yaw, score: r.score, covariance: r.covariance }
    }

    fn registration(&self) -> Registration {
        Registration {
            pose: Pose2::new(self.x, self.y, self.yaw),
            score: self.score,
            runner_up: None,
            covariance: self.covariance,
            overlap: 1.0,
        }
    }
}

/// What `--graph-cache` keeps: the slow stages' results and what they were computed from.
#[derive(serde::Serialize, serde::Deserialize)]
struct Cached {
    source: String,
    /// The first frame of the range and the number of frames.
    first: usize,
    frames: usize,
    loop_window: usize,
    loop_top_k: usize,
    window_m: f64,
    odometry_s: f64,
    candidates_s: f64,
    registration_s: f64,
    odometry: Vec<Option<Step>>,
    candidates: Vec<Candidate>,
    registrations: Vec<Option<Registered>>,
    /// Where each drive begins (frames of the range; caches of one drive have none).
    #[serde(default)]
    drive_starts: Vec<usize>,
    /// The odometry's settings it was tracked with ([`odometry_settings`]; older caches: empty).
    #[serde(default)]
    tracker: String,
}

/// The settings the odometry of a build depends on, as a cache records them.
fn odometry_settings(setup: &crate::localizer::Setup) -> String {
    let track = &setup.sections().track;
    format!("{:?} {:?}", track.odometry(), track.point_odometry())
}

/// One loop of the graph, as the report lists it.
#[derive(serde::Serialize)]
struct LoopRecord {
    /// Frames (indices into the range), older first.
    from: usize,
    to: usize,
    score: f64,
    feature_distance: f32,
    /// `to`'s pose in `from`'s frame, as registered (m, m, degrees).
    x: f64,
    y: f64,
    yaw_deg: f64,
    /// Its robust weight at the solution.
    weight: f64,
}

#[derive(serde::Serialize, Default)]
struct Refused {
    unregistered: usize,
    low_score: usize,
    gate: usize,
    inconsistent: usize,
    /// The best loop of its frame, without the support of its neighbours.
    unsupported: usize,
}

#[derive(serde::Serialize)]
struct Times {
    odometry_s: f64,
    candidates_s: f64,
    registration_s: f64,
    /// The second pass: loops sought by proximity on the first solution.
    proximity_s: f64,
    /// Every solve (the first, the one with the proximity loops, with --gnss the one with the priors).
    optimisation_s: f64,
    /// Loops (candidates, registration, verification) and optimisation.
    graph_s: f64,
}

/// The graph's report (`--graph-report`).
#[derive(serde::Serialize)]
struct GraphReport {
    frames: usize,
    path_m: f64,
    /// Odometry segments (a break starts one) and frames without odometry.
    segments: usize,
    untracked_frames: usize,
    /// Drives (`--pcap` given more than once), and the accepted loops between two of them.
    drives: usize,
    loops_between_drives: usize,
    loop_window_frames: usize,
    loop_top_k: usize,
    /// Candidates by descriptor retrieval.
    loops_proposed: usize,
    /// Registered at the acceptance score within the gate.
    loops_verified: usize,
    refused: Refused,
    /// Verified, consistent with the odometry, the best of its frame and supported by its
    /// neighbours: the graph's loops (the proximity pass's among them).
    loops_accepted: usize,
    /// The second pass: frames paired with their nearest on the first solution, those that passed
    /// the score and the gate, and those also supported (in the graph).
    proximity_proposed: usize,
    proximity_verified: usize,
    proximity_accepted: usize,
    /// Of those, the ones the robust loss took out (final weight below 0.5).
    loops_rejected_by_loss: usize,
    /// No loop in the graph: the map is the odometry's.
    odometry_only: bool,
    /// Without loops, the tracker's stated drift over the longest segment (m, 1 sigma).
    drift_bound_m: Option<f64>,
    /// Stages of the graduated Cauchy scale the solver ran.
    solver_stages: usize,
    cost_before: f64,
    cost_after: f64,
    time: Times,
    /// With --gnss: the positions and what the graph made of them.
    gnss: Option<GnssReport>,
    loops: Vec<LoopRecord>,
}

/// The GNSS part of the report.
#[derive(serde::Serialize)]
struct GnssReport {
    file: String,
    clock: Clock,
    /// Positions read, and the lines dropped by reason.
    samples: usize,
    dropped: Dropped,
    sigma_from_gst: usize,
    sigma_from_hdop: usize,
    scans_matched: usize,
    scans_unmatched: usize,
    /// The share of a sample each prior carries (scans' interval over the samples').
    share: f64,
    /// The motion that turned the loops' solution onto the positions (before the graph with them).
    alignment_x_m: f64,
    alignment_y_m: f64,
    alignment_yaw_deg: f64,
    /// Priors whose final robust weight is below 0.5.
    priors_rejected_by_loss: usize,
    /// RMS distance of the kept priors from their scans' antennas at the solution (m).
    residual_rms_m: f64,
    /// The map's origin: the first scan's position.
    origin_lat_deg: f64,
    origin_lon_deg: f64,
    origin_alt_m: f64,
    /// The solve with the priors.
    optimisation_s: f64,
}

/// The poses of the drive `frames` (every frame of the range, in order) from its odometry and loops.
/// `reference_radius_m` is the map's (the loops' registration window and gate unless
/// `--loop-radius-m` says otherwise).
pub(crate) fn drive_poses(
    args: &GraphArgs,
    setup: &crate::localizer::Setup,
    input: &InputArgs,
    frames: &Frames,
    reference_radius_m: f64,
) -> anyhow::Result<DrivePoses> {
    let n = frames.indices.len();
    anyhow::ensure!(n >= 2, "a drive of {n} frames: nothing to track");
    anyhow::ensure!(args.cauchy_c >= 0.0 && args.cauchy_c.is_finite(), "--cauchy-c must be a number >= 0");
    let window_m = args.loop_radius_m.unwrap_or(reference_radius_m);
    let projection =
        setup.bev().context("the projection of the images (--preset or --params) is needed to track them")?;
    let geometry = Geometry::from_bev_params(projection);
    anyhow::ensure!(window_m > 0.0 && window_m.is_finite(), "--loop-radius-m must be a number above 0");

    let fuse = setup.sections().track.fuse();
    let drift = Drift { fraction: fuse.drift_fraction, yaw_rad_per_m: fuse.yaw_drift_rad_per_m };
    let params = LoopParams {
        window_frames: args.loop_window.max(1),
        top_k: args.loop_top_k,
        max_feature_distance: MapConfig::DEFAULT_ACCEPT_FEATURE_DISTANCE,
        accept_score: MapConfig::DEFAULT_ACCEPT_REGISTRATION_SCORE,
        window_m,
        consistency_sigmas: 3.0,
    };
    let stages = match (&args.graph_cache, args.reuse) {
        (Some(path), true) => {
            let stages = read_cache(path)?;
            let first = frames.indices.first().copied().unwrap_or(0);
            let same = stages.source == frames.source
                && stages.first == first
                && stages.frames == n
                && stages.loop_window == params.window_frames
                && stages.loop_top_k == params.top_k
                && stages.window_m == window_m
                && (stages.tracker.is_empty() || stages.tracker == odometry_settings(setup))
                && (stages.drive_starts == frames.drive_starts
                    || stages.drive_starts.is_empty() && frames.drive_starts == [0]);
            anyhow::ensure!(
                same,
                "{} holds another input, loop search or odometry ({}, {} frames from {}, --loop-window {}, \
                 --loop-top-k {}, radius {} m, tracked with {}): build without --reuse",
                path.display(),
                stages.source,
                stages.frames,
                stages.first,
                stages.loop_window,
                stages.loop_top_k,
                stages.window_m,
                stages.tracker
            );
            eprintln!("odometry and loop registrations from {}", path.display());
            stages
        }
        _ => {
            let stages = slow_stages(setup, &geometry, input, frames, &params)?;
            if let Some(path) = &args.graph_cache {
                std::fs::write(path, serde_json::to_vec(&stages)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            stages
        }
    };
    let Cached { odometry: odom, candidates, odometry_s, candidates_s, registration_s, .. } = &stages;
    let (odometry_s, candidates_s, registration_s) = (*odometry_s, *candidates_s, *registration_s);
    let registrations: Vec<Option<Registration>> =
        stages.registrations.iter().map(|r| r.as_ref().map(Registered::registration)).collect();
    let mut graph = odometry_graph(odom, drift);

    let mut refused = Refused::default();
    let mut verified = 0;
    // The best-scoring loop of each frame.
    let mut best: Vec<Option<(Candidate, Registration)>> = vec![None; n];
    for (c, reg) in candidates.iter().zip(&registrations) {
        let outcome = loops::verify(reg.as_ref(), between(odom, c.reference, c.query), drift, &params);
        verified += usize::from(matches!(outcome, Ok(()) | Err(Refusal::Inconsistent)));
        match (outcome, reg) {
            (Ok(()), Some(reg)) => {
                if best[c.query].as_ref().is_none_or(|(_, b)| reg.score > b.score) {
                    best[c.query] = Some((*c, *reg));
                }
            }
            (Ok(()), None) | (Err(Refusal::Unregistered), _) => refused.unregistered += 1,
            (Err(Refusal::LowScore), _) => refused.low_score += 1,
            (Err(Refusal::Gate), _) => refused.gate += 1,
            (Err(Refusal::Inconsistent), _) => refused.inconsistent += 1,
        }
    }
    let verified_best: Vec<(Candidate, Registration)> = best.into_iter().flatten().collect();
    let as_loops: Vec<loops::Loop> = verified_best
        .iter()
        .map(|(c, reg)| loops::Loop { from: c.reference, to: c.query, measured: reg.pose })
        .collect();
    let support = loops::supported(&as_loops, |i, j| between(odom, i, j), drift, &params);
    refused.unsupported = support.iter().filter(|s| !**s).count();
    let mut accepted: Vec<(Candidate, Registration)> =
        verified_best.into_iter().zip(support).filter(|(_, s)| *s).map(|(l, _)| l).collect();
    place_pieces(&mut graph, odom, &accepted);
    let initial = graph.poses.clone();
    for (c, reg) in &accepted {
        graph.edges.push(loop_edge(c, reg)?);
    }
    let t = Instant::now();
    let solve = SolveParams { cauchy_c: (args.cauchy_c > 0.0).then_some(args.cauchy_c), ..SolveParams::default() };
    let mut solved = optimise(&mut graph, &solve)?;
    let mut optimisation_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let nearby = proximity_loops(&geometry, frames, &graph.poses, &accepted, odom, drift, &params)?;
    let proximity_s = t.elapsed().as_secs_f64();
    if !nearby.accepted.is_empty() {
        for (c, reg) in &nearby.accepted {
            graph.edges.push(loop_edge(c, reg)?);
        }
        accepted.extend(nearby.accepted.iter().copied());
        let t = Instant::now();
        solved = optimise(&mut graph, &solve)?;
        optimisation_s += t.elapsed().as_secs_f64();
    }
    if let Some(path) = &args.write_g2o {
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        let start = PoseGraph { poses: initial.clone(), edges: graph.edges.clone(), priors: Vec::new() };
        start
            .write_g2o(&mut out)
            .and_then(|()| std::io::Write::flush(&mut out))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let mut before = initial.clone();
    let (mut gnss, mut origin) = (None, None);
    if let Some(path) = &args.gnss {
        let anchored = anchor_to_gnss(args, path, &mut graph, &frames.times_s, &solve)?;
        before = anchored.before(&initial);
        optimisation_s += anchored.report.optimisation_s;
        (solved, origin, gnss) = (anchored.solved, Some(anchored.origin), Some(anchored.report));
    }

    // The odometry's n - 1 edges come first, then the loops.
    let first_loop = n - 1;
    let loops: Vec<LoopRecord> = accepted
        .iter()
        .zip(&solved.edge_weight[first_loop..first_loop + accepted.len()])
        .map(|((c, reg), &weight)| LoopRecord {
            from: c.reference,
            to: c.query,
            score: reg.score,
            feature_distance: c.feature_distance,
            x: reg.pose.x,
            y: reg.pose.y,
            yaw_deg: reg.pose.yaw.to_degrees(),
            weight,
        })
        .collect();
    let lengths = segment_lengths(odom);
    let path_m: f64 = lengths.iter().sum();
    let drive_of = |frame: usize| frames.drive_starts.partition_point(|&s| s <= frame);
    let loops_between_drives = accepted.iter().filter(|(c, _)| drive_of(c.reference) != drive_of(c.query)).count();
    let longest = lengths.iter().copied().fold(0.0, f64::max);
    let odometry_only = accepted.is_empty();
    let report = GraphReport {
        frames: n,
        path_m,
        segments: lengths.len(),
        untracked_frames: odom.iter().filter(|o| o.is_none()).count(),
        drives: frames.drive_starts.len(),
        loops_between_drives,
        loop_window_frames: params.window_frames,
        loop_top_k: params.top_k,
        loops_proposed: candidates.len(),
        loops_verified: verified,
        refused,
        loops_accepted: accepted.len(),
        proximity_proposed: nearby.proposed,
        proximity_verified: nearby.verified,
        proximity_accepted: nearby.accepted.len(),
        loops_rejected_by_loss: loops.iter().filter(|l| l.weight < REJECTED_WEIGHT).count(),
        odometry_only,
        drift_bound_m: odometry_only.then(|| drift.fraction * longest + drift.yaw_rad_per_m * longest * longest / 2.0),
        solver_stages: solved.stages,
        cost_before: solved.cost_before,
        cost_after: solved.cost_after,
        gnss,
        time: Times {
            odometry_s,
            candidates_s,
            registration_s,
            proximity_s,
            optimisation_s,
            graph_s: candidates_s + registration_s + proximity_s + optimisation_s,
        },
        loops,
    };
    eprintln!(
        "graph: {} frames, {:.0} m, {} segments; loops {} proposed, {} verified, {} accepted, {} rejected by the loss; \
         graph step {:.1} s (optimisation {:.2} s, {} stages of the loss)",
        report.frames,
        report.path_m,
        report.segments,
        report.loops_proposed,
        report.loops_verified,
        report.loops_accepted,
        report.loops_rejected_by_loss,
        report.time.graph_s,
        report.time.optimisation_s,
        report.solver_stages
    );
    if let Some(g) = &report.gnss {
        eprintln!(
            "gnss: {} positions ({} lines dropped), {} of {} scans matched, {} rejected by the loss, residual rms {:.2} m; \
             origin {:.7} {:.7} {:.1} m",
            g.samples,
            g.dropped.total(),
            g.scans_matched,
            g.scans_matched + g.scans_unmatched,
            g.priors_rejected_by_loss,
            g.residual_rms_m,
            g.origin_lat_deg,
            g.origin_lon_deg,
            g.origin_alt_m
        );
    }
    if let Some(bound) = report.drift_bound_m {
        eprintln!(
            "no loop: the map is the odometry's alone; its stated drift over the longest segment ({longest:.0} m) is \
             {bound:.1} m (1 sigma)"
        );
    }
    if let Some(path) = &args.write_poses {
        write_kitti_poses(path, &graph.poses)?;
    }
    if let Some(path) = &args.write_odometry {
        write_kitti_poses(path, &initial)?;
    }
    if let Some(path) = &args.graph_report {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.graph_plot {
        let svg = plot(&before, &graph.poses, &report.loops);
        std::fs::write(path, svg).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(DrivePoses { poses: graph.poses, origin })
}

/// What anchoring the graph to GNSS made.
struct Anchored {
    solved: crate::graph::solve::Solved,
    origin: GeodeticOrigin,
    report: GnssReport,
    /// The alignment, and the plane position of the first scan that the origin moved to.
    motion: Pose2,
    shift: [f64; 2],
}

impl Anchored {
    /// The odometry moved as the alignment moved the loops' solution, for the plot.
    fn before(&self, odometry: &[Pose2]) -> Vec<Pose2> {
        let shift = Pose2::new(-self.shift[0], -self.shift[1], 0.0);
        odometry.iter().map(|p| shift.compose(&self.motion.compose(p))).collect()
    }
}

/// The GNSS positions of `path` as priors of `graph` (solved with its loops): matched to the scans
/// at `times_s`, the graph turned onto them, solved again with them, and carried onto the plane
/// at its first pose, which is the map's origin.
fn anchor_to_gnss(
    args: &GraphArgs,
    path: &Path,
    graph: &mut PoseGraph,
    times_s: &[f64],
    solve: &SolveParams,
) -> anyhow::Result<Anchored> {
    anyhow::ensure!(
        args.gnss_max_gap > 0.0 && args.gnss_max_gap.is_finite(),
        "--gnss-max-gap must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.gnss_uere > 0.0 && args.gnss_uere.is_finite(),
        "--gnss-uere must be a positive number of metres"
    );
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let log = gnss_log::parse(&String::from_utf8_lossy(&text), args.gnss_uere)
        .with_context(|| format!("{}", path.display()))?;
    let params = AnchorParams { max_gap_s: args.gnss_max_gap, lever_m: args.gnss_lever };
    let matched = anchor::match_scans(&log, times_s, &params)?;
    let motion = anchor::align(&graph.poses, &matched.priors)?;
    graph.poses = graph.poses.iter().map(|p| motion.compose(p)).collect();
    graph.priors = matched.priors.clone();
    let t = Instant::now();
    let solved = optimise(graph, solve)?;
    let optimisation_s = t.elapsed().as_secs_f64();
    let residual_rms_m = {
        let distances: Vec<f64> = graph
            .priors
            .iter()
            .zip(&solved.prior_weight)
            .filter(|(_, w)| **w >= REJECTED_WEIGHT)
            .map(|(p, _)| {
                let a = anchor::antenna(&graph.poses[p.node], p.lever);
                (a[0] - p.position[0]).powi(2) + (a[1] - p.position[1]).powi(2)
            })
            .collect();
        (distances.iter().sum::<f64>() / distances.len().max(1) as f64).sqrt()
    };
    let shift = [graph.poses[0].x, graph.poses[0].y];
    let (origin, carried) = anchor::recentre(&matched.plane, &graph.poses)?;
    graph.poses = carried;
    let report = GnssReport {
        file: path.display().to_string(),
        clock: log.clock,
        samples: log.samples.len(),
        dropped: log.dropped.clone(),
        sigma_from_gst: log.sigma_from_gst,
        sigma_from_hdop: log.sigma_from_hdop,
        scans_matched: matched.priors.len(),
        scans_unmatched: matched.unmatched,
        share: matched.share,
        alignment_x_m: motion.x,
        alignment_y_m: motion.y,
        alignment_yaw_deg: motion.yaw.to_degrees(),
        priors_rejected_by_loss: solved.prior_weight.iter().filter(|w| **w < REJECTED_WEIGHT).count(),
        residual_rms_m,
        origin_lat_deg: origin.lat_deg,
        origin_lon_deg: origin.lon_deg,
        origin_alt_m: origin.alt_m,
        optimisation_s,
    };
    Ok(Anchored { solved, origin, report, motion, shift })
}

/// The odometry over the drive, the loop candidates and their registrations.
fn slow_stages(
    setup: &crate::localizer::Setup,
    geometry: &Geometry,
    input: &InputArgs,
    frames: &Frames,
    params: &LoopParams,
) -> anyhow::Result<Cached> {
    let n = frames.indices.len();
    let t = Instant::now();
    let mut localizer = setup.localizer()?;
    let mut clouds = input.clouds()?;
    let bar = stage_bar(n, "odometry");
    let drive = track_drive(&mut localizer, &mut clouds, &frames.indices, &frames.images, &frames.drive_starts, |k| {
        bar.set_position(k as u64)
    })?;
    bar.finish_and_clear();
    let odometry_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let candidates = if params.top_k == 0 {
        Vec::new()
    } else {
        loops::candidates(&frames.described.descriptors, &frames.drive_starts, params)
    };
    let candidates_s = t.elapsed().as_secs_f64();
    eprintln!("loops: {} candidates in {candidates_s:.1} s; registering them", candidates.len());
    let t = Instant::now();
    let window = loops::loop_window(params);
    let pairs: Vec<_> = candidates.iter().map(|c| (c.query, c.reference, window)).collect();
    let registrations = loops::register(geometry, &frames.images, &pairs, params).map_err(anyhow::Error::msg)?;
    let odometry: Vec<Option<Step>> = drive.iter().map(|s| s.tracked.odom.as_ref().map(Step::of)).collect();
    let registration_s = t.elapsed().as_secs_f64();
    Ok(Cached {
        source: frames.source.clone(),
        first: frames.indices.first().copied().unwrap_or(0),
        frames: n,
        loop_window: params.window_frames,
        loop_top_k: params.top_k,
        window_m: params.window_m,
        odometry_s,
        candidates_s,
        registration_s,
        odometry,
        candidates,
        registrations: registrations.iter().map(|r| r.as_ref().map(Registered::of)).collect(),
        drive_starts: frames.drive_starts.clone(),
        tracker: odometry_settings(setup),
    })
}

fn read_cache(path: &Path) -> anyhow::Result<Cached> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{}: not a graph cache of this version", path.display()))
}

fn stage_bar(len: usize, stage: &str) -> ProgressBar {
    ProgressBar::new(len as u64).with_style(
        ProgressStyle::with_template(&format!("{stage} {{bar:40}} {{pos}}/{{len}}, {{eta}} left"))
            .expect("valid template"),
    )
}

/// The graph's edge of the loop `c`, older frame first.
fn loop_edge(c: &Candidate, reg: &Registration) -> anyhow::Result<Edge> {
    Ok(Edge {
        from: c.reference,
        to: c.query,
        measured: reg.pose,
        information: loop_information(reg)?,
        kind: EdgeKind::Loop,
    })
}

/// A loop's information: the inverse of its registration's covariance plus the floor.
fn loop_information(reg: &Registration) -> anyhow::Result<nalgebra::Matrix3<f64>> {
    let cv = nalgebra::Matrix3::from_fn(|a, b| reg.covariance[a][b]);
    let floor = nalgebra::Vector3::new(LOOP_FLOOR.0.powi(2), LOOP_FLOOR.0.powi(2), LOOP_FLOOR.1.powi(2));
    let information = (cv + nalgebra::Matrix3::from_diagonal(&floor)).try_inverse().context("a loop's covariance")?;
    Ok((information + information.transpose()) / 2.0)
}

/// The odometry's graph: a node a frame, each step's information from the tracker's drift per metre
/// of the step (with a floor at rest), and a weak link across a break (or an untracked frame).
fn odometry_graph(odom: &[Option<Step>], drift: Drift) -> PoseGraph {
    let mut steps = vec![(Pose2::default(), diagonal_information(BREAK_SIGMA.0, BREAK_SIGMA.1))];
    for k in 1..odom.len() {
        let step = match (odom[k - 1], odom[k]) {
            (Some(a), Some(b)) if a.segment == b.segment => {
                let step = a.pose().inverse().compose(&b.pose());
                let length = step.x.hypot(step.y);
                let sigma_m = (drift.fraction * length).max(STEP_FLOOR.0);
                let sigma_yaw = (drift.yaw_rad_per_m * length).max(STEP_FLOOR.1);
                (step, diagonal_information(sigma_m, sigma_yaw))
            }
            _ => (Pose2::default(), diagonal_information(BREAK_SIGMA.0, BREAK_SIGMA.1)),
        };
        steps.push(step);
    }
    let mut poses = vec![Pose2::default()];
    for k in 1..odom.len() {
        poses.push(poses[k - 1].compose(&steps[k].0));
    }
    PoseGraph::chain(poses, |k| steps[k].1)
}

/// Every this many frames, a loop is sought by proximity on the first solution.
const PROXIMITY_EVERY: usize = 2;
/// The window of a proximity loop's registration around the first solution's relative pose: m, rad.
const PROXIMITY_WINDOW: (f64, f64) = (5.0, 0.2);

/// The second pass of the loop search ([`loops::proximity_pairs`]) and what came of it.
struct Proximity {
    proposed: usize,
    /// Registered with the loops' score and gate.
    verified: usize,
    accepted: Vec<(Candidate, Registration)>,
}

/// Loops sought near each frame on the first solution `poses`, registered and verified as the
/// retrieved ones (score, gate, and the support of neighbouring loops, the retrieved ones counted).
fn proximity_loops(
    geometry: &Geometry,
    frames: &Frames,
    poses: &[Pose2],
    retrieved: &[(Candidate, Registration)],
    odom: &[Option<Step>],
    drift: Drift,
    params: &LoopParams,
) -> anyhow::Result<Proximity> {
    let linked: std::collections::HashSet<(usize, usize)> =
        retrieved.iter().map(|(c, _)| (c.query, c.reference)).collect();
    let pairs = loops::proximity_pairs(poses, &frames.drive_starts, &linked, PROXIMITY_EVERY, PROXIMITY_WINDOW, params);
    let registrations = loops::register(geometry, &frames.images, &pairs, params).map_err(anyhow::Error::msg)?;
    let descriptors = &frames.described.descriptors;
    let verified: Vec<(Candidate, Registration)> = pairs
        .iter()
        .zip(registrations)
        .filter_map(|(&(query, reference, _), reg)| {
            let reg = reg?;
            loops::verify(Some(&reg), None, drift, params).ok()?;
            let feature_distance = descriptors[query].distance_squared(&descriptors[reference]).sqrt();
            Some((Candidate { query, reference, feature_distance }, reg))
        })
        .collect();
    let all: Vec<loops::Loop> = retrieved
        .iter()
        .chain(&verified)
        .map(|(c, reg)| loops::Loop { from: c.reference, to: c.query, measured: reg.pose })
        .collect();
    let support = loops::supported(&all, |i, j| between(odom, i, j), drift, params);
    let accepted = verified.iter().zip(&support[retrieved.len()..]).filter(|(_, s)| **s).map(|(l, _)| *l).collect();
    Ok(Proximity { proposed: pairs.len(), verified: verified.len(), accepted })
}

/// Each frame's piece of the odometry's chain: a break (or an untracked frame) starts the next.
fn pieces(odom: &[Option<Step>]) -> Vec<usize> {
    let mut piece = vec![0; odom.len()];
    for k in 1..odom.len() {
        let linked = matches!((odom[k - 1], odom[k]), (Some(a), Some(b)) if a.segment == b.segment);
        piece[k] = piece[k - 1] + usize::from(!linked);
    }
    piece
}

/// The graph's start for pieces after the first: each moved rigidly onto the earlier pieces by the
/// motion most of its loops to them agree with (where they put its first frame: within 2 m and 5
/// degrees; ties: the best score). A
/// second drive starts anywhere, and the weak link across its break says nothing of where; a
/// piece without such a loop stays where the chain put it. Each weak link then measures the
/// start's own relative pose: it keeps the problem posed without pulling.
fn place_pieces(graph: &mut PoseGraph, odom: &[Option<Step>], loops: &[(Candidate, Registration)]) {
    let piece = pieces(odom);
    let poses = &mut graph.poses;
    let count = piece.last().map_or(0, |p| p + 1);
    for p in 1..count {
        let motions: Vec<(Pose2, f64)> = loops
            .iter()
            .filter(|(c, _)| piece[c.query] == p && piece[c.reference] < p)
            .map(|(c, reg)| (poses[c.reference].compose(&reg.pose).compose(&poses[c.query].inverse()), reg.score))
            .collect();
        let first = poses[piece.partition_point(|&q| q < p)];
        let agree = |a: &Pose2, b: &Pose2| {
            let (a, b) = (a.compose(&first), b.compose(&first));
            (a.x - b.x).hypot(a.y - b.y) < 2.0 && crate::register::wrap_angle(a.yaw - b.yaw).abs() < 5f64.to_radians()
        };
        let best = motions
            .iter()
            .map(|(m, score)| (motions.iter().filter(|(o, _)| agree(m, o)).count(), *score, *m))
            .max_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let Some((_, _, moved)) = best else { continue };
        for (pose, _) in poses.iter_mut().zip(&piece).filter(|(_, q)| **q == p) {
            *pose = moved.compose(pose);
        }
    }
    // The chain's edge k - 1 links frame k - 1 to frame k.
    for k in (1..piece.len()).filter(|&k| piece[k] != piece[k - 1]) {
        graph.edges[k - 1].measured = graph.poses[k - 1].inverse().compose(&graph.poses[k]);
    }
}

/// The odometry from frame `i` to frame `j` when both lie in one segment.
fn between(odom: &[Option<Step>], i: usize, j: usize) -> Option<OdometryBetween> {
    let (a, b) = (odom[i]?, odom[j]?);
    (a.segment == b.segment).then(|| OdometryBetween {
        relative: a.pose().inverse().compose(&b.pose()),
        distance_m: b.distance_m - a.distance_m,
    })
}

/// The path length of each odometry segment (m).
fn segment_lengths(odom: &[Option<Step>]) -> Vec<f64> {
    let mut lengths: Vec<(u32, f64)> = Vec::new();
    for o in odom.iter().flatten() {
        match lengths.last_mut() {
            Some((segment, length)) if *segment == o.segment => *length = o.distance_m,
            _ => lengths.push((o.segment, o.distance_m)),
        }
    }
    lengths.into_iter().map(|(_, l)| l).collect()
}

/// Poses in the KITTI layout (a row-major 3x4 [R | t] a line; z 0), as `read_poses` reads them.
fn write_kitti_poses(path: &Path, poses: &[Pose2]) -> anyhow::Result<()> {
    let mut text = String::with_capacity(poses.len() * 120);
    for p in poses {
        let (s, c) = p.yaw.sin_cos();
        writeln!(text, "{c:.9e} {:.9e} 0 {:.6} {s:.9e} {c:.9e} 0 {:.6} 0 0 1 0", -s, p.x, p.y).expect("a string");
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The SVG plot: the odometry (grey), the optimised trajectory (blue), the loops between their
/// optimised poses (green, red when the loss rejected them); north up, equal scales.
fn plot(before: &[Pose2], after: &[Pose2], loops: &[LoopRecord]) -> String {
    let all = before.iter().chain(after);
    let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
    for p in all {
        lo = (lo.0.min(p.x), lo.1.min(p.y));
        hi = (hi.0.max(p.x), hi.1.max(p.y));
    }
    let side = (hi.0 - lo.0).max(hi.1 - lo.1).max(1.0) * 1.05;
    let (size, margin) = (800.0, 20.0);
    let scale = (size - 2.0 * margin) / side;
    let (cx, cy) = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    let at = |p: &Pose2| (size / 2.0 + (p.x - cx) * scale, size / 2.0 - (p.y - cy) * scale);
    let line =
        |poses: &[Pose2]| poses.iter().map(&at).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ");
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{size}\" height=\"{size}\" viewBox=\"0 0 {size} {size}\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{margin}\" y=\"16\" font-family=\"sans-serif\" font-size=\"13\">odometry (grey), optimised (blue), \
         loops (green; red: rejected by the loss); {:.0} m across</text>\n",
        side
    );
    for l in loops {
        let ((x1, y1), (x2, y2)) = (at(&after[l.from]), at(&after[l.to]));
        let colour = if l.weight < REJECTED_WEIGHT { "red" } else { "green" };
        writeln!(svg, "<line x1=\"{x1:.1}\" y1=\"{y1:.1}\" x2=\"{x2:.1}\" y2=\"{y2:.1}\" stroke=\"{colour}\" stroke-width=\"1\"/>")
            .expect("a string");
    }
    for (poses, colour) in [(before, "#999999"), (after, "#1f5fbf")] {
        writeln!(svg, "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"/>", line(poses))
            .expect("a string");
    }
    svg.push_str("</svg>\n");
    svg
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::read_poses;

    fn step(segment: u32, x: f64, yaw: f64) -> Option<Step> {
        Some(Step { segment, x, y: 0.0, yaw, distance_m: x })
    }

    #[test]
    fn written_poses_read_back() {
        let poses = [Pose2::new(1.5, -2.25, 0.3), Pose2::new(-100.0, 7.0, -3.0)];
        let path = std::env::temp_dir().join(format!("graph-poses-{}.txt", std::process::id()));
        write_kitti_poses(&path, &poses).unwrap();
        let read = read_poses(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        for (p, r) in poses.iter().zip(&read) {
            assert!((p.x - r.position[0]).abs() < 1e-6 && (p.y - r.position[1]).abs() < 1e-6);
            assert!((p.yaw - r.yaw).abs() < 1e-9);
        }
    }

    #[test]
    fn a_break_of_the_odometry_is_a_weak_link() {
        let drift = Drift { fraction: 0.03, yaw_rad_per_m: 0.001 };
        // Segment 0: frames 0..3; frame 3 untracked; segment 1 from frame 4, in its own frame.
        let odom =
            [step(0, 0.0, 0.0), step(0, 1.0, 0.0), step(0, 2.0, 0.1), None, step(1, 50.0, 2.0), step(1, 52.0, 2.0)];
        let graph = odometry_graph(&odom, drift);
        assert_eq!(graph.edges.len(), 5);
        let weak = diagonal_information(BREAK_SIGMA.0, BREAK_SIGMA.1);
        let links: Vec<bool> = graph.edges.iter().map(|e| e.information == weak).collect();
        assert_eq!(links, [false, false, true, true, false]);
        // The new segment continues from where the old one stopped, not from its own origin.
        assert!((graph.poses[4].x - graph.poses[2].x).abs() < 1e-9);
        let (a, b) = (graph.poses[4], graph.poses[5]);
        assert!(((b.x - a.x).hypot(b.y - a.y) - 2.0).abs() < 1e-9, "segment 1 keeps its own steps");
        assert_eq!(between(&odom, 0, 2).map(|b| b.distance_m), Some(2.0));
        assert_eq!(between(&odom, 1, 4), None, "frames of two segments have no odometry between them");
        assert_eq!(segment_lengths(&odom), [2.0, 52.0]);
    }

    #[test]
    fn a_second_drive_is_placed_by_the_loops_most_of_it_agree_with() {
        let drift = Drift { fraction: 0.03, yaw_rad_per_m: 0.001 };
        // Drive 1: frames 0..5 along x. Drive 2 (frames 5..10, its own segment and frame) drives
        // the same road the other way, 3 m to the left: in the map, frame 5 + k is at x = 4 - k.
        let mut odom: Vec<Option<Step>> = (0..5).map(|k| step(0, k as f64, 0.0)).collect();
        odom.extend((0..5).map(|k| step(1, k as f64, 0.0)));
        let truth = |k: usize| {
            if k < 5 {
                Pose2::new(k as f64, 0.0, 0.0)
            } else {
                Pose2::new(4.0 - (k - 5) as f64, 3.0, std::f64::consts::PI)
            }
        };
        let registered = |pose: Pose2, score: f64| Registration {
            pose,
            score,
            runner_up: None,
            covariance: [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 1e-5]],
            overlap: 1.0,
        };
        let candidate = |query: usize, reference: usize| Candidate { query, reference, feature_distance: 0.1 };
        let mut loops: Vec<(Candidate, Registration)> =
            (5..9).map(|q| (candidate(q, 9 - q), registered(truth(9 - q).inverse().compose(&truth(q)), 0.8))).collect();
        // A look-alike with the best score, 20 m off.
        loops.push((candidate(9, 0), registered(Pose2::new(20.0, 3.0, std::f64::consts::PI), 0.95)));
        let mut graph = odometry_graph(&odom, drift);
        place_pieces(&mut graph, &odom, &loops);
        for (k, pose) in graph.poses.iter().enumerate() {
            let t = truth(k);
            assert!((pose.x - t.x).hypot(pose.y - t.y) < 1e-9, "frame {k}: {pose:?} vs {t:?}");
            assert!(crate::register::wrap_angle(pose.yaw - t.yaw).abs() < 1e-9, "frame {k}");
        }
        // The weak link across the break now states the start's relative pose: no pull.
        let link = graph.edges[4].measured;
        let placed = graph.poses[4].inverse().compose(&graph.poses[5]);
        assert!(
            (link.x - placed.x).abs() < 1e-9
                && (link.y - placed.y).abs() < 1e-9
                && (link.yaw - placed.yaw).abs() < 1e-9
        );
        assert_eq!(pieces(&odom), [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]);
    }
}
