//! The configured outputs as fix sinks: MAVLink 2 and NMEA 0183 over serial ports, DroneCAN over
//! SocketCAN (with the `socketcan` feature), JSON lines over UDP. Each has its own rate limit; a
//! change between fix and no-fix always goes out at once.

use std::io::Write;
use std::time::{Duration, Instant};

use super::sink::{FixSink, LiveFix};
use crate::config::{Config, MavlinkConfig as MavlinkSection, MavlinkMessage, NmeaConfig as NmeaSection};
use crate::fix::FixQuality;
use crate::map::GeodeticOrigin;
use crate::output::dronecan::{CanTransport, DroneCanConfig, DroneCanEncoder, Health, Mode};
use crate::output::geodetic::{LocalTangentPlane, MapAxes};
use crate::output::mavlink::{MavlinkConfig, MavlinkEncoder};
use crate::output::nmea::{NmeaConfig, NmeaEncoder};
use crate::output::rate::RateLimiter;
use crate::output::udp_json::UdpJsonSender;
use crate::output::{Geodetic, Motion, OutputFix, OutputQuality};

/// A jump larger than this between consecutive fixes increments the reset counter (m).
const JUMP_M: f64 = 5.0;

/// Turns pipeline fixes into output fixes: geodetic position, reset counter.
pub struct FixConverter {
    plane: Option<LocalTangentPlane>,
    axes: MapAxes,
    last: Option<[f64; 2]>,
    /// The tracker's re-localisation count at the last fix, when it was tracked.
    last_resets: Option<u8>,
    reset_counter: u8,
}

impl FixConverter {
    /// With an optional WGS84 tie of the map frame (heading: map x axis, degrees clockwise from north).
    pub fn new(origin: Option<GeodeticOrigin>) -> Result<Self, String> {
        let axes = MapAxes {
            x_axis_yaw_rad: origin.map(|o| std::f64::consts::FRAC_PI_2 - o.heading_deg.to_radians()).unwrap_or(0.0),
        };
        let plane = match origin {
            Some(o) => Some(
                LocalTangentPlane::new(
                    Geodetic { lat_deg: o.lat_deg, lon_deg: o.lon_deg, alt_m: o.alt_m, geoid_separation_m: 0.0 },
                    axes,
                )
                .map_err(|e| e.to_string())?,
            ),
            None => None,
        };
        Ok(FixConverter { plane, axes, last: None, last_resets: None, reset_counter: 0 })
    }

    /// The map axes relative to east-north-up.
    pub fn axes(&self) -> MapAxes {
        self.axes
    }

    /// True when geodetic outputs are possible.
    pub fn has_origin(&self) -> bool {
        self.plane.is_some()
    }

