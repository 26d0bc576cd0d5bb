//! The configured outputs as fix sinks: MAVLink 2 and NMEA 0183 over serial ports, DroneCAN over
//! SocketCAN (with the `socketcan` feature), JSON lines over UDP. Each has its own rate limit; a
//! change between fix and no-fix always goes out at once.

use std::io::Write;
use std::time::{Duration, Instant};

use super::sink::FixSink;
use crate::config::{Config, MavlinkConfig as MavlinkSection, MavlinkMessage, NmeaConfig as NmeaSection};
use crate::fix::LiveFix;
use crate::map::GeodeticOrigin;
use crate::output::dronecan::{CanTransport, DroneCanConfig, DroneCanEncoder, Health, Mode};
use crate::output::geodetic::MapFrame;
use crate::output::mavlink::{MavlinkConfig, MavlinkEncoder};
use crate::output::nmea::{NmeaConfig, NmeaEncoder};
use crate::output::rate::RateLimiter;
use crate::output::udp_json::UdpJsonSender;

fn open_serial(device: &std::path::Path, baud: u32) -> std::io::Result<Box<dyn Write + Send>> {
    let port = tokio_serial::new(device.to_string_lossy(), baud)
        .timeout(Duration::from_millis(200))
        .open()
        .map_err(|e| std::io::Error::other(format!("{}: {e}", device.display())))?;
    Ok(port)
}

struct MavlinkSink {
    port: Box<dyn Write + Send>,
    encoder: MavlinkEncoder,
    messages: Vec<MavlinkMessage>,
    rate: RateLimiter,
    last_heartbeat: Option<Instant>,
}

impl FixSink for MavlinkSink {
    fn name(&self) -> &str {
        "mavlink"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        if self.last_heartbeat.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            self.port.write_all(self.encoder.heartbeat())?;
            self.last_heartbeat = Some(Instant::now());
        }
        if !self.rate.allow(fix.time_unix_us, fix.is_fix()) {
            return Ok(());
        }
        for message in &self.messages {
            let frame = match message {
                MavlinkMessage::Odometry => self.encoder.odometry(fix),
                MavlinkMessage::VisionPositionEstimate => self.encoder.vision_position_estimate(fix),
                MavlinkMessage::GpsInput => Some(self.encoder.gps_input(fix)),
            };
            if let Some(bytes) = frame {
                self.port.write_all(bytes)?;
            }
        }
        self.port.flush()
    }
}

struct NmeaSink {
    port: Box<dyn Write + Send>,
    encoder: NmeaEncoder,
    rate: RateLimiter,
}

impl FixSink for NmeaSink {
    fn name(&self) -> &str {
        "nmea"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        if !self.rate.allow(fix.time_unix_us, fix.is_fix()) {
            return Ok(());
        }
        for sentence in [self.encoder.gga(fix), self.encoder.rmc(fix), self.encoder.gst(fix)] {
            self.port.write_all(sentence.as_bytes())?;
        }
        if let Some(hdt) = self.encoder.hdt(fix) {
            self.port.write_all(hdt.as_bytes())?;
        }
        self.port.flush()
    }
}

struct UdpSink {
    sender: UdpJsonSender,
    rate: RateLimiter,
}

impl FixSink for UdpSink {
    fn name(&self) -> &str {
        "udp"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        if self.rate.allow(fix.time_unix_us, fix.is_fix()) {
            self.sender.send(fix)?;
        }
        Ok(())
    }
}

