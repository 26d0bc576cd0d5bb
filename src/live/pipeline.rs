//! The live localizer: source -> assemble -> BEV -> inference -> match/estimate -> sinks, one thread
//! per stage with drop-oldest queues between them, so an overloaded pipeline localises the newest
//! scan and counts what it skipped. With tracking on (`[track] enabled`, docs/track.md) the BEV
//! stage also tracks every scan and writes its fix to the sinks; the match stage's registered fixes
//! come back to it as corrections, so fixes leave at the sensor rate while the global path runs at
//! its own.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::detached::Detached;
use super::emit::{quantile, Emitter, LatencyLog, LATENCY_WINDOW};
use super::queue::LatestQueue;
use super::reopen::LinkCounts;
use super::setup::payload_source;
use super::sink::FixSink;
use super::stage::{enter, Stage};
use crate::bev::BevImage;
use crate::config::{Config, SourceConfig};
use crate::fix::{Fix, FixQuality, LiveFix, NoFixCounts, NoFixReason};
use crate::localizer::{assembler, BevStage, LocateStage, Setup, Stages, TrackStage};
use crate::locate::LocateTimes;
use crate::map::Map;
use crate::model::Descriptor;
use crate::scan::{PacketScans, PointCloud, ScanSource, ScanSourceError};
use crate::sensor::{PayloadSource, SourceError, SourceStats};
use crate::track::{GlobalCounts, GlobalFix, GlobalSchedule, TrackInput};

