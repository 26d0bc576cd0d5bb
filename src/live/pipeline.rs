//! The live localizer: source -> assemble -> BEV -> inference -> match/estimate -> sinks, one thread
//! per stage with drop-oldest queues between them, so an overloaded pipeline localises the newest
//! scan and counts what it skipped.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::queue::LatestQueue;
use super::setup::payload_source;
use super::sink::{FixSink, LiveFix, NoFixReason};
use super::stage::{enter, Stage};
use crate::bev::BevImage;
use crate::config::{Config, SourceConfig};
use crate::locate::FixQuality;
use crate::map::Map;
use crate::model::Descriptor;
use crate::scan::{PacketScans, PointCloud, ScanSource, ScanSourceError};
use crate::scan_path::{BevStage, DescribeStage, LocateStage, NoFixCounts, ScanPathSetup, StageTimes};

/// Errors that stop the localizer before it runs.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scan path (model, map, projection, sensor) could not be built.
    #[error(transparent)]
    Setup(#[from] crate::scan_path::SetupError),
    /// The packet source could not be opened.
    #[error(transparent)]
    Source(#[from] super::setup::SourceSetupError),
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunReport {
    /// Scans assembled.
    pub scans: u64,
    /// Fixes registered against a map entry (position and heading).
    pub fixes_registered: u64,
    /// Fixes trilaterated.
    pub fixes_estimated: u64,
    /// Match-only fixes.
    pub fixes_match_only: u64,
    /// No-fix outputs.
    pub no_fixes: u64,
    /// The no-fix outputs by reason.
    pub no_fix_reasons: NoFixCounts,
    /// Scans dropped in front of the BEV, inference and estimate stages.
    pub dropped: [u64; 3],
    /// Median latency from a scan's last packet to its fix written by the last output (ms).
    pub latency_ms_median: f64,
    /// 99th percentile of that latency (ms).
    pub latency_ms_p99: f64,
    /// Median latency of the first and of the last third of the fixes (ms): equal under steady load.
    pub latency_ms_median_thirds: [f64; 2],
    /// Wall time of the run (s).
    pub duration_s: f64,
    /// Sink send failures.
    pub sink_errors: u64,
    /// Scans described after a newer one had gone out (parallel workers), dropped as stale.
    pub out_of_order: u64,
    /// Silence periods of a live source (each one no-fix).
    pub silences: u64,
    /// Why the input failed (a capture that could not be read or held nothing usable, a socket
    /// error); `None` when it ended normally or the run was stopped. A run with an input error
    /// is a failed run.
    pub input_error: Option<String>,
}

struct Job<T> {
    scan: u64,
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

/// A configured localizer, ready to run.
pub struct Localizer {
    setup: ScanPathSetup,
}

impl Localizer {
    /// Load and check the model and map the configuration names.
    pub fn new(config: Config) -> Result<Self, RunError> {
        Ok(Localizer { setup: ScanPathSetup::load(&config)? })
    }

    /// The loaded map.
    pub fn map(&self) -> &Map {
        self.setup.map()
    }

    /// Run until the source ends or `stop` is set; every fix goes to every sink.
    pub fn run(&self, sinks: &mut [Box<dyn FixSink>], stop: &AtomicBool) -> Result<RunReport, RunError> {
        let started = Instant::now();
        let setup = &self.setup;
        let cfg = setup.config();
        let max_points = setup.max_points();
        let mut scans = PacketScans::new(payload_source(&cfg.source, cfg.sensor.nominal_model())?, setup.assembler()?);
        let mut bev = setup.bev_stage()?;
        let mut describers = (0..cfg.model.workers).map(|_| setup.describe_stage()).collect::<Result<Vec<_>, _>>()?;
        let mut locator = setup.locate_stage()?;
        let descriptor_dim = setup.plan().spec().descriptor_dim;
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
        let mut latencies = LatencyLog::with_capacity(LATENCY_WINDOW);
        let mut received = Received::default();
        std::thread::scope(|scope| {
            scope.spawn(|| {
                enter(Stage::Receive);
                receive_stage(&mut scans, &pool, &q_bev, stop, &cfg.source, &mut received);
                q_bev.close();
            });
            scope.spawn(|| {
                enter(Stage::Bev);
                bev_stage(&mut bev, &q_bev, &pool, &frames, &q_model);
                q_model.close();
            });
            scope.spawn(|| {
                std::thread::scope(|workers| {
                    for describer in describers.iter_mut() {
                        let (q_model, frames, q_match) = (&q_model, &frames, &q_match);
                        workers.spawn(move || {
                            enter(Stage::Model);
                            model_stage(describer, q_model, frames, q_match);
                        });
                    }
                });
                q_match.close();
            });
            let previous = enter(Stage::Estimate);
            let interval = Duration::from_secs_f64(cfg.pipeline.report_interval_s);
            let mut progress = Progress::new(interval);
            estimate_stage(&mut locator, &q_match, &frames, sinks, &mut report, &mut latencies, &mut progress);
            enter(previous);
        });
        report.scans = received.scans;
        report.silences = received.silences;
        report.input_error = received.error;
        report.dropped = [q_bev.dropped(), q_model.dropped(), q_match.dropped()];
        let mut window = latencies.in_order();
        let third = window.len() / 3;
        report.latency_ms_median_thirds =
            [quantile(&mut window[..third].to_vec(), 0.5), quantile(&mut window[window.len() - third..].to_vec(), 0.5)];
        report.latency_ms_median = quantile(&mut window, 0.5);
        report.latency_ms_p99 = quantile(&mut window, 0.99);
        report.duration_s = started.elapsed().as_secs_f64();
        let s = scans.assembler().stats();
        log::info!(
            "source: {} packets, {} wrong length, {} bad, {} unknown product, {} duplicate, {} reordered, {} gaps, {} incomplete scans",
            s.packets, s.wrong_length, s.bad_packets, s.unknown_product, s.duplicates, s.reordered, s.gaps, s.incomplete_scans
        );
        Ok(report)
    }
}

/// Fixes whose latency the run summary keeps (the most recent ones).
const LATENCY_WINDOW: usize = 100_000;

/// The latencies of the most recent fixes, in memory reserved at start.
struct LatencyLog {
    values: Vec<f64>,
    next: usize,
}

impl LatencyLog {
    fn with_capacity(capacity: usize) -> Self {
        LatencyLog { values: Vec::with_capacity(capacity), next: 0 }
    }

    fn push(&mut self, latency_ms: f64) {
        if self.values.len() < self.values.capacity() {
            self.values.push(latency_ms);
        } else {
            self.values[self.next] = latency_ms;
            self.next = (self.next + 1) % self.values.len();
        }
    }

    /// Oldest first.
    fn in_order(&self) -> Vec<f64> {
        let (newer, older) = self.values.split_at(self.next);
        older.iter().chain(newer).copied().collect()
    }
}

/// The q-quantile (nearest rank) of `values`, sorting them; NaN when empty.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(((values.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN)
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
                push_recycling(out, pool, Item::Work(Job { scan: info.index, payload: cloud, done_at, wall_us }));
            }
            Ok(None) => return,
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

fn bev_stage(
    bev: &mut BevStage,
    input: &LatestQueue<Item<PointCloud>>,
    clouds: &LatestQueue<PointCloud>,
    frames: &LatestQueue<Frame>,
    out: &LatestQueue<Item<Frame>>,
) {
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else { continue };
        let next = match item {
            Item::Work(job) => {
                let projected = bev.project(job.payload.points()).is_ok();
                let reason = (!projected).then(|| NoFixReason::TooFewPoints(job.payload.len()));
                clouds.push(job.payload);
                if let Some(reason) = reason {
                    Item::NoFix { scan: Some(job.scan), reason, wall_us: job.wall_us }
                } else {
                    let Some(mut frame) = take(frames) else { return };
                    frame.image.copy_from(bev.image());
                    Item::Work(Job { scan: job.scan, payload: frame, done_at: job.done_at, wall_us: job.wall_us })
                }
            }
            Item::NoFix { scan, reason, wall_us } => Item::NoFix { scan, reason, wall_us },
        };
        push_recycling(out, frames, next);
    }
}

fn model_stage(
    model: &mut DescribeStage,
    input: &LatestQueue<Item<Frame>>,
    frames: &LatestQueue<Frame>,
    out: &LatestQueue<Item<Frame>>,
) {
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else { continue };
        let next = match item {
            Item::Work(mut job) => {
                enter(Stage::Inference);
                let Frame { image, descriptor } = &mut job.payload;
                let described = model.describe(image, descriptor);
                enter(Stage::Model);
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

/// The periodic progress line: outputs and latency since the last one (no allocation between lines).
struct Progress {
    interval: Duration,
    since: Instant,
    fixes: u64,
    no_fixes: u64,
    latency_count: u64,
    latency_sum_ms: f64,
    latency_max_ms: f64,
}

impl Progress {
    fn new(interval: Duration) -> Self {
        Progress {
            interval,
            since: Instant::now(),
            fixes: 0,
            no_fixes: 0,
            latency_count: 0,
            latency_sum_ms: 0.0,
            latency_max_ms: 0.0,
        }
    }

    fn record(&mut self, fix: bool, latency_ms: Option<f64>) {
        if fix {
            self.fixes += 1;
        } else {
            self.no_fixes += 1;
        }
        if let Some(l) = latency_ms {
            self.latency_count += 1;
            self.latency_sum_ms += l;
            self.latency_max_ms = self.latency_max_ms.max(l);
        }
        if self.since.elapsed() >= self.interval {
            let latency_mean = self.latency_sum_ms / self.latency_count.max(1) as f64;
            log::info!(
                "last {:.1} s: {} fixes, {} no-fix; latency to the outputs mean {latency_mean:.0} ms, max {:.0} ms",
                self.since.elapsed().as_secs_f64(),
                self.fixes,
                self.no_fixes,
                self.latency_max_ms
            );
            *self = Progress::new(self.interval);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn estimate_stage(
    locator: &mut LocateStage,
    input: &LatestQueue<Item<Frame>>,
    frames: &LatestQueue<Frame>,
    sinks: &mut [Box<dyn FixSink>],
    report: &mut RunReport,
    latencies: &mut LatencyLog,
    progress: &mut Progress,
) {
    let mut times = StageTimes::default();
    let mut newest = None;
    while let Ok(item) = input.pop_timeout(POLL) {
        let Some(item) = item else { continue };
        let mut done_at = None;
        let out = match item {
            Item::Work(job) if newest.is_some_and(|n| job.scan < n) => {
                report.out_of_order += 1;
                frames.push(job.payload);
                continue;
            }
            Item::Work(job) => {
                newest = Some(job.scan);
                done_at = Some(job.done_at);
                let fix = locator.locate(&job.payload.image, &job.payload.descriptor, &mut times);
                frames.push(job.payload);
                let latency = job.done_at.elapsed().as_secs_f64() * 1e3;
                LiveFix { scan: Some(job.scan), time_unix_us: job.wall_us, fix, latency_ms: Some(latency) }
            }
            Item::NoFix { scan, reason, wall_us } => {
                newest = newest.max(scan);
                LiveFix { scan, time_unix_us: wall_us, fix: Err(reason), latency_ms: None }
            }
        };
        match out.quality() {
            Some(FixQuality::Registered) => report.fixes_registered += 1,
            Some(FixQuality::Estimated) => report.fixes_estimated += 1,
            Some(FixQuality::MatchOnly) => report.fixes_match_only += 1,
            None => report.no_fixes += 1,
        }
        if let Err(reason) = &out.fix {
            report.no_fix_reasons.record(reason);
        }
        for sink in sinks.iter_mut() {
            if let Err(e) = sink.send(&out) {
                report.sink_errors += 1;
                log::warn!("output {}: {e}", sink.name());
            }
        }
        let latency = done_at.map(|t| t.elapsed().as_secs_f64() * 1e3);
        if let Some(l) = latency {
            latencies.push(l);
        }
        progress.record(out.quality().is_some(), latency);
    }
}

/// Load the configuration file at `path` with overrides and build the localizer.
pub fn localizer_from(
    path: &Path,
    overrides: &[String],
) -> Result<Localizer, Box<dyn std::error::Error + Send + Sync>> {
    let config = Config::load(path, overrides)?;
    Ok(Localizer::new(config)?)
}
