//! The localizer's configuration file (TOML): every section, its defaults, command-line overrides
//! (`--set section.key=value`) and validation. Unknown keys and bad values are errors at start; names
//! (sensor model, echo mode, BEV preset, MAVLink messages) become typed values here, once.

use std::net::{IpAddr, SocketAddr};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::bev::{BevParams, Preset};
use crate::sensor::{AzimuthWindow, DualSelection, SensorModel};

/// Errors reading the configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
    /// The TOML is malformed, a key is unknown or a value has the wrong type.
    #[error("config {path}: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A `--set` override is malformed.
    #[error("--set {0}: expected section.key=value")]
    Override(String),
    /// A value is out of range or inconsistent.
    #[error("config: {0}")]
    Invalid(String),
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The LiDAR.
    pub sensor: SensorConfig,
    /// Where packets come from.
    pub(crate) source: SourceConfig,
    /// BEV projection.
    #[serde(default)]
    pub(crate) bev: BevConfig,
    /// Descriptor model.
    pub(crate) model: ModelConfig,
    /// Map and estimator.
    pub(crate) map: MapConfig,
    /// Stage queues.
    #[serde(default)]
    pub(crate) pipeline: PipelineConfig,
    /// Tracking between global fixes.
    #[serde(default)]
    pub(crate) track: TrackConfig,
    /// Tie of the map frame to WGS84 (overrides the map's own origin).
    pub(crate) geodetic: Option<crate::map::GeodeticOrigin>,
    /// Outputs; each is enabled by its presence.
    #[serde(default)]
    pub outputs: OutputsConfig,
}

/// Sensor model and decoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Model name (VLP-16, VLP-16-HiRes, VLP-32C, HDL-32E, HDL-64E-S2, HDL-64E-S3, VLS-128);
    /// absent or "auto": taken from the stream (product byte, bank layout, packet spacing).
    #[serde(default, deserialize_with = "sensor_model", serialize_with = "sensor_model_name")]
    pub model: Option<SensorModel>,
    /// Refuse a stream whose product byte or firing layout contradicts `model` (else decode it
    /// anyway; either way it is reported).
    #[serde(default = "default_true")]
    pub refuse_model_mismatch: bool,
    /// Calibration file (ROS YAML or db.xml); default: the model's built-in angles.
    pub calibration: Option<PathBuf>,
    /// Echo selection.
    #[serde(default)]
    pub return_mode: ReturnMode,
    /// Azimuth where revolutions are cut (degrees).
    #[serde(default)]
    pub cut_deg: f32,
    /// Shortest range kept (m).
    #[serde(default = "default_min_range")]
    pub min_range_m: f32,
    /// Longest range kept (m).
    #[serde(default = "default_max_range")]
    pub max_range_m: f32,
    /// Share of a turn a revolution must cover (0..1).
    #[serde(default = "default_coverage")]
    pub min_coverage: f32,
    /// Fewest points a scan must have to be localised (1 to the most one scan of the model holds).
    #[serde(default = "default_min_points")]
    pub min_points: usize,
    /// Keep only this azimuth sector, degrees `[from, to]` (wraps through 0 when from > to).
    pub azimuth_window_deg: Option<[f32; 2]>,
}

impl SensorConfig {
    /// Defaults for `model` (what a config naming only the model gets).
    pub fn for_model(model: SensorModel) -> Self {
        SensorConfig::new(Some(model))
    }

    /// Defaults for `model`, or for a model taken from the stream (`None`).
    pub fn new(model: Option<SensorModel>) -> Self {
        SensorConfig {
            model,
            refuse_model_mismatch: true,
            calibration: None,
            return_mode: ReturnMode::default(),
            cut_deg: 0.0,
            min_range_m: default_min_range(),
            max_range_m: default_max_range(),
            min_coverage: default_coverage(),
            min_points: default_min_points(),
            azimuth_window_deg: None,
        }
    }

    /// The configured model, or the VLP-16 when the stream names it: for what must be known
    /// before the first packet (the pace of a raw payload file).
    pub(crate) fn nominal_model(&self) -> SensorModel {
        self.model.unwrap_or(SensorModel::Vlp16)
    }

    /// Most points of one scan of the named sensor (of any sensor when the model comes from the
    /// stream): the capacity of every cloud buffer.
    pub(crate) fn max_points(&self) -> usize {
        match self.model {
            Some(model) => crate::sensor::AssemblerConfig::for_model(model).max_points,
            None => crate::sensor::AssemblerConfig::for_any_model().max_points,
        }
    }

    /// Range checks.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |s: String| Err(ConfigError::Invalid(s));
        let s = self;
        let longest = crate::bev::BevParams::MAX_LENGTH_M;
        let ranges_ok = s.min_range_m >= 0.0 && s.max_range_m > s.min_range_m && f64::from(s.max_range_m) <= longest;
        if !ranges_ok || !(0.0..=1.0).contains(&s.min_coverage) {
            return bad(format!("sensor: need 0 <= min_range_m < max_range_m <= {longest} and 0 <= min_coverage <= 1"));
        }
        let most_points = s.max_points();
        if !(1..=most_points).contains(&s.min_points) {
            let model = s.model.map_or("sensor's", |m| m.name());
            return bad(format!(
                "sensor.min_points must be 1 to {most_points} (the most points one {model} scan holds)"
            ));
        }
        if !(0.0..360.0).contains(&s.cut_deg) {
            return bad("sensor.cut_deg must be within [0, 360)".into());
        }
        if s.azimuth_window_deg.is_some_and(|w| w.iter().any(|d| !(0.0..=360.0).contains(d))) {
            return bad("sensor.azimuth_window_deg: both ends within [0, 360]".into());
        }
        Ok(())
    }

    /// The azimuth window in the decoder's units.
    pub(crate) fn azimuth_window(&self) -> Option<AzimuthWindow> {
        let cdeg = |d: f32| ((d * 100.0).round() as u16) % 36_000;
        self.azimuth_window_deg.map(|[a, b]| AzimuthWindow { start_cdeg: cdeg(a), end_cdeg: cdeg(b) })
    }
}

fn sensor_model<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<SensorModel>, D::Error> {
    let name = String::deserialize(d)?;
    if name.eq_ignore_ascii_case("auto") {
        return Ok(None);
    }
    SensorModel::from_name(&name)
        .map(Some)
        .ok_or_else(|| serde::de::Error::custom(format!("'{name}' is not a supported Velodyne model (or \"auto\")")))
}

fn sensor_model_name<S: serde::Serializer>(model: &Option<SensorModel>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(model.map_or("auto", |m| m.name()))
}

fn default_true() -> bool {
    true
}

/// Which echoes of a dual-return sensor are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReturnMode {
    /// The strongest return.
    #[default]
    Strongest,
    /// The last return.
    Last,
    /// Both returns of dual-return packets.
    Dual,
}

