//! `bench --capture`: per-stage time of the whole scan path over a replayed capture, one stage after
//! the other on this thread (no queues), with the sensor, BEV, map and model of a run configuration.
//!
//! Stages per scan: decode (the scan's packets decoded by a standalone decoder), assemble (the
//! assembler's push of those packets minus that decode time: order checks, cut, point copy), BEV
//! (point cloud fill and projection), inference, match (distances to every map entry, top-1),
//! estimate (references, trilateration), register (the top-k entries) and encode (MAVLink GPS_INPUT + ODOMETRY + VISION_POSITION_ESTIMATE,
//! NMEA GGA + RMC + GST, DroneCAN Fix2). The capture is read into memory first.

use std::path::Path;
use std::time::{Duration, Instant};

use bevplace_edge::config::Config;
use bevplace_edge::live::{FixConverter, LiveFix};
use bevplace_edge::output::dronecan::{fix2_payload, DroneCanConfig};
use bevplace_edge::output::mavlink::{MavlinkConfig, MavlinkEncoder};
use bevplace_edge::output::nmea::{NmeaConfig, NmeaEncoder};
use bevplace_edge::scan::{fill_from_sensor, PointCloud};
use bevplace_edge::scan_path::{ScanPathSetup, StageTimes as PathTimes};
use bevplace_edge::sensor::{Capture, PacketPoints, PayloadSource};

use super::ModelArgs;

/// Stage names, in pipeline order.
pub const STAGES: [&str; 8] = ["decode", "assemble", "bev", "inference", "match", "estimate", "register", "encode"];

/// Per-scan stage times (ms), one row per scan.
pub struct StageTimes {
    /// Rows of `STAGES.len()` values.
    pub rows: Vec<[f64; 8]>,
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
pub fn measure(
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
    let setup = ScanPathSetup::load(&config)?;
    let mut path = setup.scan_path()?;
    let mut cloud = PointCloud::with_capacity(setup.max_points());
    let mut converter = FixConverter::new(config.origin_or(setup.map().header().origin)).map_err(anyhow::Error::msg)?;
    let mut mavlink = MavlinkEncoder::new(MavlinkConfig { axes: converter.axes(), ..MavlinkConfig::default() });
    let nmea = NmeaEncoder::new(NmeaConfig { axes: converter.axes(), ..NmeaConfig::default() });
    let dronecan = DroneCanConfig { axes: converter.axes(), ..DroneCanConfig::default() };

    let port = match &config.source {
        bevplace_edge::config::SourceConfig::Pcap { port, .. } => *port,
        _ => bevplace_edge::sensor::DATA_PORT,
    };
    let payloads = read_payloads(capture, port)?;
    let mut asm = setup.assembler()?;
    // Known once the stream names its model, where the configuration does not.
    let mut decoder = asm.decoder().cloned();
    let mut packet_points = PacketPoints::new();
    let mut rows = Vec::new();
    let mut times = PathTimes::default();
    let (mut decode_ms, mut push_ms) = (0.0, 0.0);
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
            let t = Instant::now();
            fill_from_sensor(scan.points, &mut cloud);
            let fill_ms = ms(t.elapsed());
            let fix = path.step(&cloud, &mut times);
            let live = LiveFix { scan: None, time_unix_us: 0, fix, latency_ms: None, track: None };
            let t = Instant::now();
            let out = converter.convert(&live);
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
