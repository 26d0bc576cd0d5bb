//! `bench --capture`: per-stage time of the whole scan path over a replayed capture, one stage after
//! the other on this thread (no queues): the localizer's [`crate::localizer::Localizer::step`] with the sensor, BEV,
//! tracking, map and model of a run configuration.
//!
//! Stages per scan: decode (the scan's packets decoded by a standalone decoder), assemble (the
//! assembler's push of those packets minus that decode time: order checks, cut, point copy), BEV
//! (point cloud fill and projection), track (the tracker, when `[track] enabled`), inference, match (distances to every map entry, top-1),
//! estimate (references, trilateration), register (the top-k entries) and encode (MAVLink GPS_INPUT + ODOMETRY + VISION_POSITION_ESTIMATE,
//! NMEA GGA + RMC + GST, DroneCAN Fix2). The capture is read into memory first.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::config::Config;
use crate::fix::{LiveFix, ResetCounter};
use crate::localizer::{assembler, Scan, ScanData, Setup, StageTimes as PathTimes};
use crate::output::dronecan::{fix2_payload, DroneCanConfig};
use crate::output::geodetic::MapFrame;
use crate::output::mavlink::{MavlinkConfig, MavlinkEncoder};
use crate::output::nmea::{NmeaConfig, NmeaEncoder};
use crate::scan::{fill_from_sensor, PointCloud};
use crate::sensor::{Capture, PacketPoints, PayloadSource};

use super::ModelArgs;

/// Stage names, in pipeline order.
pub(crate) const STAGES: [&str; 9] =
    ["decode", "assemble", "bev", "track", "inference", "match", "estimate", "register", "encode"];

/// Per-scan stage times (ms), one row per scan.
pub(crate) struct StageTimes {
    /// Rows of `STAGES.len()` values.
    pub(crate) rows: Vec<[f64; 9]>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn read_payloads(path: &Path, port: u16) -> anyhow::Result<Vec<Vec<u8>>> {
    let mut capture = Capture::open(path, port)?;
    let mut payloads = Vec::new();
    while let Some(received) = capture.next_payload()? {
        payloads.push(received.payload.to_vec());
    }
    Ok(payloads)
}

/// Replay `capture` `passes` times through the scan path of the configuration at `config_path`
/// (with the model of `model_args`).
pub(crate) fn measure(
    model_args: &ModelArgs,
    config_path: &Path,
    capture: &Path,
    passes: usize,
) -> anyhow::Result<StageTimes> {
    let mut config = Config::load(config_path, &[])?;
    config.model.path = model_args.model.clone();
    if let Some(threads) = model_args.threads {
        config.model.threads = threads;
    }
    let setup = Setup::load(&config)?;
    crate::memory::steady();
    let mut localizer = setup.localizer()?;
    let mut cloud = PointCloud::with_capacity(setup.sections().scans.max_points);
    let origin = setup.map().and_then(|m| m.header().origin);
    let frame = MapFrame::new(config.origin_or(origin))?;
    let mut resets = ResetCounter::default();
    let mut mavlink = MavlinkEncoder::new(MavlinkConfig { frame, ..MavlinkConfig::default() });
    let nmea = NmeaEncoder::new(NmeaConfig { frame, ..NmeaConfig::default() });
    let dronecan = DroneCanConfig { frame, ..DroneCanConfig::default() };

    let port = match &config.source {
        crate::config::SourceConfig::Pcap { port, .. } => *port,
        _ => crate::sensor::DATA_PORT,
    };
    let payloads = read_payloads(capture, port)?;
    let mut asm = assembler(&config.sensor)?;
    // Known once the stream names its model, where the configuration does not.
    let mut decoder = asm.decoder().cloned();
    let mut packet_points = PacketPoints::new();
    let mut rows = Vec::new();
    let mut times = PathTimes::default();
    let (mut decode_ms, mut push_ms) = (0.0, 0.0);
    let (mut index, mut clock_us, mut prev_us): (u64, i64, Option<i64>) = (0, 0, None);
    for _ in 0..passes {
        for payload in &payloads {
            if decoder.is_none() {
                decoder = asm.decoder().cloned();
            }
            if let Some(decoder) = &decoder {
                let t = Instant::now();
                let _ = decoder.decode_payload(payload, &mut packet_points);
                decode_ms += ms(t.elapsed());
            }
            let t = Instant::now();
            let scan = asm.push(payload);
            push_ms += ms(t.elapsed());
            let Some(scan) = scan else { continue };
            let first_us = scan.first_timestamp_us;
            let t = Instant::now();
            fill_from_sensor(scan.points, &mut cloud);
            let fill_ms = ms(t.elapsed());
            // The scans' clock: first-packet stamps (microseconds past the hour) unwrapped; the next
            // pass starts after a gap, so the tracker starts a new track there.
            let stamp = i64::from(first_us);
            clock_us += prev_us.map_or(0, |p| (stamp - p).rem_euclid(3_600_000_000));
            prev_us = Some(stamp);
            let data = ScanData::Points(cloud.points());
            let scan = Scan { index, time_s: clock_us as f64 * 1e-6, data, descriptor: None };
            index += 1;
            let step = localizer.step(&scan, &mut times);
            let mut out = LiveFix::new(None, 0, step.fix, None);
            let t = Instant::now();
            out.reset_counter = resets.update(&out.fix);
            let mut bytes = mavlink.gps_input(&out).len();
            bytes += mavlink.odometry(&out).map_or(0, <[u8]>::len);
            bytes += mavlink.vision_position_estimate(&out).map_or(0, <[u8]>::len);
            bytes += [nmea.gga(&out), nmea.rmc(&out), nmea.gst(&out)].iter().map(|s| s.len()).sum::<usize>();
            bytes += fix2_payload(&out, &dronecan).len();
            let encode_ms = ms(t.elapsed());
            std::hint::black_box(bytes);
            let assemble_ms = (push_ms - decode_ms).max(0.0);
            rows.push([
                decode_ms,
                assemble_ms,
                fill_ms + ms(times.bev),
                ms(times.track),
                ms(times.inference),
                ms(times.locate.retrieve),
                ms(times.locate.estimate),
                ms(times.locate.register),
                encode_ms,
            ]);
            (decode_ms, push_ms) = (0.0, 0.0);
        }
    }
    anyhow::ensure!(!rows.is_empty(), "{}: no complete revolution", capture.display());
    Ok(StageTimes { rows })
}