impl ReturnMode {
    /// The decoder's selection.
    pub(crate) fn selection(self) -> DualSelection {
        match self {
            ReturnMode::Strongest => DualSelection::Strongest,
            ReturnMode::Last => DualSelection::Last,
            ReturnMode::Dual => DualSelection::Both,
        }
    }
}

impl std::str::FromStr for ReturnMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "strongest" => Ok(ReturnMode::Strongest),
            "last" => Ok(ReturnMode::Last),
            "dual" => Ok(ReturnMode::Dual),
            other => Err(format!("return mode '{other}' (strongest, last, dual)")),
        }
    }
}
fn default_min_range() -> f32 {
    crate::sensor::DecoderConfig::default().min_range_m
}
fn default_max_range() -> f32 {
    crate::sensor::DecoderConfig::default().max_range_m
}
fn default_coverage() -> f32 {
    crate::sensor::AssemblerConfig::for_any_model().min_coverage
}
fn default_min_points() -> usize {
    2000
}

/// Packet source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub(crate) enum SourceConfig {
    /// Live UDP from the sensor.
    Udp {
        /// Local bind address.
        bind: SocketAddr,
        /// Accept packets only from this address.
        sensor_ip: Option<IpAddr>,
        /// Socket receive buffer (bytes, within [`SourceConfig::RECEIVE_BUFFER`]).
        #[serde(default = "default_rcvbuf")]
        receive_buffer: usize,
        /// Silence after which no-fix is reported (ms, within [`SourceConfig::SILENCE_TIMEOUT_MS`]).
        #[serde(default = "default_silence")]
        silence_timeout_ms: u64,
    },
    /// A recorded capture replayed at its recorded pace.
    Pcap {
        /// The capture.
        path: PathBuf,
        /// Speed-up factor (1 = real time, within [`crate::sensor::Pace::SPEED`]).
        #[serde(default = "default_speed")]
        speed: f64,
        /// Gaps of the recorded time longer than this are skipped (s, within
        /// [`crate::sensor::Pace::MAX_GAP_S`]).
        #[serde(default = "default_max_gap")]
        max_gap_s: f64,
        /// Start again at the end.
        #[serde(default)]
        r#loop: bool,
        /// UDP destination port of data packets.
        #[serde(default = "default_port")]
        port: u16,
    },
}

impl SourceConfig {
    /// Accepted `silence_timeout_ms`: from 10 ms (a healthy sensor's packets are at most about
    /// 1.3 ms apart; 0 would report every wait as silence and flood the outputs with no-fix) to
    /// 60 s (longer, an autopilot would go on trusting a position long after the sensor is gone).
    pub(crate) const SILENCE_TIMEOUT_MS: std::ops::RangeInclusive<u64> = 10..=60_000;
    /// Accepted `receive_buffer` (bytes): 64 KiB (about 50 packets) to 1 GiB.
    pub(crate) const RECEIVE_BUFFER: std::ops::RangeInclusive<usize> = 64 << 10..=1 << 30;
}

fn default_rcvbuf() -> usize {
    4 << 20
}
fn default_silence() -> u64 {
    500
}
fn default_speed() -> f64 {
    1.0
}
fn default_max_gap() -> f64 {
    crate::sensor::Pace::DEFAULT_MAX_GAP_S
}
fn default_port() -> u16 {
    crate::sensor::DATA_PORT
}

/// BEV projection: a preset, or every parameter.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct BevConfig {
    /// `default` (the published facts) or `kitti-published` (reproduces the published KITTI images).
    #[serde(default)]
    pub(crate) preset: Preset,
    /// Explicit parameters; replace the preset when given.
    pub(crate) params: Option<BevParams>,
}

impl BevConfig {
    /// The projection parameters this section selects (the one place a preset is resolved).
    pub(crate) fn resolve(&self) -> Result<BevParams, ConfigError> {
        let params = self.params.clone().unwrap_or_else(|| self.preset.params());
        params.validate().map_err(|e| ConfigError::Invalid(format!("bev: {e}")))?;
        Ok(params)
    }
}

/// Descriptor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ModelConfig {
    /// ONNX file, or a split model's folder (`export.py --split`, docs/model.md).
    pub(crate) path: PathBuf,
    /// Input rows.
    #[serde(default = "default_side")]
    pub(crate) input_height: usize,
    /// Input columns.
    #[serde(default = "default_side")]
    pub(crate) input_width: usize,
    /// Descriptor length.
    #[serde(default = "default_dim")]
    pub(crate) descriptor_dim: usize,
    /// Threads of one inference call (a split model uses at most one a lane).
    #[serde(default = "default_threads")]
    pub(crate) threads: usize,
    /// Inference workers, each with its own copy of the model, describing scans side by side
    /// (throughput; the latency of one scan stays that of one call).
    #[serde(default = "default_workers")]
    pub(crate) workers: usize,
    /// The project's kernels where they measured faster than tract's (docs/model.md "Project
    /// kernels"); false: tract's own everywhere.
    #[serde(default = "default_true")]
    pub(crate) project_kernels: bool,
}

impl ModelConfig {
    /// What the loaded model must take and give, and how many threads one inference uses.
    pub(crate) fn spec(&self) -> crate::model::ModelSpec {
        crate::model::ModelSpec {
            input_height: self.input_height,
            input_width: self.input_width,
            descriptor_dim: self.descriptor_dim,
            threads: self.threads,
            project_kernels: self.project_kernels,
        }
    }

    /// Range checks.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let sides = 1..=ModelConfig::MAX_INPUT_SIDE;
        if !(1..=ModelConfig::MAX_THREADS).contains(&self.threads)
            || !(1..=ModelConfig::MAX_DESCRIPTOR_DIM).contains(&self.descriptor_dim)
            || !sides.contains(&self.input_height)
            || !sides.contains(&self.input_width)
        {
            return Err(ConfigError::Invalid(format!(
                "model: threads must be 1 to {}, descriptor_dim 1 to {}, input_height and input_width 1 to {}",
                ModelConfig::MAX_THREADS,
                ModelConfig::MAX_DESCRIPTOR_DIM,
                ModelConfig::MAX_INPUT_SIDE
            )));
        }
        if !(1..=16).contains(&self.workers) {
            return Err(ConfigError::Invalid("model.workers must be 1 to 16".into()));
        }
        Ok(())
    }

    /// Most `threads` of one inference call (far above any edge computer's cores; each is a thread
    /// the executor starts).
    pub(crate) const MAX_THREADS: usize = 256;
    /// Most rows or columns of the model's input.
    pub(crate) const MAX_INPUT_SIDE: usize = 4096;
    /// Longest `descriptor_dim` (BEVPlace's is 8192; each pipeline slot holds one).
    pub(crate) const MAX_DESCRIPTOR_DIM: usize = 1 << 20;
}

fn default_workers() -> usize {
    1
}