/// The sinks the configuration enables. The map's own origin is used unless `[geodetic]` overrides
/// it; outputs that carry WGS84 positions (GPS_INPUT, NMEA, DroneCAN) need one.
pub fn configured_sinks(config: &Config, map_origin: Option<GeodeticOrigin>) -> Result<Vec<Box<dyn FixSink>>, String> {
    let origin = config.origin_or(map_origin);
    let frame = MapFrame::new(origin).map_err(|e| e.to_string())?;
    let needs_origin = |what: &str| -> Result<(), String> {
        if origin.is_none() {
            return Err(format!("{what} sends WGS84 positions: configure [geodetic] or build the map with --origin"));
        }
        Ok(())
    };
    let mut sinks: Vec<Box<dyn FixSink>> = Vec::new();
    let outputs = &config.outputs;
    if let Some(MavlinkSection { device, baud, system_id, component_id, messages, rate_hz }) = &outputs.mavlink {
        if messages.contains(&MavlinkMessage::GpsInput) {
            needs_origin("outputs.mavlink gps_input")?;
        }
        if messages.contains(&MavlinkMessage::VisionPositionEstimate) {
            log::warn!(
                "outputs.mavlink: VISION_POSITION_ESTIMATE needs a heading; it is sent only for fixes with a yaw \
                 (ODOMETRY goes out for every fix, with a NaN quaternion when the heading is unknown)"
            );
        }
        let encoder = MavlinkEncoder::new(MavlinkConfig {
            system_id: *system_id,
            component_id: *component_id,
            frame,
            ..MavlinkConfig::default()
        });
        sinks.push(Box::new(MavlinkSink {
            port: open_serial(device, *baud).map_err(|e| format!("outputs.mavlink: {e}"))?,
            encoder,
            messages: messages.clone(),
            rate: RateLimiter::from_hz(*rate_hz),
            last_heartbeat: None,
        }));
    }
    if let Some(NmeaSection { device, baud, rate_hz }) = &outputs.nmea {
        needs_origin("outputs.nmea")?;
        let encoder = NmeaEncoder::new(NmeaConfig { frame, ..NmeaConfig::default() });
        sinks.push(Box::new(NmeaSink {
            port: open_serial(device, *baud).map_err(|e| format!("outputs.nmea: {e}"))?,
            encoder,
            rate: RateLimiter::from_hz(*rate_hz),
        }));
    }
    if let Some(can) = &outputs.can {
        needs_origin("outputs.can")?;
        sinks.push(can_sink(can, origin)?);
    }
    if let Some(udp) = &outputs.udp {
        let sender = UdpJsonSender::new(("0.0.0.0", 0), udp.address, frame).map_err(|e| format!("outputs.udp: {e}"))?;
        sinks.push(Box::new(UdpSink { sender, rate: RateLimiter::from_hz(udp.rate_hz) }));
    }
    Ok(sinks)
}

/// DroneCAN Fix2 (and a 1 Hz NodeStatus) over any CAN transport.
struct CanSink<T: CanTransport> {
    transport: T,
    encoder: DroneCanEncoder,
    rate: RateLimiter,
    started: Instant,
    last_status: Option<Instant>,
}

impl<T: CanTransport + Send> FixSink for CanSink<T> {
    fn name(&self) -> &str {
        "dronecan"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        if self.last_status.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            let uptime = self.started.elapsed().as_secs() as u32;
            self.encoder.send_node_status(uptime, Health::Ok, Mode::Operational, 0, &mut self.transport)?;
            self.last_status = Some(Instant::now());
        }
        if self.rate.allow(fix.time_unix_us, fix.is_fix()) {
            self.encoder.send_fix2(fix, &mut self.transport)?;
        }
        Ok(())
    }
}

/// The `[outputs.can]` sink over `transport` (SocketCAN in `run`; any transport in tests).
pub fn dronecan_sink<T: CanTransport + Send + 'static>(
    can: &crate::config::CanConfig,
    origin: Option<GeodeticOrigin>,
    transport: T,
) -> Result<Box<dyn FixSink>, String> {
    let frame = MapFrame::new(origin).map_err(|e| format!("outputs.can: {e}"))?;
    let encoder = DroneCanEncoder::new(DroneCanConfig {
        node_id: can.node_id,
        priority: can.priority,
        frame,
        ..Default::default()
    })
    .map_err(|e| format!("outputs.can: {e}"))?;
    Ok(Box::new(CanSink {
        transport,
        encoder,
        rate: RateLimiter::from_hz(can.rate_hz),
        started: Instant::now(),
        last_status: None,
    }))
}

#[cfg(feature = "socketcan")]
fn can_sink(can: &crate::config::CanConfig, origin: Option<GeodeticOrigin>) -> Result<Box<dyn FixSink>, String> {
    use crate::output::dronecan::SocketCanTransport;
    let transport =
        SocketCanTransport::open(&can.interface).map_err(|e| format!("outputs.can: {}: {e}", can.interface))?;
    dronecan_sink(can, origin, transport)
}

#[cfg(not(feature = "socketcan"))]
fn can_sink(can: &crate::config::CanConfig, _origin: Option<GeodeticOrigin>) -> Result<Box<dyn FixSink>, String> {
    Err(format!(
        "outputs.can ({}): this build has no SocketCAN support; rebuild with --features socketcan",
        can.interface
    ))
}
