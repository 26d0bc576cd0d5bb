//! The simulator against the crate's own sensor code: simulated returns, laid out as packets and
//! decoded by [`Decoder`], come back within the format's resolution; the pcap written reads back
//! with [`PcapReplay`] and assembles into one scan per frame; the same seed gives the same bytes;
//! the drive revisits places. Run with `--nocapture` to see the figures.

use crate::common;

use std::path::PathBuf;

use bevplace_edge::sensor::assemble::{AssemblerConfig, ScanAssembler};
use bevplace_edge::sensor::calibration::Calibration;
use bevplace_edge::sensor::decode::{Decoder, DecoderConfig, PacketPoints};
use bevplace_edge::sensor::model::SensorModel;
use bevplace_edge::sensor::packet::{DataPacket, ProductId, ReturnMode};
use bevplace_edge::sensor::pcap::{PcapReplay, DATA_PORT};
use bevplace_edge::sim::pcap_out::{internet_checksum, HEADERS_LEN};
use bevplace_edge::sim::{output_paths, simulate, SimConfig, Simulation};

/// A fresh scratch folder in the system's temp directory.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bevplace-sim-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn angle_diff_deg(a: f64, b: f64) -> f64 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

#[test]
fn decoded_points_match_simulated_returns() {
    for model in [SensorModel::Vlp16, SensorModel::Vlp16HiRes, SensorModel::Vlp32c, SensorModel::Hdl32e] {
        let sim = Simulation::new(&SimConfig::new(model, 42, "unused")).unwrap();
        let cal = Calibration::builtin(model).unwrap();
        let res = model.distance_resolution_m() as f64;
        let config = DecoderConfig { min_range_m: 0.1, max_range_m: 300.0, ..DecoderConfig::default() };
        let decoder = Decoder::new(model, cal.clone(), config).unwrap();
        let mut out = PacketPoints::new();

        // One revolution, some way into the drive (frame 30: 3.0 s to 3.1 s).
        let rev_us = sim.lidar().revolution_us();
        let first = (30.0 * rev_us / sim.lidar().packet_period_us()).ceil() as u64;
        let last = (31.0 * rev_us / sim.lidar().packet_period_us()).ceil() as u64;
        let (mut points, mut slots) = (0usize, 0usize);
        let (mut max_dist, mut max_az, mut max_el, mut max_pos, mut max_t) = (0f64, 0f64, 0f64, 0f64, 0f64);
        for n in first..last {
            let p = sim.packet(n);
            let packet = DataPacket::new_checked(&p.payload).unwrap();
            assert_eq!(packet.return_mode(), ReturnMode::Strongest);
            assert_eq!(SensorModel::from_product_id(packet.product_id()), Some(model));
            let summary = decoder.decode(&packet, &mut out).unwrap();
            assert_eq!(summary.points, p.returns.len(), "{} packet {n}", model.name());
            assert_eq!(out.len(), p.returns.len());
            slots += 384;
            for (d, s) in out.iter().zip(&p.returns) {
                assert_eq!(d.laser, s.laser);
                assert_eq!(d.intensity, s.raw.intensity);
                max_dist = max_dist.max((d.distance as f64 - s.distance_m).abs());
                max_az = max_az.max(angle_diff_deg(d.azimuth_deg as f64, s.encoder_azimuth_deg).abs());
                let elevation = (d.z as f64 / d.distance as f64).asin();
                let want = cal.laser(s.laser as usize).unwrap().vert_correction as f64;
                max_el = max_el.max((elevation - want).abs().to_degrees());
                let e = [d.x as f64 - s.local[0], d.y as f64 - s.local[1], d.z as f64 - s.local[2]];
                max_pos = max_pos.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
                max_t = max_t.max((d.time_offset_us as f64 - s.time_us).abs());
            }
            points += p.returns.len();
        }
        println!(
            "{}: {points} points of {slots} slots in one revolution; max errors: distance {:.2} mm (quantum {:.0} mm), \
             azimuth {:.4} deg, elevation {:.5} deg, position {:.1} mm, time {:.4} us",
            model.name(),
            max_dist * 1e3,
            res * 1e3,
            max_az,
            max_el,
            max_pos * 1e3,
            max_t
        );
        assert!(points > slots / 3, "{} points of {slots}", model.name());
        // Half a distance unit, plus f32 rounding of the decoded distance.
        assert!(max_dist <= res / 2.0 + 2e-5, "{}: {max_dist}", model.name());
        // Block azimuths are 0.01 degree; the decoder interpolates firings from their differences.
        assert!(max_az <= 0.02, "{}: {max_az}", model.name());
        assert!(max_el < 1e-3, "{}: {max_el}", model.name());
        // Position: distance quantum plus azimuth error at up to 200 m.
        assert!(max_pos < res + 200.0 * 0.02f64.to_radians(), "{}: {max_pos}", model.name());
        assert!(max_t < 1e-2, "{}: {max_t}", model.name());
    }
}