fn default_side() -> usize {
    crate::model::ModelSpec::default().input_height
}
fn default_dim() -> usize {
    crate::model::ModelSpec::default().descriptor_dim
}
fn default_threads() -> usize {
    2
}

/// Map and estimator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct MapConfig {
    /// Map file.
    pub(crate) path: PathBuf,
    /// Largest accepted top-1 feature distance; above it the place is not recognised (no fix).
    /// (The estimator's reference radius is the map's own, chosen at `map build`.)
    #[serde(default = "default_accept")]
    pub(crate) accept_feature_distance: f64,
    /// Entries (best by descriptor distance) registered against each scan for its pose; 0 turns
    /// registration off (fixes then have no heading). The window searched around each is the map's
    /// reference radius.
    #[serde(default = "default_top_k")]
    pub(crate) register_top_k: usize,
    /// Threads registering a scan's entries: 2 (the locate stage's thread and a helper, each
    /// every other entry) or 1.
    #[serde(default = "default_register_threads")]
    pub(crate) register_threads: usize,
    /// Lowest registration score (normalised cross-correlation, docs/map.md) accepted as a pose;
    /// below it the fix is the estimator's, without heading.
    #[serde(default = "default_accept_score")]
    pub(crate) accept_registration_score: f64,
    /// Least lead of the accepted registration's score over any hypothesis that puts the scan
    /// elsewhere (its second basin, another entry's registration; docs/register.md).
    #[serde(default = "default_accept_margin")]
    pub(crate) accept_registration_margin: f64,
    /// With registration on: a scan that does not register gets the estimator's position (no
    /// heading) only when its top-1 feature distance is at most this; above it, no fix.
    #[serde(default = "default_accept_unregistered")]
    pub(crate) accept_unregistered_feature_distance: f64,
}

impl MapConfig {
    /// Default of `accept_unregistered_feature_distance` (docs/map.md: on KITTI 00 the estimator's
    /// fallback gave 19% of the queries without a map entry within 5 m a position at 1.0).
    pub(crate) const DEFAULT_ACCEPT_UNREGISTERED_FEATURE_DISTANCE: f64 = 0.8;
    /// Default of `accept_feature_distance`.
    pub(crate) const DEFAULT_ACCEPT_FEATURE_DISTANCE: f64 = 1.0;
    /// Default of `register_top_k` (docs/register.md: 3 candidates cost about 5 ms a scan).
    pub(crate) const DEFAULT_REGISTER_TOP_K: usize = 3;
    /// Default of `register_threads` (docs/map.md, "City scale": the registration is most of a query).
    pub(crate) const DEFAULT_REGISTER_THREADS: usize = 2;
    /// Default of `accept_registration_score` (docs/register.md: every wrong registration measured
    /// scored at most 0.57; 99% of true pairs score above 0.70).
    pub(crate) const DEFAULT_ACCEPT_REGISTRATION_SCORE: f64 = crate::register::DEFAULT_ACCEPT_SCORE;
    /// Default of `accept_registration_margin` (docs/register.md: within the range fitted on
    /// KITTI 00 and on 06 alike; no wrong pose on either, thinned maps included).
    pub(crate) const DEFAULT_ACCEPT_REGISTRATION_MARGIN: f64 = 0.05;

    /// The registration's acceptance rule.
    pub(crate) fn accept_rule(&self) -> crate::locate::AcceptRule {
        crate::locate::AcceptRule { score: self.accept_registration_score, margin: self.accept_registration_margin }
    }
}

impl MapConfig {
    /// Range checks.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        // `inf` accepts every match (the evaluation commands' `--set map.accept_feature_distance=inf`).
        if !(self.accept_feature_distance > 0.0 && self.accept_feature_distance <= 2.0
            || self.accept_feature_distance == f64::INFINITY)
        {
            return Err(ConfigError::Invalid(
                "map.accept_feature_distance must be in (0, 2]: unit descriptors are at most 2 apart".into(),
            ));
        }
        if !(0.0..=2.0).contains(&self.accept_unregistered_feature_distance) {
            return Err(ConfigError::Invalid(
                "map.accept_unregistered_feature_distance must be in [0, 2]: unit descriptors are at most 2 apart"
                    .into(),
            ));
        }
        if self.register_top_k > 64 || !(-1.0..=1.0).contains(&self.accept_registration_score) {
            return Err(ConfigError::Invalid(
                "map.register_top_k must be 0 to 64, map.accept_registration_score within [-1, 1]".into(),
            ));
        }
        if !(1..=2).contains(&self.register_threads) {
            return Err(ConfigError::Invalid("map.register_threads must be 1 or 2".into()));
        }
        if !(0.0..=2.0).contains(&self.accept_registration_margin) {
            return Err(ConfigError::Invalid("map.accept_registration_margin must be in [0, 2]".into()));
        }
        Ok(())
    }
}

fn default_accept_unregistered() -> f64 {
    MapConfig::DEFAULT_ACCEPT_UNREGISTERED_FEATURE_DISTANCE
}
fn default_top_k() -> usize {
    MapConfig::DEFAULT_REGISTER_TOP_K
}
fn default_register_threads() -> usize {
    MapConfig::DEFAULT_REGISTER_THREADS
}
fn default_accept_score() -> f64 {
    MapConfig::DEFAULT_ACCEPT_REGISTRATION_SCORE
}
fn default_accept_margin() -> f64 {
    MapConfig::DEFAULT_ACCEPT_REGISTRATION_MARGIN
}

fn default_accept() -> f64 {
    MapConfig::DEFAULT_ACCEPT_FEATURE_DISTANCE
}

/// Stage queues.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PipelineConfig {
    /// Scans waiting between two stages at most (1 to [`PipelineConfig::MAX_QUEUE_DEPTH`]); under
    /// overload the oldest is dropped.
    #[serde(default = "default_depth")]
    pub(crate) queue_depth: usize,
    /// Seconds between health/latency log lines.
    #[serde(default = "default_report")]
    pub(crate) report_interval_s: f64,
}

impl PipelineConfig {
    /// Deepest `queue_depth`. Every slot is a scan buffer reserved at start (depth + workers + 3
    /// of them, about 2.8 MB each for a VLP-16 and 23 MB for a VLS-128, dual return), and a scan
    /// that waited behind 64 others is over 6 s old at 10 Hz, of no use to an autopilot.
    pub(crate) const MAX_QUEUE_DEPTH: usize = 64;
    /// Accepted `report_interval_s`: 0.1 s to a day.
    pub(crate) const REPORT_INTERVAL_S: std::ops::RangeInclusive<f64> = 0.1..=86_400.0;
}

fn default_depth() -> usize {
    1
}
fn default_report() -> f64 {
    10.0
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig { queue_depth: default_depth(), report_interval_s: default_report() }
    }
}