    /// The output form of a fix.
    pub fn convert(&mut self, fix: &LiveFix) -> OutputFix {
        let Ok(f) = &fix.fix else {
            self.last = None;
            return OutputFix::no_fix(fix.time_unix_us);
        };
        // A tracked fix jumps when the tracker says so (its re-localisations); any other when it is
        // far from the last one.
        let jumped = match (self.last, &f.track, self.last_resets) {
            (None, _, _) => true,
            (Some(_), Some(t), Some(r)) => t.resets != r,
            (Some(p), _, _) => ((p[0] - f.position[0]).powi(2) + (p[1] - f.position[1]).powi(2)).sqrt() > JUMP_M,
        };
        if jumped {
            self.reset_counter = self.reset_counter.wrapping_add(1);
        }
        self.last_resets = f.track.map(|t| t.resets);
        self.last = Some(f.position);
        let local = [f.position[0], f.position[1], 0.0];
        OutputFix {
            time_unix_us: fix.time_unix_us,
            valid: true,
            local,
            yaw_rad: f.yaw_rad,
            yaw_std_rad: f.yaw_variance.map(|v| v.max(0.0).sqrt()),
            covariance_xy: f.covariance,
            quality: match f.quality {
                FixQuality::Registered => OutputQuality::Registered,
                FixQuality::Estimated => OutputQuality::Estimated,
                FixQuality::MatchOnly => OutputQuality::MatchOnly,
                FixQuality::Tracked => OutputQuality::Tracked,
            },
            geodetic: self.plane.as_ref().map(|p| p.to_geodetic(local)),
            reset_counter: self.reset_counter,
            motion: f.track.map(|t| Motion {
                velocity_body: t.velocity_body,
                velocity_variance: t.velocity_variance,
                yaw_rate: t.yaw_rate,
                correction_age_s: t.correction_age_s,
            }),
        }
    }
}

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
    converter: FixConverter,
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
        let out = self.converter.convert(fix);
        if !self.rate.allow(out.time_unix_us, out.valid) {
            return Ok(());
        }
        for message in &self.messages {
            let frame = match message {
                MavlinkMessage::Odometry => self.encoder.odometry(&out),
                MavlinkMessage::VisionPositionEstimate => self.encoder.vision_position_estimate(&out),
                MavlinkMessage::GpsInput => Some(self.encoder.gps_input(&out)),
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
    converter: FixConverter,
    rate: RateLimiter,
}

impl FixSink for NmeaSink {
    fn name(&self) -> &str {
        "nmea"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        let out = self.converter.convert(fix);
        if !self.rate.allow(out.time_unix_us, out.valid) {
            return Ok(());
        }
        for sentence in [self.encoder.gga(&out), self.encoder.rmc(&out), self.encoder.gst(&out)] {
            self.port.write_all(sentence.as_bytes())?;
        }
        if let Some(hdt) = self.encoder.hdt(&out) {
            self.port.write_all(hdt.as_bytes())?;
        }
        self.port.flush()
    }
}

struct UdpSink {
    sender: UdpJsonSender,
    converter: FixConverter,
    rate: RateLimiter,
}

impl FixSink for UdpSink {
    fn name(&self) -> &str {
        "udp"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        let out = self.converter.convert(fix);
        if self.rate.allow(out.time_unix_us, out.valid) {
            self.sender.send(&out)?;
        }
        Ok(())
    }
}

/// The sinks the configuration enables. The map's own origin is used unless `[geodetic]` overrides
/// it; outputs that carry WGS84 positions (GPS_INPUT, NMEA, DroneCAN) need one.
pub fn configured_sinks(config: &Config, map_origin: Option<GeodeticOrigin>) -> Result<Vec<Box<dyn FixSink>>, String> {
    let origin = config.origin_or(map_origin);
    let converter = || FixConverter::new(origin);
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
        let converter = converter()?;
        let encoder = MavlinkEncoder::new(MavlinkConfig {
            system_id: *system_id,
            component_id: *component_id,
            axes: converter.axes(),
            ..MavlinkConfig::default()
        });
        sinks.push(Box::new(MavlinkSink {
            port: open_serial(device, *baud).map_err(|e| format!("outputs.mavlink: {e}"))?,
            encoder,
            converter,
            messages: messages.clone(),
            rate: RateLimiter::from_hz(*rate_hz),
            last_heartbeat: None,
        }));
    }
    if let Some(NmeaSection { device, baud, rate_hz }) = &outputs.nmea {
        needs_origin("outputs.nmea")?;
        let converter = converter()?;
        let encoder = NmeaEncoder::new(NmeaConfig { axes: converter.axes(), ..NmeaConfig::default() });
        sinks.push(Box::new(NmeaSink {
            port: open_serial(device, *baud).map_err(|e| format!("outputs.nmea: {e}"))?,
            encoder,
            converter,
            rate: RateLimiter::from_hz(*rate_hz),
        }));
    }
    if let Some(can) = &outputs.can {
        needs_origin("outputs.can")?;
        sinks.push(can_sink(can, origin)?);
    }
    if let Some(udp) = &outputs.udp {
        let sender = UdpJsonSender::new(("0.0.0.0", 0), udp.address).map_err(|e| format!("outputs.udp: {e}"))?;
        sinks.push(Box::new(UdpSink { sender, converter: converter()?, rate: RateLimiter::from_hz(udp.rate_hz) }));
    }
    Ok(sinks)
}

/// DroneCAN Fix2 (and a 1 Hz NodeStatus) over any CAN transport.
struct CanSink<T: CanTransport> {
    transport: T,
    encoder: DroneCanEncoder,
    converter: FixConverter,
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
        let out = self.converter.convert(fix);
        if self.rate.allow(out.time_unix_us, out.valid) {
            self.encoder.send_fix2(&out, &mut self.transport)?;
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
    let converter = FixConverter::new(origin)?;
    let encoder = DroneCanEncoder::new(DroneCanConfig {
        node_id: can.node_id,
        priority: can.priority,
        axes: converter.axes(),
        ..Default::default()
    })
    .map_err(|e| format!("outputs.can: {e}"))?;
    Ok(Box::new(CanSink {
        transport,
        encoder,
        converter,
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
