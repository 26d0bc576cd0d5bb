//! The packet source a `[source]` section describes (the scan path itself is built in
//! [`crate::localizer`]).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use crate::config::SourceConfig;
use crate::sensor::{Capture, Pace, PayloadSource, SensorModel, SourceError, UdpConfig, UdpSource};

/// The source could not be opened (the message names the capture or address).
#[derive(Debug, thiserror::Error)]
#[error("source: {0}")]
pub struct SourceSetupError(pub SourceError);

impl From<SourceError> for SourceSetupError {
    fn from(e: SourceError) -> Self {
        SourceSetupError(e)
    }
}

/// The payload source a source section describes (live UDP, or a capture at its recorded pace),
/// ending with `SourceError::Stopped` while it waits once `stop` is set.
pub fn payload_source(
    source: &SourceConfig,
    model: SensorModel,
    stop: &Arc<AtomicBool>,
) -> Result<Box<dyn PayloadSource + Send>, SourceSetupError> {
    Ok(match source {
        SourceConfig::Udp { bind, sensor_ip, receive_buffer, silence_timeout_ms } => Box::new(
            UdpSource::bind(UdpConfig {
                bind: *bind,
                sensor_ip: *sensor_ip,
                receive_buffer: *receive_buffer,
                silence_timeout: Duration::from_millis(*silence_timeout_ms),
            })?
            .stop_on(Arc::clone(stop)),
        ),
        SourceConfig::Pcap { path, speed, max_gap_s, r#loop, port } => {
            let raw_period = Duration::from_secs_f64(f64::from(model.packet_period_us(false)) * 1e-6);
            // Out of range (a configuration not from `Config::load`), the pace is refused by name.
            let max_gap = Duration::try_from_secs_f64(*max_gap_s).unwrap_or(Duration::MAX);
            let pace = Pace::Recorded { speed: *speed, raw_period, max_gap };
            Box::new(Capture::open_with(path, *port, pace, *r#loop)?.stop_on(Arc::clone(stop)))
        }
    })
}