/// Tracking between global fixes (src/track/, docs/track.md): scan-to-keyframe odometry on every
/// scan, corrected by the registered global fixes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackConfig {
    /// Track every scan; false: fixes only from the global path, at its rate.
    pub(crate) enabled: bool,
    /// Half side of the translation window searched around the constant-velocity prediction (m).
    pub(crate) window_m: f64,
    /// Half width of the yaw window around the prediction (degrees).
    pub(crate) window_yaw_deg: f64,
    /// Lowest scan-to-keyframe registration score that continues the track.
    pub(crate) accept_score: f64,
    /// A scan this far from its keyframe (m) becomes the next keyframe...
    pub(crate) keyframe_distance_m: f64,
    /// ... or this far in heading (degrees).
    pub(crate) keyframe_yaw_deg: f64,
    /// Scans further apart than this (s) break the track (the prediction is void).
    pub(crate) max_gap_s: f64,
    /// A global fix off the tracked pose by more than its uncertainty plus this (m) waits for
    /// confirmation.
    pub(crate) gate_m: f64,
    /// The same in heading (degrees).
    pub(crate) gate_yaw_deg: f64,
    /// Two held fixes agreeing within this (m) re-localise...
    pub(crate) confirm_m: f64,
    /// ... and this (degrees) ...
    pub(crate) confirm_yaw_deg: f64,
    /// ... when their scans are at most this far apart in time (s).
    pub(crate) confirm_within_s: f64,
    /// Position standard deviation the tracked pose gains per metre travelled since a correction
    /// (docs/track.md: measured odometry drift on KITTI).
    pub(crate) drift_fraction: f64,
    /// Heading standard deviation gained per metre travelled (degrees/m); its integral adds to the
    /// position's.
    pub(crate) yaw_drift_deg_per_m: f64,
    /// Beyond this distance since the last correction (m), no fix is given out.
    pub(crate) max_uncorrected_m: f64,
    /// Scans of odometry kept to meet late global fixes (covers the global path's latency).
    pub(crate) history: usize,
    /// Duration of one sweep of the scans (s): the tracker deskews each image with its predicted velocity
    /// (docs/track.md); 0 turns that off (scans already deskewed). Default: KITTI's 10 Hz HDL-64E.
    pub(crate) sweep_s: f64,
    /// Azimuth where a sweep starts and ends (degrees, sensor frame, counter-clockwise from forward;
    /// KITTI: 180, the rear). `run` takes it from `sensor.cut_deg` instead (its scans are cut there).
    pub(crate) sweep_start_deg: f64,
    /// The sensor turns clockwise seen from above (Velodynes do).
    pub(crate) sweep_clockwise: bool,
    /// Blur of the images for the odometry's fine alignment (cells; docs/track.md).
    pub(crate) fine_sigma_cells: f64,
    /// Weight the odometry's local map keeps of the older keyframes at each new one, in [0, 1)
    /// (docs/track.md; 0: scan to keyframe).
    pub(crate) map_decay: f64,
    /// Range compensation of the odometry's images: values times (range / 10 m) to this power
    /// (docs/track.md; 0: as measured).
    pub(crate) range_exponent: f64,
    /// Weight of each keyframe's chain correction in the running mean the odometry applies, in
    /// (0, 1] (docs/track.md).
    pub(crate) chain_gain: f64,
    /// Standard deviation (m) of the map's own pose error, common to the global fixes of one place:
    /// added to a tracked pose's covariance, never averaged away by fusing (docs/track.md).
    pub(crate) map_sigma_m: f64,
    /// Scans with points are tracked on their points (docs/track.md, "Point odometry"); false: on
    /// the BEV image, as image-only sequences always are.
    pub(crate) points: bool,
    /// Voxel side of the point odometry's local map (m).
    pub(crate) point_voxel_m: f64,
    /// Returns beyond this range are not tracked; the local map reaches as far (m).
    pub(crate) point_max_range_m: f64,
    /// Returns closer than this are not tracked (the vehicle itself, m).
    pub(crate) point_min_range_m: f64,
    /// Voxels the local map holds at most (fixed at start; about 250 bytes each in use).
    pub(crate) point_map_voxels: usize,
    /// Threads a point registration runs on, 1 or 2 (docs/track.md, "Point odometry").
    pub(crate) point_threads: usize,
    /// While fixes tracked on points come, a global query at most every this many seconds (0: at
    /// every free moment); before the first fix, after a loss and when tracking on images, at
    /// every free moment (docs/track.md, "Duty cycle").
    pub(crate) global_interval_s: f64,
}

impl Default for TrackConfig {
    /// The domain's defaults ([`crate::track::OdometryParams`], [`crate::track::FuseParams`]) in the
    /// section's units.
    fn default() -> Self {
        let o = crate::track::OdometryParams::default();
        let f = crate::track::FuseParams::default();
        let p = crate::track::PointParams::default();
        TrackConfig {
            enabled: true,
            window_m: o.window_m,
            window_yaw_deg: o.window_yaw_rad.to_degrees(),
            accept_score: o.accept_score,
            keyframe_distance_m: o.keyframe_distance_m,
            keyframe_yaw_deg: o.keyframe_yaw_rad.to_degrees(),
            max_gap_s: o.max_gap_s,
            gate_m: f.gate_m,
            gate_yaw_deg: f.gate_yaw_rad.to_degrees(),
            confirm_m: f.confirm_m,
            confirm_yaw_deg: f.confirm_yaw_rad.to_degrees(),
            confirm_within_s: f.confirm_within_s,
            drift_fraction: f.drift_fraction,
            yaw_drift_deg_per_m: f.yaw_drift_rad_per_m.to_degrees(),
            max_uncorrected_m: f.max_uncorrected_m,
            history: f.history,
            sweep_s: o.sweep.period_s,
            sweep_start_deg: o.sweep.start_rad.to_degrees(),
            sweep_clockwise: o.sweep.clockwise,
            fine_sigma_cells: o.fine_sigma,
            map_decay: o.map_decay,
            range_exponent: o.range_exponent,
            chain_gain: o.chain_gain,
            map_sigma_m: f.map_sigma_m,
            points: true,
            point_voxel_m: p.voxel_m,
            point_max_range_m: p.max_range_m,
            point_min_range_m: p.min_range_m,
            point_map_voxels: p.map_voxels,
            point_threads: p.threads,
            global_interval_s: Self::DEFAULT_GLOBAL_INTERVAL_S,
        }
    }
}

impl TrackConfig {
    /// Seconds between global queries while tracked on points (docs/track.md, "Duty cycle": a
    /// third of the CPU, the same tracked error on the simulated VLP-16 drive).
    pub const DEFAULT_GLOBAL_INTERVAL_S: f64 = 2.0;

    /// The global path's schedule, for scans tracked on their points (`on_points`) or on their
    /// images (whose odometry drifts 1-6 % and takes every correction).
    pub(crate) fn global_schedule(&self, on_points: bool) -> crate::track::GlobalSchedule {
        let on_points = on_points && self.points;
        crate::track::GlobalSchedule::new(if on_points { self.global_interval_s } else { 0.0 })
    }

