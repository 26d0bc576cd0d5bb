//! Options shared by the subcommands that decode captures: sensor model, calibration, decoder and
//! assembler settings.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use bevplace_edge::sensor::{
    AssemblerConfig, AzimuthWindow, Calibration, Decoder, DecoderConfig, DualSelection, ScanAssembler, SensorModel,
};

/// Which echoes to keep.
#[derive(Clone, Copy, ValueEnum)]
pub enum ReturnChoice {
    /// Strongest return.
    Strongest,
    /// Last return.
    Last,
    /// Both returns of dual-return packets.
    Dual,
}

/// Decoding options.
#[derive(Args, Clone)]
pub struct CaptureArgs {
    /// Sensor model (VLP-16, VLP-16-HiRes, VLP-32C, HDL-32E, HDL-64E-S2, HDL-64E-S3, VLS-128).
    #[arg(long, default_value = "VLP-16")]
    pub sensor: String,
    /// Calibration file (ROS YAML or db.xml); default: the model's built-in angles.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Echo selection.
    #[arg(long = "return", value_enum, default_value = "strongest")]
    pub return_choice: ReturnChoice,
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
    #[arg(long)]
    pub azimuth_window: Option<String>,
    /// Share of a turn a revolution must cover to be used (0..1).
    #[arg(long, default_value_t = 0.95)]
    pub min_coverage: f32,
    /// UDP destination port of data packets in pcap captures.
    #[arg(long, default_value_t = bevplace_edge::sensor::DATA_PORT)]
    pub port: u16,
}

fn parse_window(s: &str) -> anyhow::Result<AzimuthWindow> {
    let (a, b) = s.split_once("..").context("azimuth window must be A..B in degrees")?;
    let deg = |t: &str| -> anyhow::Result<u16> {
        let v: f32 = t.trim().parse().with_context(|| format!("bad azimuth '{t}'"))?;
        anyhow::ensure!((0.0..=360.0).contains(&v), "azimuth {v} outside 0..360");
        Ok(((v * 100.0).round() as u16) % 36_000)
    };
    Ok(AzimuthWindow { start_cdeg: deg(a)?, end_cdeg: deg(b)? })
}

impl CaptureArgs {
    /// The sensor model named by `--sensor`.
    pub fn model(&self) -> anyhow::Result<SensorModel> {
        SensorModel::from_name(&self.sensor).with_context(|| format!("unknown sensor model '{}'", self.sensor))
    }

    /// A scan assembler from these options.
    pub fn assembler(&self) -> anyhow::Result<ScanAssembler> {
        let model = self.model()?;
        let calibration = match &self.calib {
            Some(path) => Calibration::from_file(path).with_context(|| format!("calibration {}", path.display()))?,
            None => Calibration::builtin(model)?,
        };
        let config = DecoderConfig {
            min_range_m: self.min_range,
            max_range_m: self.max_range,
            dual_selection: match self.return_choice {
                ReturnChoice::Strongest => DualSelection::Strongest,
                ReturnChoice::Last => DualSelection::Last,
                ReturnChoice::Dual => DualSelection::Both,
            },
            azimuth_window: self.azimuth_window.as_deref().map(parse_window).transpose()?,
            interpolate_azimuth: true,
        };
        anyhow::ensure!((0.0..=1.0).contains(&self.min_coverage), "--min-coverage must be within 0..1");
        let decoder = Decoder::new(model, calibration, config)?;
        let assembler = AssemblerConfig {
            cut_azimuth_deg: self.cut_deg,
            min_coverage: self.min_coverage,
            ..AssemblerConfig::for_model(model)
        };
        Ok(ScanAssembler::new(decoder, assembler))
    }
}
