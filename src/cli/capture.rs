//! Options shared by the subcommands that decode captures: a `[sensor]` section on the command line.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::config::{ReturnMode, SensorConfig};
use crate::localizer::assembler;
use crate::sensor::{ScanAssembler, SensorModel};

/// Decoding options (the fields of the config's `[sensor]` section).
#[derive(Args, Clone)]
pub(crate) struct CaptureArgs {
    /// Sensor model (VLP-16, VLP-16-HiRes, VLP-32C, HDL-32E, HDL-64E-S2, HDL-64E-S3, VLS-128);
    /// default: taken from the stream (product byte, bank layout, packet spacing).
    #[arg(long, value_parser = parse_model)]
    pub(crate) sensor: Option<SensorModel>,
    /// Decode a stream that contradicts --sensor anyway (it is still reported).
    #[arg(long)]
    pub(crate) accept_model_mismatch: bool,
    /// Calibration file (ROS YAML or db.xml); default: the model's built-in angles.
    #[arg(long)]
    pub(crate) calib: Option<PathBuf>,
    /// Echo selection: strongest, last or dual (default: `sensor.return_mode`'s).
    #[arg(long = "return")]
    pub(crate) return_mode: Option<ReturnMode>,
    /// Azimuth (degrees) where revolutions are cut (default: `sensor.cut_deg`'s).
    #[arg(long)]
    pub(crate) cut_deg: Option<f32>,
    /// Shortest range kept (m; default: `sensor.min_range_m`'s).
    #[arg(long)]
    pub(crate) min_range: Option<f32>,
    /// Longest range kept (m; default: `sensor.max_range_m`'s).
    #[arg(long)]
    pub(crate) max_range: Option<f32>,
    /// Keep only this azimuth sector, degrees A..B (wraps through 0 when A > B).
    #[arg(long, value_parser = parse_window)]
    pub(crate) azimuth_window: Option<[f32; 2]>,
    /// Share of a turn a revolution must cover to be used (0..1; default: `sensor.min_coverage`'s).
    #[arg(long)]
    pub(crate) min_coverage: Option<f32>,
    /// UDP destination port of data packets in pcap captures.
    #[arg(long, default_value_t = crate::sensor::DATA_PORT)]
    pub(crate) port: u16,
}

fn parse_model(s: &str) -> Result<SensorModel, String> {
    SensorModel::from_name(s).ok_or_else(|| format!("unknown sensor model '{s}'"))
}

fn parse_window(s: &str) -> anyhow::Result<[f32; 2]> {
    let (a, b) = s.split_once("..").context("azimuth window must be A..B in degrees")?;
    let deg = |t: &str| -> anyhow::Result<f32> {
        let v: f32 = t.trim().parse().with_context(|| format!("bad azimuth '{t}'"))?;
        anyhow::ensure!((0.0..=360.0).contains(&v), "azimuth {v} outside 0..360");
        Ok(v)
    };
    Ok([deg(a)?, deg(b)?])
}

impl CaptureArgs {
    /// These options as a `[sensor]` section.
    pub(crate) fn sensor_config(&self) -> anyhow::Result<SensorConfig> {
        let base = SensorConfig::new(self.sensor);
        let sensor = SensorConfig {
            refuse_model_mismatch: !self.accept_model_mismatch,
            calibration: self.calib.clone(),
            return_mode: self.return_mode.unwrap_or(base.return_mode),
            cut_deg: self.cut_deg.unwrap_or(base.cut_deg),
            min_range_m: self.min_range.unwrap_or(base.min_range_m),
            max_range_m: self.max_range.unwrap_or(base.max_range_m),
            min_coverage: self.min_coverage.unwrap_or(base.min_coverage),
            azimuth_window_deg: self.azimuth_window,
            ..base
        };
        sensor.validate()?;
        Ok(sensor)
    }

    /// A scan assembler from these options.
    pub(crate) fn assembler(&self) -> anyhow::Result<ScanAssembler> {
        Ok(assembler(&self.sensor_config()?)?)
    }
}