    /// The odometry settings.
    pub fn odometry(&self) -> crate::track::OdometryParams {
        crate::track::OdometryParams {
            window_m: self.window_m,
            window_yaw_rad: self.window_yaw_deg.to_radians(),
            accept_score: self.accept_score,
            keyframe_distance_m: self.keyframe_distance_m,
            keyframe_yaw_rad: self.keyframe_yaw_deg.to_radians(),
            max_gap_s: self.max_gap_s,
            sweep: crate::register::Sweep {
                period_s: self.sweep_s,
                start_rad: self.sweep_start_deg.to_radians(),
                clockwise: self.sweep_clockwise,
            },
            fine_sigma: self.fine_sigma_cells,
            map_decay: self.map_decay,
            range_exponent: self.range_exponent,
            chain_gain: self.chain_gain,
        }
    }

    /// The odometry settings for scans cut at the encoder azimuth `cut_deg` (clockwise from forward, as
    /// `sensor.cut_deg`): the sweep starts there.
    pub(crate) fn odometry_for_cut(&self, cut_deg: f32) -> crate::track::OdometryParams {
        let mut params = self.odometry();
        params.sweep.start_rad = -(cut_deg as f64).to_radians();
        params
    }

    /// The point odometry's settings; `None` when scans are tracked on their images.
    pub fn point_odometry(&self) -> Option<crate::track::PointParams> {
        self.points.then(|| crate::track::PointParams {
            voxel_m: self.point_voxel_m,
            max_range_m: self.point_max_range_m,
            min_range_m: self.point_min_range_m,
            map_voxels: self.point_map_voxels,
            threads: self.point_threads,
            ..crate::track::PointParams::default()
        })
    }

    /// The correction settings.
    pub fn fuse(&self) -> crate::track::FuseParams {
        crate::track::FuseParams {
            gate_m: self.gate_m,
            gate_yaw_rad: self.gate_yaw_deg.to_radians(),
            confirm_m: self.confirm_m,
            confirm_yaw_rad: self.confirm_yaw_deg.to_radians(),
            confirm_within_s: self.confirm_within_s,
            drift_fraction: self.drift_fraction,
            yaw_drift_rad_per_m: self.yaw_drift_deg_per_m.to_radians(),
            max_uncorrected_m: self.max_uncorrected_m,
            history: self.history,
            map_sigma_m: self.map_sigma_m,
        }
    }

    /// Range checks: each setting within its row below, the error naming it and its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let t = self;
        // Within (0, high].
        let positive = [
            // A wider search is the global path's.
            ("window_m", t.window_m, 5.0),
            ("window_yaw_deg", t.window_yaw_deg, 45.0),
            ("keyframe_distance_m", t.keyframe_distance_m, 100.0),
            ("keyframe_yaw_deg", t.keyframe_yaw_deg, 180.0),
            ("max_gap_s", t.max_gap_s, 60.0),
            ("confirm_m", t.confirm_m, 1_000.0),
            ("confirm_yaw_deg", t.confirm_yaw_deg, 180.0),
            ("confirm_within_s", t.confirm_within_s, 3_600.0),
            ("max_uncorrected_m", t.max_uncorrected_m, 100_000.0),
            ("chain_gain", t.chain_gain, 1.0),
            ("point_voxel_m", t.point_voxel_m, 10.0),
            ("point_max_range_m", t.point_max_range_m, 1_000.0),
        ];
        for (key, value, high) in positive {
            float_in(&format!("track.{key}"), value, Low::Above(0.0), high)?;
        }
        // Within [low, high].
        let closed = [
            ("gate_m", t.gate_m, 0.0, 1_000.0),
            ("gate_yaw_deg", t.gate_yaw_deg, 0.0, 180.0),
            ("drift_fraction", t.drift_fraction, 0.0, 1.0),
            ("yaw_drift_deg_per_m", t.yaw_drift_deg_per_m, 0.0, 10.0),
            ("accept_score", t.accept_score, -1.0, 1.0),
            ("sweep_s", t.sweep_s, 0.0, 1.0),
            ("sweep_start_deg", t.sweep_start_deg, -360.0, 360.0),
            ("fine_sigma_cells", t.fine_sigma_cells, 0.0, 3.0),
            ("map_decay", t.map_decay, 0.0, 0.99),
            ("range_exponent", t.range_exponent, 0.0, 2.0),
            ("map_sigma_m", t.map_sigma_m, 0.0, 100.0),
            ("point_min_range_m", t.point_min_range_m, 0.0, 100.0),
            ("global_interval_s", t.global_interval_s, 0.0, 3_600.0),
        ];
        for (key, value, low, high) in closed {
            float_in(&format!("track.{key}"), value, Low::From(low), high)?;
        }
        if !(1..=10_000).contains(&t.history) {
            return Err(ConfigError::Invalid("track.history must be 1 to 10000 scans".into()));
        }
        if t.point_min_range_m >= t.point_max_range_m {
            return Err(ConfigError::Invalid("track.point_min_range_m must be below track.point_max_range_m".into()));
        }
        if !(1_000..=4_000_000).contains(&t.point_map_voxels) {
            return Err(ConfigError::Invalid("track.point_map_voxels must be 1000 to 4000000".into()));
        }
        if !(1..=2).contains(&t.point_threads) {
            return Err(ConfigError::Invalid("track.point_threads must be 1 or 2".into()));
        }
        Ok(())
    }
}

/// All outputs.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputsConfig {
    /// MAVLink 2 over serial.
    pub(crate) mavlink: Option<MavlinkConfig>,
    /// NMEA 0183 over serial.
    pub(crate) nmea: Option<NmeaConfig>,
    /// DroneCAN over SocketCAN.
    pub can: Option<CanConfig>,
    /// JSON lines over UDP.
    pub(crate) udp: Option<UdpOutputConfig>,
}

impl OutputsConfig {
    /// Accepted `rate_hz` of every output: one fix every 10 s to a million a second (no limit in
    /// practice: every fix goes out).
    pub const RATE_HZ: std::ops::RangeInclusive<f64> = 0.1..=1e6;
}

/// MAVLink output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct MavlinkConfig {
    /// Serial device.
    pub(crate) device: PathBuf,
    /// Baud rate.
    pub(crate) baud: u32,
    /// Our system id.
    #[serde(default = "default_sysid")]
    pub system_id: u8,
    /// Our component id (197 = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    #[serde(default = "default_compid")]
    pub component_id: u8,
    /// Messages to send, each for the fixes it can carry: ODOMETRY for every fix (a NaN quaternion
    /// when the heading is unknown), VISION_POSITION_ESTIMATE only with a heading, GPS_INPUT for
    /// every fix (needs a geodetic origin).
    #[serde(default = "default_messages")]
    pub(crate) messages: Vec<MavlinkMessage>,
    /// Most fixes per second.
    #[serde(default = "default_rate")]
    pub(crate) rate_hz: f64,
    /// Send SET_GPS_GLOBAL_ORIGIN (the map origin as the autopilot's EKF origin) at start and every
    /// 10 s, when the map or `[geodetic]` has an origin.
    #[serde(default = "default_true")]
    pub(crate) send_origin: bool,
}