/// Errors that stop the localizer before it runs.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The localizer (model, map, projection, sensor) could not be built.
    #[error(transparent)]
    Setup(#[from] crate::localizer::SetupError),
    /// The packet source could not be opened.
    #[error(transparent)]
    Source(#[from] super::setup::SourceSetupError),
    /// A thread of the pipeline could not be started.
    #[error("starting an inference thread: {0}")]
    Thread(std::io::Error),
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunReport {
    /// Scans assembled.
    pub scans: u64,
    /// Fixes registered against a map entry (position and heading); with tracking, the global
    /// fixes offered to the tracker.
    pub fixes_registered: u64,
    /// Fixes trilaterated.
    pub fixes_estimated: u64,
    /// Match-only fixes.
    pub fixes_match_only: u64,
    /// Tracking was on (`[track] enabled`).
    pub(crate) tracking: bool,
    /// Fixes carried by the tracker (one per scan once localised).
    pub fixes_tracked: u64,
    /// What became of the global fixes offered to the tracker.
    pub global: GlobalCounts,
    /// With tracking: the global path's results without a fix, by reason (a model error among them);
    /// the outputs meanwhile say `NotLocalised` or carry the tracked pose.
    pub global_failures: NoFixCounts,
    /// Median latency from a global fix's scan (its last packet) to its correction taking effect (ms).
    pub(crate) global_latency_ms_median: f64,
    /// 99th percentile of that latency (ms).
    pub(crate) global_latency_ms_p99: f64,
    /// Re-localisations of the tracker (the reset counter's increments).
    pub relocalisations: u8,
    /// No-fix outputs.
    pub no_fixes: u64,
    /// The no-fix outputs by reason.
    pub no_fix_reasons: NoFixCounts,
    /// Scans dropped in front of the BEV, inference and estimate stages.
    pub dropped: [u64; 3],
    /// Median latency from a scan's last packet to its fix written by the last output (ms).
    pub(crate) latency_ms_median: f64,
    /// 99th percentile of that latency (ms).
    pub(crate) latency_ms_p99: f64,
    /// Median latency of the first and of the last third of the fixes (ms): equal under steady load.
    pub(crate) latency_ms_median_thirds: [f64; 2],
    /// Wall time of the run (s).
    pub(crate) duration_s: f64,
    /// Sink send failures.
    pub sink_errors: u64,
    /// Each output with a device (serial, CAN, UDP): its failures, attempts to open it again,
    /// successes and the outputs lost meanwhile.
    pub outputs: Vec<(String, LinkCounts)>,
    /// Scans described after a newer one had gone out (parallel workers), dropped as stale.
    pub(crate) out_of_order: u64,
    /// Silence periods of a live source (each one no-fix).
    pub silences: u64,
    /// What the source dropped or skipped: datagrams from other addresses, a replay's gaps and
    /// backward jumps.
    pub source: SourceStats,
    /// Why the input failed (a capture that could not be read or held nothing usable, a socket
    /// error); `None` when it ended normally or the run was stopped. A run with an input error
    /// is a failed run.
    pub(crate) input_error: Option<String>,
}

struct Job<T> {
    scan: u64,
    /// The scan's time by the source's clock (capture time of a replay, receive time of a socket):
    /// the tracker's clock, right at any replay speed.
    time: Duration,
    payload: T,
    done_at: Instant,
    wall_us: u64,
}

enum Item<T> {
    Work(Job<T>),
    NoFix { scan: Option<u64>, reason: NoFixReason, wall_us: u64 },
}

fn now_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

const POLL: Duration = Duration::from_millis(50);

/// The localizer's stages on threads of their own, ready to run.
pub struct Pipeline {
    config: Config,
    setup: Setup,
}

impl Pipeline {
    /// Load and check the model and map the configuration names.
    pub fn new(config: Config) -> Result<Self, RunError> {
        let setup = Setup::load(&config)?;
        Ok(Pipeline { config, setup })
    }

    /// The loaded map.
    pub fn map(&self) -> &Map {
        self.setup.map().expect("a run's setup has a map")
    }

    /// Run until the source ends or `stop` is set (a source waiting for data looks at it too);
    /// every fix goes to every sink.
    pub fn run(&self, sinks: &mut [Box<dyn FixSink>], stop: &Arc<AtomicBool>) -> Result<RunReport, RunError> {
        let started = Instant::now();
        let setup = &self.setup;
        let cfg = &self.config;
        let max_points = setup.sections().scans.max_points;
        let mut scans =
            PacketScans::new(payload_source(&cfg.source, cfg.sensor.nominal_model(), stop)?, assembler(&cfg.sensor)?);
        let Stages { mut bev, track, describe: describers, locate: mut locator } = setup.stages(cfg.model.workers)?;
        // Inference on threads outside the scope: a stop does not wait for one under way.
        let inference = describers
            .into_iter()
            .map(|mut model| {
                Detached::start("inference", Stage::Inference, move |frame: &mut Frame| {
                    model.describe(&frame.image, &mut frame.descriptor)
                })
            })
            .collect::<std::io::Result<Vec<Inference>>>()
            .map_err(RunError::Thread)?;
        let descriptor_dim = setup.spec().descriptor_dim;
        let side = bev.params().side();
        let depth = cfg.pipeline.queue_depth;
        let (q_bev, q_model, q_match) = (LatestQueue::new(depth), LatestQueue::new(depth), LatestQueue::new(depth));
        // One buffer per queue slot, per worker and one spare per stage.
        let buffers = depth + cfg.model.workers + 3;
        // Buffer pools, filled once: a stage takes a buffer, the next gives it back (also when a
        // queue drops it), so the scan path allocates nothing per scan.
        let (pool, frames) = (LatestQueue::new(buffers), LatestQueue::new(buffers));
        for _ in 0..buffers {
            pool.push(PointCloud::with_capacity(max_points));
            frames.push(Frame { image: BevImage::zeros(side, side), descriptor: Descriptor::zeros(descriptor_dim) });
        }
        let mut report = RunReport::default();
        let mut received = Received::default();
        let interval = Duration::from_secs_f64(cfg.pipeline.report_interval_s);
        let mut emitter = Emitter::new(sinks, interval);
        let mut tracking = track.map(|t| (t, TrackState::default()));
        // Registered global fixes on their way back to the tracker (a few: one comes every inference).
        let q_global = LatestQueue::new(4);
        let (mut track_emitter, mut match_emitter) =
            if tracking.is_some() { (Some(&mut emitter), None) } else { (None, Some(&mut emitter)) };
        std::thread::scope(|scope| {
            scope.spawn(|| {
                enter(Stage::Receive);
                receive_stage(&mut scans, &pool, &q_bev, stop, &cfg.source, &mut received);
                q_bev.close();
            });
            scope.spawn(|| {
                enter(Stage::Bev);
                match (tracking.as_mut(), track_emitter.take()) {
                    (Some((track, state)), Some(emitter)) => {
                        let schedule = cfg.track.global_schedule(true);
                        let track = Tracking { track, schedule, state, global: &q_global, emitter };
                        bev_stage(&mut bev, &q_bev, &pool, &frames, &q_model, Some(track));
                    }
                    _ => bev_stage(&mut bev, &q_bev, &pool, &frames, &q_model, None),
                }
                q_model.close();
            });
            scope.spawn(|| {
                std::thread::scope(|workers| {
                    for describer in &inference {
                        let (q_model, frames, q_match) = (&q_model, &frames, &q_match);
                        workers.spawn(move || {
                            enter(Stage::Model);
                            model_stage(describer, q_model, frames, q_match, stop);
                        });
                    }
                });
                q_match.close();
            });
            let previous = enter(Stage::Estimate);
            let output = match match_emitter.take() {
                Some(emitter) => MatchOutput::Sinks(emitter),
                None => MatchOutput::Tracker(&q_global),
            };
            estimate_stage(&mut locator, &q_match, &frames, output, &mut report, stop);
            enter(previous);
        });
        let c = &emitter.counts;
        report.fixes_registered += c.registered;
        report.fixes_estimated += c.estimated;
        report.fixes_match_only += c.match_only;
        report.fixes_tracked = c.tracked;
        report.no_fixes = c.no_fixes;
        report.no_fix_reasons = c.no_fix_reasons;
        report.sink_errors = c.sink_errors;
        report.outputs = emitter.links();
        report.tracking = tracking.is_some();
        if let Some((tracker, state)) = &tracking {
            report.global = GlobalCounts { no_pose: report.global.no_pose, ..state.counts };
            report.relocalisations = tracker.resets();
            let mut global = state.latencies.in_order();
            report.global_latency_ms_median = quantile(&mut global, 0.5);
            report.global_latency_ms_p99 = quantile(&mut global, 0.99);
        }
        report.scans = received.scans;
        report.silences = received.silences;
        report.source = scans.source().stats();
        report.input_error = received.error;
        report.dropped = [q_bev.dropped(), q_model.dropped(), q_match.dropped()];
        let mut window = emitter.latencies.in_order();
        let third = window.len() / 3;
        report.latency_ms_median_thirds =
            [quantile(&mut window[..third].to_vec(), 0.5), quantile(&mut window[window.len() - third..].to_vec(), 0.5)];
        report.latency_ms_median = quantile(&mut window, 0.5);
        report.latency_ms_p99 = quantile(&mut window, 0.99);
        report.duration_s = started.elapsed().as_secs_f64();
        let s = scans.assembler().stats();
        let dropped = if report.source.is_clean() { String::new() } else { format!("; {}", report.source) };
        log::info!(
            "source: {} packets, {} wrong length, {} bad, {} unknown product, {} duplicate, {} reordered, {} gaps, {} incomplete scans{dropped}",
            s.packets, s.wrong_length, s.bad_packets, s.unknown_product, s.duplicates, s.reordered, s.gaps, s.incomplete_scans
        );
        Ok(report)
    }
}

/// What the receive stage saw.
#[derive(Default)]
struct Received {
    scans: u64,
    silences: u64,
    error: Option<String>,
}

fn receive_stage<S: ScanSource>(
    scans: &mut S,
    pool: &LatestQueue<PointCloud>,
    out: &LatestQueue<Item<PointCloud>>,
    stop: &AtomicBool,
    source: &SourceConfig,
    seen: &mut Received,
) {
    // Silence periods in a row: the first is logged as a warning, the end of the stretch too.
    let mut silent_run = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let mut cloud = match pool.pop_timeout(POLL) {
            Ok(Some(c)) => c,
            Ok(None) => continue,
            Err(()) => return,
        };
        match scans.next_scan(&mut cloud) {
            Ok(Some(info)) => {
                let (done_at, wall_us) = (Instant::now(), now_us());
                seen.scans += 1;
                if silent_run > 0 {
                    log::info!("sensor data usable again after {silent_run} silence periods");
                    silent_run = 0;
                }
                push_recycling(
                    out,
                    pool,
                    Item::Work(Job { scan: info.index, time: info.timestamp, payload: cloud, done_at, wall_us }),
                );
            }
            Ok(None) | Err(ScanSourceError::Payload(SourceError::Stopped)) => return,
            Err(ScanSourceError::Silence(report)) => {
                pool.push(cloud);
                seen.silences += 1;
                if silent_run == 0 {
                    log::warn!(
                        "sensor silent: {report}; no-fix every {} ms while it lasts",
                        report.silence.after.as_millis()
                    );
                } else {
                    log::debug!("sensor silent: {report}");
                }
                silent_run += 1;
                out.push(Item::NoFix { scan: None, reason: NoFixReason::SensorSilence, wall_us: now_us() });
            }
            Err(e) => {
                // Payload errors name their capture or address; the assembler's do not.
                let error = match (&e, source) {
                    (ScanSourceError::NoRevolution { .. }, SourceConfig::Pcap { path, .. }) => {
                        format!("capture {}: {e}", path.display())
                    }
                    _ => e.to_string(),
                };
                log::error!("input failed: {error}");
                seen.error = Some(error);
                return;
            }
        }
    }
}

/// Take a buffer from `pool`, waiting; `None` once the pool is closed.
fn take<T>(pool: &LatestQueue<T>) -> Option<T> {
    loop {
        match pool.pop_timeout(POLL) {
            Ok(Some(item)) => return Some(item),
            Ok(None) => continue,
            Err(()) => return None,
        }
    }
}

/// Push `item` to `out`; a work item it displaces gives its buffer back to `pool`.
fn push_recycling<T>(out: &LatestQueue<Item<T>>, pool: &LatestQueue<T>, item: Item<T>) {
    if let Some(Item::Work(old)) = out.push(item) {
        pool.push(old.payload);
    }
}

/// A scan's BEV image and, once described, its descriptor: one buffer from the BEV stage to the
/// estimate stage.
struct Frame {
    image: BevImage,
    descriptor: Descriptor,
}

/// The global path's result for a scan, on its way back to the tracker.
struct GlobalResult {
    scan: u64,
    /// The scan's time by the source's clock.
    time: Duration,
    fix: Result<Fix, NoFixReason>,
    done_at: Instant,
}

/// What the tracking part of the BEV stage keeps for the report.
struct TrackState {
    counts: GlobalCounts,
    latencies: LatencyLog,
}

impl Default for TrackState {
    fn default() -> Self {
        TrackState { counts: GlobalCounts::default(), latencies: LatencyLog::with_capacity(LATENCY_WINDOW) }
    }
}

/// The tracking part of the BEV stage: the localizer's track stage, the corrections coming back, the
/// sinks.
struct Tracking<'a, 'e> {
    track: &'a mut TrackStage,
    /// When a tracked scan goes to the global path.
    schedule: GlobalSchedule,
    state: &'a mut TrackState,
    global: &'a LatestQueue<GlobalResult>,
    emitter: &'a mut Emitter<'e>,
}

impl Tracking<'_, '_> {
    /// Apply the global fixes that came back since the last scan.
    fn corrections(&mut self) {
        while let Ok(Some(g)) = self.global.pop_timeout(Duration::ZERO) {
            let Some(outcome) = self.track.correct(g.scan, g.time.as_secs_f64(), &g.fix) else { continue };
            self.state.counts.record(outcome);
            if outcome.corrected() {
                self.state.latencies.push(g.done_at.elapsed().as_secs_f64() * 1e3);
            }
        }
    }

    /// Track one projected scan and write its fix (or no-fix) to the sinks; whether the scan is
    /// due for the global path.
    fn track(&mut self, scan: u64, time: Duration, done_at: Instant, wall_us: u64, input: TrackInput) -> bool {
        self.corrections();
        let fix = self.track.track(scan, time.as_secs_f64(), input).fix;
        let due = self.schedule.due(time.as_secs_f64(), fix.is_ok());
        let latency_ms = fix.is_ok().then(|| done_at.elapsed().as_secs_f64() * 1e3);
        let out = LiveFix::new(Some(scan), wall_us, fix, latency_ms);
        let timed = out.is_fix().then_some(done_at);
        self.emitter.emit(out, timed);
        due
    }

    /// Write a no-fix (silence, too few points) to the sinks; after a silence the next scan starts a
    /// new track whatever its timestamp says.
    fn no_fix(&mut self, scan: Option<u64>, reason: NoFixReason, wall_us: u64) {
        self.corrections();
        if reason == NoFixReason::SensorSilence {
            self.track.break_track();
        }
        self.emitter.emit(LiveFix::new(scan, wall_us, Err(reason), None), None);
    }
}

/// Projects every scan; with `track`, tracks it and writes its fix, and passes it on to the global
/// path (which, under load, takes only the newest).
fn bev_stage(
    bev: &mut BevStage,
    input: &LatestQueue<Item<PointCloud>>,
    clouds: &LatestQueue<PointCloud>,
    frames: &LatestQueue<Frame>,
    out: &LatestQueue<Item<Frame>>,
    mut track: Option<Tracking>,
) {
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else {
            if let Some(t) = track.as_mut() {
                t.emitter.idle(now_us());
            }
            continue;
        };
        let next = match item {
            Item::Work(job) => {
                let points = job.payload.points();
                let reason = bev.usable(points.len()).err();
                // Tracked on its points, a scan needs its image only when it goes to the global path.
                let on_points = track.as_ref().is_some_and(|t| t.track.point_stats().is_some());
                if reason.is_none() && !on_points {
                    let _ = bev.project(points);
                }
                let mut due = true;
                if let (None, Some(t)) = (&reason, track.as_mut()) {
                    let input = TrackInput { image: bev.image(), points: Some(points) };
                    due = t.track(job.scan, job.time, job.done_at, job.wall_us, input);
                }
                if reason.is_none() && on_points && due {
                    let _ = bev.project(points);
                }
                clouds.push(job.payload);
                if let Some(reason) = reason {
                    Item::NoFix { scan: Some(job.scan), reason, wall_us: job.wall_us }
                } else if !due {
                    // Tracked, and the global path ran recently enough.
                    continue;
                } else {
                    if let Some(t) = track.as_mut() {
                        t.schedule.started(job.time.as_secs_f64());
                    }
                    let Some(mut frame) = take(frames) else { return };
                    frame.image.copy_from(bev.image());
                    let Job { scan, time, done_at, wall_us, .. } = job;
                    Item::Work(Job { scan, time, payload: frame, done_at, wall_us })
                }
            }
            Item::NoFix { scan, reason, wall_us } => Item::NoFix { scan, reason, wall_us },
        };
        let next = match (next, track.as_mut()) {
            // With tracking the no-fixes go out here; the global path needs only scans.
            (Item::NoFix { scan, reason, wall_us }, Some(t)) => {
                t.no_fix(scan, reason, wall_us);
                continue;
            }
            (next, _) => next,
        };
        push_recycling(out, frames, next);
    }
}