/// VLS-128 and HDL-64E have no built-in angles: with the reference calibration files, when present.
/// The HDL-64E files carry two-point distance corrections, which the simulator does not model, so
/// only counts and distances are compared for them.
#[test]
fn vls128_and_hdl64e_with_reference_calibrations() {
    let test = "vls128_and_hdl64e_with_reference_calibrations";
    let Some(dir) = common::shared_path(test, "datasets/velodyne/calib/ros-velodyne") else { return };
    for (model, file) in [(SensorModel::Vls128, "VLS128.yaml"), (SensorModel::Hdl64eS3, "64e_s3-xiesc.yaml")] {
        let cal = Calibration::from_file(&dir.join(file)).unwrap();
        let res = model.distance_resolution_m() as f64;
        let mut config = SimConfig::new(model, 42, "unused");
        config.calibration = Some(cal.clone());
        let sim = Simulation::new(&config).unwrap();
        let decoder_config = DecoderConfig { min_range_m: 0.1, max_range_m: 500.0, ..DecoderConfig::default() };
        let decoder = Decoder::new(model, cal.clone(), decoder_config).unwrap();
        let mut out = PacketPoints::new();
        let (mut points, mut max_dist, mut max_pos) = (0, 0f64, 0f64);
        for n in 500..600 {
            let p = sim.packet(n);
            decoder.decode_payload(&p.payload, &mut out).unwrap();
            assert_eq!(out.len(), p.returns.len(), "{} packet {n}", model.name());
            for (d, s) in out.iter().zip(&p.returns) {
                assert_eq!(d.laser, s.laser);
                max_dist = max_dist.max((d.distance as f64 - s.distance_m).abs());
                let e = [d.x as f64 - s.local[0], d.y as f64 - s.local[1], d.z as f64 - s.local[2]];
                max_pos = max_pos.max((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
            }
            points += p.returns.len();
        }
        println!(
            "{} ({file}): {points} points in 100 packets; max errors: distance {:.2} mm (quantum {:.0} mm), \
             position {:.1} mm",
            model.name(),
            max_dist * 1e3,
            res * 1e3,
            max_pos * 1e3
        );
        assert!(points > 100 * 384 / 3);
        assert!(max_dist <= res / 2.0 + 5e-5, "{}: {max_dist}", model.name());
        if model == SensorModel::Vls128 {
            assert!(max_pos < res + 250.0 * 0.02f64.to_radians(), "{max_pos}");
        }
    }
}

#[test]
fn pcap_reads_back_assembles_and_is_deterministic() {
    let dir = scratch("pcap");
    let frames = 12;
    let mut config = SimConfig::new(SensorModel::Vlp16, 7, dir.join("a"));
    config.frames = Some(frames);
    // Half a second before an hour boundary: the packet timestamps (past the hour) wrap mid-capture.
    config.start_unix_us = (1_704_067_200 + 3_600) * 1_000_000 - 500_000;
    let summary = simulate(&config).unwrap();
    let (pcap, poses) = output_paths(&dir.join("a"));
    assert_eq!((summary.pcap_path.clone(), summary.poses_path.clone()), (pcap.clone(), poses.clone()));
    assert_eq!(summary.pcap_bytes, 24 + summary.packets * (16 + HEADERS_LEN as u64 + 1206));
    let per_frame = summary.pcap_bytes as f64 / frames as f64;
    println!(
        "VLP-16, {frames} frames: {} packets, {} points, {} bytes (100 frames: about {:.1} MB)",
        summary.packets,
        summary.points,
        summary.pcap_bytes,
        per_frame * 100.0 / 1e6
    );

    // Same seed: identical files. Another seed: a different town.
    config.out = dir.join("b");
    simulate(&config).unwrap();
    let (pcap_b, poses_b) = output_paths(&dir.join("b"));
    let bytes = std::fs::read(&pcap).unwrap();
    assert_eq!(bytes, std::fs::read(&pcap_b).unwrap());
    assert_eq!(std::fs::read(&poses).unwrap(), std::fs::read(&poses_b).unwrap());
    config.out = dir.join("c");
    config.seed = 8;
    simulate(&config).unwrap();
    assert_ne!(bytes, std::fs::read(output_paths(&dir.join("c")).0).unwrap());

    // Every record's IPv4 header checksum is valid (classic pcap: 24-byte header, 16 per record).
    let mut o = 24;
    let mut records = 0;
    while o < bytes.len() {
        let incl = u32::from_le_bytes(bytes[o + 8..o + 12].try_into().unwrap()) as usize;
        assert_eq!(internet_checksum(&bytes[o + 16 + 14..o + 16 + 34]), 0, "record {records}");
        o += 16 + incl;
        records += 1;
    }
    assert_eq!((o, records), (bytes.len(), summary.packets));

    // The crate's replay and assembler: one scan per frame, no faults counted.
    let model = SensorModel::Vlp16;
    let decoder = Decoder::new(model, Calibration::builtin(model).unwrap(), DecoderConfig::default()).unwrap();
    let mut assembler = ScanAssembler::new(decoder, AssemblerConfig::for_model(model));
    let mut replay = PcapReplay::open(&pcap).unwrap();
    let (mut n, mut scans, mut scan_points) = (0u64, 0usize, Vec::new());
    let mut last_ts = None;
    while let Some(d) = replay.next_datagram() {
        let d = d.unwrap();
        assert_eq!((d.src_port, d.dst_port), (DATA_PORT, DATA_PORT));
        assert_eq!(d.payload.len(), 1206);
        let packet = DataPacket::new_checked(d.payload).unwrap();
        assert_eq!(packet.product_id(), ProductId::Vlp16);
        if let Some(prev) = last_ts {
            assert!(d.timestamp > prev);
        }
        last_ts = Some(d.timestamp);
        if let Some(scan) = assembler.push(d.payload) {
            scans += 1;
            scan_points.push(scan.points.len());
        }
        n += 1;
    }
    if assembler.flush().is_some() {
        scans += 1;
    }
    let st = replay.stats();
    assert_eq!((st.datagrams, st.malformed, st.not_udp, st.unsupported), (summary.packets, 0, 0, 0));
    assert_eq!(n, summary.packets);
    let a = assembler.stats();
    assert_eq!(
        (a.bad_packets, a.duplicates, a.reordered, a.gaps, a.unknown_product, a.product_mismatch),
        (0, 0, 0, 0, 0, 0)
    );
    println!("VLP-16 scans: {scans}, points per scan {scan_points:?}");
    assert_eq!(scans, frames);

    // Poses: one KITTI line per frame, the first the identity.
    let text = std::fs::read_to_string(&poses).unwrap();
    let rows: Vec<Vec<f64>> = text.lines().map(|l| l.split(' ').map(|v| v.parse::<f64>().unwrap()).collect()).collect();
    assert_eq!(rows.len(), frames);
    assert!(rows.iter().all(|r| r.len() == 12));
    assert_eq!(rows[0], [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    // 8 m/s at 10 Hz: 0.8 m per frame along x.
    assert!((rows[5][3] - 4.0).abs() < 1e-3 && rows[5][7].abs() < 1e-3, "{:?}", rows[5]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_drive_revisits_places() {
    let sim = Simulation::new(&SimConfig::new(SensorModel::Vlp16, 3, "unused")).unwrap();
    let poses = sim.frame_poses();
    let min_gap = 300; // frames (30 s): a revisit, not the previous frames
    let (mut same, mut opposite, mut offset) = (0, 0, 0);
    for k in min_gap..poses.len() {
        let p = &poses[k];
        let nearest = poses[..k - min_gap]
            .iter()
            .map(|q| (((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt(), q))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((d, q)) = nearest else { continue };
        let dyaw = angle_diff_deg(p.yaw.to_degrees(), q.yaw.to_degrees()).abs();
        if d < 2.0 && dyaw < 30.0 {
            same += 1;
        } else if d < 2.0 && dyaw > 150.0 {
            opposite += 1;
        } else if (2.5..3.5).contains(&d) {
            offset += 1;
        }
    }
    println!(
        "{} frames; revisits within 2 m: {same} same direction, {opposite} opposite; {offset} at a 3 m offset",
        poses.len()
    );
    assert!(same > 100 && opposite > 100 && offset > 100, "{same} {opposite} {offset}");
}