fn default_sysid() -> u8 {
    crate::output::mavlink::MavlinkConfig::default().system_id
}
fn default_compid() -> u8 {
    crate::output::mavlink::MavlinkConfig::default().component_id
}
fn default_messages() -> Vec<MavlinkMessage> {
    vec![MavlinkMessage::Odometry]
}

/// A MAVLink message the output can send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum MavlinkMessage {
    /// ODOMETRY (ArduPilot/PX4 external navigation).
    Odometry,
    /// VISION_POSITION_ESTIMATE (needs a heading).
    VisionPositionEstimate,
    /// GPS_INPUT (a GPS for the autopilot; every fix).
    GpsInput,
}
fn default_rate() -> f64 {
    10.0
}

/// NMEA output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct NmeaConfig {
    /// Serial device.
    pub(crate) device: PathBuf,
    /// Baud rate.
    pub(crate) baud: u32,
    /// Most fixes per second.
    #[serde(default = "default_rate")]
    pub(crate) rate_hz: f64,
}

/// DroneCAN output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// SocketCAN interface (can0).
    pub(crate) interface: String,
    /// Our node id (1..=127).
    pub(crate) node_id: u8,
    /// Transfer priority (0 highest ..= 31).
    #[serde(default = "default_priority")]
    pub(crate) priority: u8,
    /// Most fixes per second.
    #[serde(default = "default_rate")]
    pub(crate) rate_hz: f64,
}

fn default_priority() -> u8 {
    crate::output::dronecan::DroneCanConfig::default().priority
}

/// UDP JSON-lines output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct UdpOutputConfig {
    /// Destination (port 0 is refused).
    pub(crate) address: SocketAddr,
    /// Most fixes per second.
    #[serde(default = "default_rate")]
    pub(crate) rate_hz: f64,
}

/// The `(table, key)` pairs that name files; relative ones in a config file are taken from its folder.
const FILE_KEYS: [(&str, &str); 4] =
    [("sensor", "calibration"), ("source", "path"), ("model", "path"), ("map", "path")];

fn resolve_file_paths(tree: &mut toml::Table, folder: &Path) -> Result<(), ConfigError> {
    for (table, key) in FILE_KEYS {
        let Some(toml::Value::String(value)) = tree.get_mut(table).and_then(|t| t.get_mut(key)) else {
            continue;
        };
        if Path::new(value.as_str()).is_absolute() {
            continue;
        }
        let joined = folder.join(value.as_str());
        let Some(joined) = joined.to_str() else {
            return Err(ConfigError::Invalid(format!("{table}.{key}: {} is not valid UTF-8", joined.display())));
        };
        *value = joined.to_string();
    }
    Ok(())
}