/// One worker's inference, on its own thread ([`Detached`]).
type Inference = Detached<Frame, Result<(), NoFixReason>>;

/// Describes every scan; once `stop` is set, scans still queued are dropped and an inference
/// under way is not waited for (it finishes on its own thread, its result dropped), so a stopped
/// run ends at once.
fn model_stage(
    model: &Inference,
    input: &LatestQueue<Item<Frame>>,
    frames: &LatestQueue<Frame>,
    out: &LatestQueue<Item<Frame>>,
    stop: &AtomicBool,
) {
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else { continue };
        let next = match item {
            Item::Work(job) if stop.load(Ordering::Relaxed) => {
                frames.push(job.payload);
                continue;
            }
            Item::Work(job) => {
                let Job { scan, time, payload, done_at, wall_us } = job;
                let Some((payload, described)) = model.run(payload, stop) else { return };
                let job = Job { scan, time, payload, done_at, wall_us };
                match described {
                    Ok(()) => Item::Work(job),
                    Err(reason) => {
                        frames.push(job.payload);
                        log::error!("scan {}: {reason:?}", job.scan);
                        Item::NoFix { scan: Some(job.scan), reason, wall_us: job.wall_us }
                    }
                }
            }
            Item::NoFix { scan, reason, wall_us } => Item::NoFix { scan, reason, wall_us },
        };
        push_recycling(out, frames, next);
    }
}

