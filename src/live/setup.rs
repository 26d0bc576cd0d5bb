//! Turning configuration sections into the pipeline's stages.

use std::time::Duration;

use sha2::{Digest, Sha256};

use crate::config::{Config, SensorConfig, SourceConfig};
use crate::map::{Map, MapError};
use crate::sensor::{
    AssemblerConfig, Calibration, Capture, Decoder, DecoderConfig, DualSelection, Pace, PayloadSource, ScanAssembler,
    SensorModel, SourceError, UdpConfig, UdpSource,
};

/// Errors building a stage.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The sensor section names an unknown model or echo mode.
    #[error("sensor: {0}")]
    Sensor(String),
    /// The calibration or decoder could not be made.
    #[error("sensor: {0}")]
    Decoder(String),
    /// The source could not be opened.
    #[error("source: {0}")]
    Source(#[from] SourceError),
}

/// The configured map, checked against the model file's bytes, with its reference
/// neighbourhoods precomputed for the configured `map.eps_m` (the estimator then allocates nothing).
pub fn configured_map(config: &Config, model_bytes: &[u8]) -> Result<Map, MapError> {
    let mut map = Map::load(&config.map.path, Some(&Sha256::digest(model_bytes).into()))?;
    if let Some(eps) = config.map.eps_m {
        map.set_neighbour_radius(eps);
    }
    Ok(map)
}

/// The scan assembler a sensor section describes.
pub fn assembler(sensor: &SensorConfig) -> Result<ScanAssembler, SetupError> {
    let model = SensorModel::from_name(&sensor.model)
        .ok_or_else(|| SetupError::Sensor(format!("unknown model '{}'", sensor.model)))?;
    let calibration = match &sensor.calibration {
        Some(path) => {
            Calibration::from_file(path).map_err(|e| SetupError::Decoder(format!("{}: {e}", path.display())))?
        }
        None => Calibration::builtin(model).map_err(|e| SetupError::Decoder(e.to_string()))?,
    };
    let dual_selection = match sensor.return_mode.as_str() {
        "strongest" => DualSelection::Strongest,
        "last" => DualSelection::Last,
        "dual" => DualSelection::Both,
        other => return Err(SetupError::Sensor(format!("return mode '{other}'"))),
    };
    let config = DecoderConfig {
        min_range_m: sensor.min_range_m,
        max_range_m: sensor.max_range_m,
        dual_selection,
        azimuth_window: None,
        interpolate_azimuth: true,
    };
    let decoder = Decoder::new(model, calibration, config).map_err(|e| SetupError::Decoder(e.to_string()))?;
    let assembly = AssemblerConfig {
        cut_azimuth_deg: sensor.cut_deg,
        min_coverage: sensor.min_coverage,
        ..AssemblerConfig::for_model(model)
    };
    Ok(ScanAssembler::new(decoder, assembly))
}

/// The payload source a source section describes (live UDP, or a capture at its recorded pace).
pub fn payload_source(source: &SourceConfig, model: SensorModel) -> Result<Box<dyn PayloadSource + Send>, SetupError> {
    Ok(match source {
        SourceConfig::Udp { bind, sensor_ip, receive_buffer, silence_timeout_ms } => {
            Box::new(UdpSource::bind(UdpConfig {
                bind: *bind,
                sensor_ip: *sensor_ip,
                receive_buffer: *receive_buffer,
                silence_timeout: Duration::from_millis(*silence_timeout_ms),
            })?)
        }
        SourceConfig::Pcap { path, speed, r#loop, port } => {
            let raw_period = Duration::from_secs_f64(f64::from(model.packet_period_us(false)) * 1e-6);
            Box::new(Capture::open_with(path, *port, Pace::Recorded { speed: *speed, raw_period }, *r#loop)?)
        }
    })
}