/// Apply `section.key=value` to a TOML tree; the value is read as TOML (number, bool, string,
/// array) and as a plain string when it is not valid TOML.
pub(crate) fn apply_override(tree: &mut toml::Table, spec: &str) -> Result<(), ConfigError> {
    let (path, raw) = spec.split_once('=').ok_or_else(|| ConfigError::Override(spec.into()))?;
    let keys: Vec<&str> = path.trim().split('.').collect();
    if keys.iter().any(|k| k.is_empty()) {
        return Err(ConfigError::Override(spec.into()));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let (last, parents) = keys.split_last().expect("non-empty");
    let mut table = tree;
    for key in parents {
        let entry = table.entry(key.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry.as_table_mut().ok_or_else(|| ConfigError::Override(format!("{spec}: {key} is not a section")))?;
    }
    table.insert(last.to_string(), value);
    Ok(())
}

/// The `[model]`, `[map]` and `[track]` sections of a command that has no configuration file (the
/// evaluation commands): the model and map paths, then `--set section.key=value` overrides, read
/// through the same sections, defaults and checks as a configuration file's.
pub(crate) fn offline_sections(
    model: &Path,
    map: Option<&Path>,
    overrides: &[String],
) -> Result<(ModelConfig, Option<MapConfig>, TrackConfig), ConfigError> {
    let path = |p: &Path| toml::Value::String(p.to_string_lossy().into_owned());
    let section = |key: &str, p: &Path| toml::Table::from_iter([(key.to_string(), path(p))]);
    let mut tree = toml::Table::new();
    tree.insert("model".into(), toml::Value::Table(section("path", model)));
    if let Some(map) = map {
        tree.insert("map".into(), toml::Value::Table(section("path", map)));
    }
    for spec in overrides {
        let known = ["model.", "map.", "track."].iter().any(|s| spec.trim_start().starts_with(s));
        if !known {
            return Err(ConfigError::Override(format!("{spec}: only model.*, map.* and track.* settings apply here")));
        }
        if map.is_none() && spec.trim_start().starts_with("map.") {
            return Err(ConfigError::Override(format!("{spec}: no map is used")));
        }
        apply_override(&mut tree, spec)?;
    }
    let parse = |e: toml::de::Error| ConfigError::Parse { path: "--set".into(), reason: e.to_string() };
    let mut take = |key: &str| tree.remove(key);
    let model: ModelConfig = take("model").expect("inserted").try_into().map_err(parse)?;
    let map: Option<MapConfig> = take("map").map(|m| m.try_into().map_err(parse)).transpose()?;
    let track: TrackConfig = take("track").map(|t| t.try_into().map_err(parse)).transpose()?.unwrap_or_default();
    model.validate()?;
    if let Some(m) = &map {
        m.validate()?;
    }
    track.validate()?;
    Ok((model, map, track))
}

impl Config {
    /// The WGS84 tie of the map frame: `[geodetic]` when configured, else the map's own origin.
    pub fn origin_or(&self, map_origin: Option<crate::map::GeodeticOrigin>) -> Option<crate::map::GeodeticOrigin> {
        self.geodetic.or(map_origin)
    }

    /// Read `path`, apply the overrides, check every value. Relative file paths written in the
    /// file (`FILE_KEYS`) are taken from the file's folder, so a config finds the model and map
    /// beside it wherever it is started from; paths given in overrides stay relative to the
    /// working directory.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: name.clone(), source })?;
        let folder = path.parent().unwrap_or(Path::new(""));
        Config::parse(&text, &name, Some(folder), overrides)
    }

    /// Parse TOML text; relative paths stay relative to the working directory (see [`Config::load`]).
    pub fn from_str_with(text: &str, name: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Config::parse(text, name, None, overrides)
    }

    fn parse(text: &str, name: &str, folder: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let parse = |e: toml::de::Error| ConfigError::Parse { path: name.to_string(), reason: e.to_string() };
        let mut tree: toml::Table = toml::from_str(text).map_err(parse)?;
        if let Some(folder) = folder {
            resolve_file_paths(&mut tree, folder)?;
        }
        for spec in overrides {
            apply_override(&mut tree, spec)?;
        }
        let config: Config = toml::Value::Table(tree).try_into().map_err(parse)?;
        config.validate()?;
        Ok(config)
    }

    /// Range and consistency checks.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |s: String| Err(ConfigError::Invalid(s));
        self.sensor.validate()?;
        match self.source {
            SourceConfig::Pcap { speed, port, max_gap_s, .. } => {
                let (speeds, gaps) = (crate::sensor::Pace::SPEED, crate::sensor::Pace::MAX_GAP_S);
                if !speeds.contains(&speed) {
                    return bad(format!(
                        "source.speed is {speed:?}, must be {} to {} (times the recorded pace)",
                        speeds.start(),
                        speeds.end()
                    ));
                }
                if !gaps.contains(&max_gap_s) {
                    return bad(format!(
                        "source.max_gap_s is {max_gap_s:?}, must be {} to {} s",
                        gaps.start(),
                        gaps.end()
                    ));
                }
                if port == 0 {
                    return bad("source.port must be a UDP port, 1 to 65535".into());
                }
            }
            SourceConfig::Udp { receive_buffer, silence_timeout_ms, .. } => {
                let (silence, buffer) = (SourceConfig::SILENCE_TIMEOUT_MS, SourceConfig::RECEIVE_BUFFER);
                if !silence.contains(&silence_timeout_ms) {
                    return bad(format!(
                        "source.silence_timeout_ms is {silence_timeout_ms}, must be {} to {} ms",
                        silence.start(),
                        silence.end()
                    ));
                }
                if !buffer.contains(&receive_buffer) {
                    return bad(format!(
                        "source.receive_buffer is {receive_buffer}, must be {} to {} bytes",
                        buffer.start(),
                        buffer.end()
                    ));
                }
            }
        }
        self.bev.resolve()?;
        self.model.validate()?;
        self.map.validate()?;
        let p = &self.pipeline;
        if !(1..=PipelineConfig::MAX_QUEUE_DEPTH).contains(&p.queue_depth) {
            return bad(format!(
                "pipeline.queue_depth is {}, must be 1 to {} (each slot is a scan buffer reserved at start)",
                p.queue_depth,
                PipelineConfig::MAX_QUEUE_DEPTH
            ));
        }
        if !PipelineConfig::REPORT_INTERVAL_S.contains(&p.report_interval_s) {
            return bad("pipeline.report_interval_s must be 0.1 to 86400".into());
        }
        self.track.validate()?;
        if let Some(g) = &self.geodetic {
            g.check().map_err(|e| ConfigError::Invalid(format!("geodetic.{e}")))?;
        }
        let rates = [
            ("mavlink", self.outputs.mavlink.as_ref().map(|o| o.rate_hz)),
            ("nmea", self.outputs.nmea.as_ref().map(|o| o.rate_hz)),
            ("can", self.outputs.can.as_ref().map(|o| o.rate_hz)),
            ("udp", self.outputs.udp.as_ref().map(|o| o.rate_hz)),
        ];
        for (output, rate) in rates {
            if let Some(rate) = rate {
                let (low, high) = OutputsConfig::RATE_HZ.into_inner();
                float_in(&format!("outputs.{output}.rate_hz"), rate, Low::From(low), high)?;
            }
        }
        if let Some(m) = &self.outputs.mavlink {
            if m.messages.is_empty() {
                return bad("outputs.mavlink.messages is empty: the output would send only heartbeats".into());
            }
            if m.baud == 0 {
                return bad("outputs.mavlink.baud must be positive".into());
            }
            if m.system_id == 0 || m.component_id == 0 {
                return bad("outputs.mavlink: system_id and component_id 1 to 255 (0 addresses every system)".into());
            }
        }
        if let Some(n) = &self.outputs.nmea {
            if n.baud == 0 {
                return bad("outputs.nmea.baud must be positive".into());
            }
        }
        if let Some(u) = &self.outputs.udp {
            if u.address.port() == 0 {
                return bad(format!("outputs.udp.address {}: port 0 is not a destination", u.address));
            }
        }
        if let Some(c) = &self.outputs.can {
            if !(1..=127).contains(&c.node_id) || c.priority > 31 {
                return bad("outputs.can: node_id 1..=127, priority 0..=31".into());
            }
        }
        Ok(())
    }
}

/// The lower end of a float setting's range.
#[derive(Debug, Clone, Copy)]
enum Low {
    /// Excluded.
    Above(f64),
    /// Included.
    From(f64),
}

/// `value` above `low` and at most `high`, else an error naming `key` and the range (NaN is outside
/// every range).
fn float_in(key: &str, value: f64, low: Low, high: f64) -> Result<(), ConfigError> {
    let (above, range) = match low {
        Low::Above(l) => (value > l, format!("({l}, {high}]")),
        Low::From(l) => (value >= l, format!("[{l}, {high}]")),
    };
    if above && value <= high {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!("{key} is {value}, must be within {range}")))
    }
}