/// Where the match stage's results go: the sinks, or (tracking) the tracker.
enum MatchOutput<'a, 'e> {
    Sinks(&'a mut Emitter<'e>),
    Tracker(&'a LatestQueue<GlobalResult>),
}

/// Locates every described scan (dropped once `stop` is set) and writes the result out.
fn estimate_stage(
    locator: &mut LocateStage,
    input: &LatestQueue<Item<Frame>>,
    frames: &LatestQueue<Frame>,
    mut output: MatchOutput,
    report: &mut RunReport,
    stop: &AtomicBool,
) {
    let mut times = LocateTimes::default();
    let mut newest = None;
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else {
            if let MatchOutput::Sinks(emitter) = &mut output {
                emitter.idle(now_us());
            }
            continue;
        };
        let mut done = None;
        let out = match item {
            Item::Work(job) if stop.load(Ordering::Relaxed) => {
                frames.push(job.payload);
                continue;
            }
            Item::Work(job) if newest.is_some_and(|n| job.scan < n) => {
                report.out_of_order += 1;
                frames.push(job.payload);
                continue;
            }
            Item::Work(job) => {
                newest = Some(job.scan);
                done = Some((job.done_at, job.time));
                let fix = locator.locate(&job.payload.image, job.payload.descriptor.values(), &mut times);
                frames.push(job.payload);
                let latency = job.done_at.elapsed().as_secs_f64() * 1e3;
                LiveFix::new(Some(job.scan), job.wall_us, fix, Some(latency))
            }
            Item::NoFix { scan, reason, wall_us } => {
                newest = newest.max(scan);
                LiveFix::new(scan, wall_us, Err(reason), None)
            }
        };
        match &mut output {
            MatchOutput::Sinks(emitter) => emitter.emit(out, done.map(|d| d.0)),
            MatchOutput::Tracker(global) => {
                match out.quality() {
                    Some(FixQuality::Registered) => report.fixes_registered += 1,
                    Some(FixQuality::Estimated) => report.fixes_estimated += 1,
                    Some(FixQuality::MatchOnly) => report.fixes_match_only += 1,
                    _ => report.global.no_pose += 1,
                }
                if let Err(reason) = &out.fix {
                    report.global_failures.record(reason);
                }
                if let (Some(scan), Some((done_at, time))) = (out.scan, done) {
                    let registered = out.fix.as_ref().is_ok_and(|f| GlobalFix::registered(scan, f).is_some());
                    if registered {
                        global.push(GlobalResult { scan, time, fix: out.fix, done_at });
                    }
                }
            }
        }
    }
}

/// Load the configuration file at `path` with overrides and build the pipeline.
pub fn pipeline_from(path: &Path, overrides: &[String]) -> Result<Pipeline, Box<dyn std::error::Error + Send + Sync>> {
    let config = Config::load(path, overrides)?;
    Ok(Pipeline::new(config)?)
}
