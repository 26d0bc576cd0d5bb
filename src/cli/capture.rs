//! Options shared by the subcommands that decode captures: a `[sensor]` section on the command line.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use bevplace_edge::config::{ReturnMode, SensorConfig};
use bevplace_edge::scan_path::assembler;
use bevplace_edge::sensor::{ScanAssembler, SensorModel};

/// Decoding options (the fields of the config's `[sensor]` section).
#[derive(Args, Clone)]
pub struct CaptureArgs {
    /// Sensor model (VLP-16, VLP-16-HiRes, VLP-32C, HDL-32E, HDL-64E-S2, HDL-64E-S3, VLS-128);
    /// default: taken from the stream (product byte, bank layout, packet spacing).
    #[arg(long, value_parser = parse_model)]
    pub sensor: Option<SensorModel>,
    /// Decode a stream that contradicts --sensor anyway (it is still reported).
    #[arg(long)]
    pub accept_model_mismatch: bool,
    /// Calibration file (ROS YAML or db.xml); default: the model's built-in angles.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Echo selection: strongest, last or dual.
    #[arg(long = "return", default_value = "strongest")]
    pub return_mode: ReturnMode,
    /// Azimuth (degrees) where revolutions are cut.
    #[arg(long, default_value_t = 0.0)]
    pub cut_deg: f32,
    /// Shortest range kept (m).
    #[arg(long, default_value_t = 0.4)]
    pub min_range: f32,
    /// Longest range kept (m).
    #[arg(long, default_value_t = 200.0)]
    pub max_range: f32,
    /// Keep only this azimuth sector, degrees A..B (wraps through 0 when A > B).
    #[arg(long, value_parser = parse_window)]
    pub azimuth_window: Option<[f32; 2]>,
    /// Share of a turn a revolution must cover to be used (0..1).
    #[arg(long, default_value_t = 0.95)]
    pub min_coverage: f32,
    /// UDP destination port of data packets in pcap captures.
    #[arg(long, default_value_t = bevplace_edge::sensor::DATA_PORT)]
    pub port: u16,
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
    pub fn sensor_config(&self) -> anyhow::Result<SensorConfig> {
        anyhow::ensure!((0.0..=1.0).contains(&self.min_coverage), "--min-coverage must be within 0..1");
        Ok(SensorConfig {
            refuse_model_mismatch: !self.accept_model_mismatch,
            calibration: self.calib.clone(),
            return_mode: self.return_mode,
            cut_deg: self.cut_deg,
            min_range_m: self.min_range,
            max_range_m: self.max_range,
            min_coverage: self.min_coverage,
            azimuth_window_deg: self.azimuth_window,
            ..SensorConfig::new(self.sensor)
        })
    }

    /// A scan assembler from these options.
    pub fn assembler(&self) -> anyhow::Result<ScanAssembler> {
        Ok(assembler(&self.sensor_config()?)?)
    }
}