#[cfg(test)]
mod float_walk;

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[sensor]
model = "VLP-16"
[source]
kind = "pcap"
path = "capture.pcap"
[model]
path = "m.onnx"
[map]
path = "m.map"
"#;

    #[test]
    fn minimal_config_gets_defaults() {
        let c = Config::from_str_with(MINIMAL, "t", &[]).unwrap();
        assert_eq!(c.sensor.min_coverage, 0.95);
        assert_eq!(c.pipeline.queue_depth, 1);
        assert!(c.outputs.udp.is_none());
    }

    #[test]
    fn overrides_set_nested_keys_and_typed_values() {
        let sets = vec!["outputs.udp.address=127.0.0.1:9000".to_string(), "pipeline.queue_depth=3".to_string()];
        let c = Config::from_str_with(MINIMAL, "t", &sets).unwrap();
        assert_eq!(c.outputs.udp.unwrap().address, "127.0.0.1:9000".parse().unwrap());
        assert_eq!(c.pipeline.queue_depth, 3);
    }

    #[test]
    fn file_paths_are_taken_from_the_config_folder_and_overrides_from_the_working_directory() {
        let dir = std::env::temp_dir().join(format!("bev-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("robot.toml");
        std::fs::write(&file, MINIMAL.replace("\"m.onnx\"", "\"/opt/bev/m.onnx\"")).unwrap();
        let c = Config::load(&file, &["map.path=other.map".into()]).unwrap();
        assert_eq!(c.model.path, PathBuf::from("/opt/bev/m.onnx"));
        assert_eq!(c.map.path, PathBuf::from("other.map"));
        match &c.source {
            SourceConfig::Pcap { path, .. } => assert_eq!(path, &dir.join("capture.pcap")),
            other => panic!("{other:?}"),
        }
        let c = Config::load(&file, &[]).unwrap();
        assert_eq!(c.map.path, dir.join("m.map"));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        assert!(Config::from_str_with(&format!("{MINIMAL}\n[extra]\nx = 1\n"), "t", &[]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &["sensor.colour=1".into()]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &["sensor.model=VLP-99".into()]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &["pipeline.queue_depth=0".into()]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &["model.workers=0".into()]).is_err());
        assert_eq!(Config::from_str_with(MINIMAL, "t", &["model.workers=2".into()]).unwrap().model.workers, 2);
        assert!(Config::from_str_with(MINIMAL, "t", &["sensor.min_range_m=\"near\"".into()]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &["noequals".into()]).is_err());
        assert!(Config::from_str_with(
            MINIMAL,
            "t",
            &["outputs.can.interface=can0".into(), "outputs.can.node_id=200".into()]
        )
        .is_err());
    }

    /// `run`'s sweep starts where the sensor's scans are cut: encoder azimuth turns clockwise from forward.
    #[test]
    fn the_sweep_of_run_starts_at_the_sensor_cut() {
        let t = TrackConfig::default();
        assert!((t.odometry().sweep.start_rad - std::f64::consts::PI).abs() < 1e-12);
        let cut = t.odometry_for_cut(90.0).sweep;
        assert!((cut.start_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-6 && cut.clockwise);
        // The sweep begins at the cut and turns clockwise (azimuth decreasing): just past the cut is
        // half a sweep before the middle, just before it half a sweep after.
        assert!((cut.time_from_middle(-std::f64::consts::FRAC_PI_2 - 1e-6) + 0.05).abs() < 1e-6);
        assert!((cut.time_from_middle(-std::f64::consts::FRAC_PI_2 + 1e-6) - 0.05).abs() < 1e-6);
    }

    /// Zero, absurd and unbounded sizes, rates and timeouts are refused with the key and its range.
    #[test]
    fn limits_are_checked() {
        let udp = |extra: &str| format!("source={{kind=\"udp\", bind=\"0.0.0.0:2368\"{extra}}}");
        let refused: Vec<(String, &str)> = vec![
            ("pipeline.queue_depth=1000000".into(), "pipeline.queue_depth is 1000000, must be 1 to 64"),
            ("pipeline.queue_depth=65".into(), "pipeline.queue_depth"),
            ("pipeline.report_interval_s=0.0".into(), "pipeline.report_interval_s"),
            (udp(", silence_timeout_ms=0"), "source.silence_timeout_ms is 0, must be 10 to 60000 ms"),
            (udp(", silence_timeout_ms=100000000"), "source.silence_timeout_ms"),
            (udp(", receive_buffer=0"), "source.receive_buffer is 0"),
            ("source.port=0".into(), "source.port"),
            ("source.speed=1e-300".into(), "source.speed is 1e-300, must be 0.01 to 1000"),
            ("source.speed=1e9".into(), "source.speed is 1000000000.0"),
            ("source.speed=nan".into(), "source.speed is NaN"),
            ("source.max_gap_s=0.0".into(), "source.max_gap_s is 0.0, must be 0.1 to 86400 s"),
            ("source.max_gap_s=inf".into(), "source.max_gap_s is inf"),
            ("outputs.udp.address=127.0.0.1:0".into(), "port 0 is not a destination"),
            ("model.threads=0".into(), "model: threads must be 1 to 256"),
            ("model.threads=1000000".into(), "model: threads"),
            ("model.descriptor_dim=0".into(), "descriptor_dim"),
            ("model.input_height=0".into(), "input_height"),
            ("sensor.min_points=0".into(), "sensor.min_points must be 1 to"),
            ("sensor.min_points=100000000".into(), "sensor.min_points"),
            ("sensor.max_range_m=1e30".into(), "max_range_m"),
            ("map.accept_feature_distance=3.0".into(), "map.accept_feature_distance must be in (0, 2]"),
            ("map.accept_unregistered_feature_distance=nan".into(), "map.accept_unregistered_feature_distance"),
            ("map.accept_unregistered_feature_distance=1e9".into(), "map.accept_unregistered_feature_distance"),
            ("map.accept_unregistered_feature_distance=-0.5".into(), "map.accept_unregistered_feature_distance"),
            ("map.register_threads=0".into(), "map.register_threads must be 1 or 2"),
            ("map.register_threads=3".into(), "map.register_threads must be 1 or 2"),
            ("track.point_threads=0".into(), "track.point_threads must be 1 or 2"),
            ("track.point_threads=3".into(), "track.point_threads must be 1 or 2"),
            ("map.accept_registration_margin=nan".into(), "map.accept_registration_margin must be in [0, 2]"),
            ("map.accept_registration_margin=-0.1".into(), "map.accept_registration_margin must be in [0, 2]"),
            ("track.sweep_s=-0.1".into(), "track.sweep_s is -0.1, must be within [0, 1]"),
            ("track.sweep_start_deg=nan".into(), "track.sweep_start_deg is NaN, must be within [-360, 360]"),
            ("track.fine_sigma_cells=4.0".into(), "track.fine_sigma_cells is 4, must be within [0, 3]"),
            ("outputs.udp={address=\"127.0.0.1:9000\", rate_hz=1e9}".into(), "outputs.udp.rate_hz is 1000000000"),
            ("outputs.udp={address=\"127.0.0.1:9000\", rate_hz=1e-300}".into(), "outputs.udp.rate_hz is 0.00"),
            ("geodetic={lat_deg=1.0, lon_deg=2.0, alt_m=1e9, heading_deg=0.0}".into(), "geodetic.alt_m is 1000000000"),
        ];
        for (set, says) in refused {
            let err = Config::from_str_with(MINIMAL, "t", std::slice::from_ref(&set)).err();
            let err = err.unwrap_or_else(|| panic!("{set} accepted")).to_string();
            assert!(err.contains(says), "{set}: {err}");
        }
        let mavlink = |ids: &str| format!("outputs.mavlink={{device=\"/dev/null\", baud=57600{ids}}}");
        assert!(Config::from_str_with(MINIMAL, "t", &[mavlink(", system_id=0")]).is_err());
        assert!(Config::from_str_with(MINIMAL, "t", &[mavlink(", component_id=0")]).is_err());
        let accepted = [
            "pipeline.queue_depth=64".to_string(),
            udp(", silence_timeout_ms=10"),
            mavlink(""),
            "sensor.min_points=1".into(),
            "source.speed=0.01".into(),
            "source.speed=1000.0".into(),
            "source.max_gap_s=86400.0".into(),
        ];
        for set in accepted {
            Config::from_str_with(MINIMAL, "t", std::slice::from_ref(&set)).unwrap_or_else(|e| panic!("{set}: {e}"));
        }
    }
}
