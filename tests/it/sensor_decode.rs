//! Decoder tests on the real Velodyne captures in `../shared/datasets/velodyne`, and on packets the
//! simulator makes (corruptions and garbage; these need nothing outside the repository).
//!
//! The captures are reference material that is not part of the repository: when the folder is
//! absent each test that needs it prints `SKIP <test>: <reason>` and passes, so a fresh clone
//! still builds and tests green. Run with `--nocapture` to see the per-capture figures.

use crate::common;

use std::path::{Path, PathBuf};

use bevplace_edge::sensor::assemble::{AssemblerConfig, ScanAssembler, ScanStats};
use bevplace_edge::sensor::calibration::Calibration;
use bevplace_edge::sensor::decode::{
    AzimuthWindow, DecodeError, Decoder, DecoderConfig, DualSelection, PacketPoints, Point, ReturnKind,
};
use bevplace_edge::sensor::model::SensorModel;
use bevplace_edge::sensor::nmea_rmc::NmeaError;
use bevplace_edge::sensor::packet::{
    return_offset, Bank, DataPacket, PacketError, PositionPacket, PpsStatus, ProductId, ReturnMode, AZIMUTH_OFFSET,
    AZIMUTH_UNITS, BANK_ID_OFFSET, BLOCKS_PER_PACKET, BLOCK_LEN, DATA_PACKET_LEN, POSITION_PACKET_LEN,
    PRODUCT_ID_OFFSET, RETURNS_OFFSET, RETURNS_PER_PACKET, RETURN_LEN, RETURN_MODE_OFFSET, TIMESTAMP_OFFSET,
};
use bevplace_edge::sensor::pcap::{PcapReplay, RawReplay, DATA_PORT, POSITION_PORT};
use bevplace_edge::sim::{SimConfig, SimPacket, Simulation};

/// `../shared/datasets/velodyne`, or `None` after a SKIP line for `test`.
fn data_dir(test: &str) -> Option<PathBuf> {
    common::shared_path(test, "datasets/velodyne")
}

/// Data and position payloads of a capture, with a replay that must not fail.
fn read_capture(path: &Path) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let mut replay = PcapReplay::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (mut data, mut position) = (Vec::new(), Vec::new());
    while let Some(d) = replay.next_datagram() {
        let d = d.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        match d.dst_port {
            DATA_PORT => data.push(d.payload.to_vec()),
            POSITION_PORT => position.push(d.payload.to_vec()),
            other => panic!("{}: unexpected port {other}", path.display()),
        }
    }
    let st = replay.stats();
    assert_eq!(st.malformed + st.not_ipv4 + st.not_udp + st.fragments, 0, "{st:?}");
    (data, position)
}

fn decoder(model: SensorModel, calibration: Calibration, config: DecoderConfig) -> Decoder {
    Decoder::new(model, calibration, config).expect("decoder")
}

/// (file, model as checked, data packets, position packets), from the README table.
const CAPTURES: [(&str, SensorModel, usize, usize); 7] = [
    ("pcap/velodyne_example.pcap", SensorModel::Vlp16, 84, 0),
    ("pcap/velodyne_vlp16.pcap", SensorModel::Vlp16, 84, 16),
    ("pcap/velodyne_vlp32.pcap", SensorModel::Hdl32e, 91, 9),
    ("pcap/hdl32_example.pcap", SensorModel::Hdl32e, 876, 100),
    ("pcap/single.pcap", SensorModel::Vlp16, 1, 0),
    ("pcap/position.pcap", SensorModel::Vlp16, 0, 1),
    ("nebula_vlp32/vlp32.synthetic-headers.pcap", SensorModel::Vlp32c, 379, 0),
];

#[test]
fn captures_decode_with_expected_packet_counts() {
    let Some(dir) = data_dir("captures_decode_with_expected_packet_counts") else { return };
    for (file, model, n_data, n_pos) in CAPTURES {
        let (data, position) = read_capture(&dir.join(file));
        assert_eq!((data.len(), position.len()), (n_data, n_pos), "{file}");
        let dec = decoder(model, Calibration::builtin(model).unwrap(), DecoderConfig::default());
        let mut out = PacketPoints::new();
        let mut points = 0;
        for p in &data {
            let packet = DataPacket::new_checked(p).unwrap_or_else(|e| panic!("{file}: {e}"));
            assert_eq!(packet.return_mode(), ReturnMode::Strongest, "{file}");
            points += dec.decode(&packet, &mut out).unwrap_or_else(|e| panic!("{file}: {e}")).points;
        }
        for p in &position {
            PositionPacket::new_checked(p).unwrap_or_else(|e| panic!("{file}: {e}"));
        }
        println!("{file}: {} data, {} position packets, {points} points", data.len(), position.len());
    }
}

#[test]
fn position_packets() {
    let Some(dir) = data_dir("position_packets") else { return };
    let (_, position) = read_capture(&dir.join("pcap/position.pcap"));
    let pos = PositionPacket::new_checked(&position[0]).unwrap();
    assert_eq!(pos.pps_status(), PpsStatus::Locked);
    let rmc = pos.rmc().unwrap();
    assert_eq!((rmc.hour, rmc.minute, rmc.second), (21, 41, 6));
    assert_eq!((rmc.day, rmc.month, rmc.year), (23, 7, 2015));
    assert!(rmc.valid);
    // The sentence is the last one received: the packet's own timestamp is a little later.
    let skew = pos.timestamp_us() as i64 - rmc.micros_past_hour() as i64;
    println!("position.pcap: {rmc:?}, timestamp {} us, skew {skew} us", pos.timestamp_us());
    assert!((0..2_000_000).contains(&skew), "{skew}");

    let (_, position) = read_capture(&dir.join("pcap/velodyne_vlp16.pcap"));
    for p in &position {
        let pos = PositionPacket::new_checked(p).unwrap();
        assert_eq!(pos.rmc(), Err(NmeaError::Empty));
    }
    let (_, position) = read_capture(&dir.join("pcap/hdl32_example.pcap"));
    let valid = position.iter().filter(|p| PositionPacket::new_checked(p).unwrap().rmc().is_ok()).count();
    println!("hdl32_example.pcap: {valid} of {} position packets with a valid RMC", position.len());
    assert_eq!(valid, position.len());
}

#[test]
fn product_bytes_as_documented() {
    let Some(dir) = data_dir("product_bytes_as_documented") else { return };
    let first_product = |file: &str| {
        let (data, _) = read_capture(&dir.join(file));
        DataPacket::new_checked(&data[0]).unwrap().product_id()
    };
    assert_eq!(first_product("pcap/velodyne_example.pcap"), ProductId::Vlp16);
    // A VLP-16 that reports 0x21: the model must come from configuration.
    assert_eq!(first_product("pcap/velodyne_vlp16.pcap"), ProductId::Hdl32e);
    assert_eq!(first_product("pcap/hdl32_example.pcap"), ProductId::Hdl32e);
    assert_eq!(first_product("nebula_vlp32/vlp32.synthetic-headers.pcap"), ProductId::Vlp32c);
}

fn assemble(
    name: &str,
    model: SensorModel,
    calibration: Calibration,
    decoder_config: DecoderConfig,
    config: AssemblerConfig,
    payloads: &[Vec<u8>],
) -> (usize, Vec<usize>, bevplace_edge::sensor::assemble::ScanStats) {
    let mut asm = ScanAssembler::new(decoder(model, calibration, decoder_config), config);
    let mut sizes = Vec::new();
    for p in payloads {
        if let Some(scan) = asm.push(p) {
            sizes.push(scan.points.len());
        }
    }
    if let Some(scan) = asm.flush() {
        sizes.push(scan.points.len());
    }
    let st = *asm.stats();
    println!(
        "{name}: {} packets, {} revolutions, points per revolution {:?}, incomplete {}, \
         product mismatch {}, gaps {}",
        st.packets, st.scans, sizes, st.incomplete_scans, st.product_mismatch, st.gaps
    );
    assert_eq!(st.decoded, payloads.len() as u64, "{name}: {st:?}");
    assert_eq!(
        st.wrong_length + st.bad_packets + st.unknown_product + st.duplicates + st.reordered,
        0,
        "{name}: {st:?}"
    );
    (payloads.len(), sizes, st)
}

#[test]
fn revolutions_per_capture() {
    let Some(dir) = data_dir("revolutions_per_capture") else { return };
    for (file, model, _, _) in CAPTURES {
        let (data, _) = read_capture(&dir.join(file));
        if data.is_empty() {
            continue;
        }
        let (_, sizes, st) = assemble(
            file,
            model,
            Calibration::builtin(model).unwrap(),
            DecoderConfig::default(),
            AssemblerConfig::for_model(model),
            &data,
        );
        if file == "pcap/hdl32_example.pcap" {
            // 876 packets of 552.96 us at 10 Hz: 4.8 turns.
            assert!(sizes.len() >= 3, "{sizes:?}");
            assert_eq!(st.gaps, 0);
        }
        if file == "pcap/velodyne_vlp16.pcap" {
            assert_eq!(st.product_mismatch, 84);
        }
    }

    // Raw payload file: 1000 VLP-16 packets back to back.
    let mut raw = RawReplay::open(&dir.join("raw/vlp16_recording.bin")).unwrap();
    let mut data = Vec::new();
    while let Some(p) = raw.next_payload() {
        data.push(p.unwrap().to_vec());
    }
    assert_eq!((data.len(), raw.trailing_bytes()), (1000, 0));
    let model = SensorModel::Vlp16;
    let (_, sizes, _) = assemble(
        "raw/vlp16_recording.bin",
        model,
        Calibration::builtin(model).unwrap(),
        DecoderConfig::default(),
        AssemblerConfig::for_model(model),
        &data,
    );
    assert!(sizes.len() >= 10, "{sizes:?}");
}

fn read_pcd_xyz(path: &Path) -> Vec<[f32; 3]> {
    let bytes = std::fs::read(path).unwrap();
    let marker = b"DATA binary\n";
    let start = bytes.windows(marker.len()).position(|w| w == marker).expect("binary pcd") + marker.len();
    let header = std::str::from_utf8(&bytes[..start]).unwrap();
    assert!(header.contains("FIELDS x y z\n") && header.contains("TYPE F F F\n"));
    bytes[start..]
        .chunks_exact(12)
        .map(|c| {
            let f = |o: usize| f32::from_le_bytes([c[o], c[o + 1], c[o + 2], c[o + 3]]);
            [f(0), f(4), f(8)]
        })
        .collect()
}

/// Nebula's test settings: calib/nebula/VLP32.yaml, single strongest, scan phase 180,
/// range 0.4..50 m, cloud angles 270..90 on the block azimuth.
fn nebula_points(dir: &Path, interpolate: bool, packets: &[Vec<u8>]) -> Vec<Point> {
    let cal = Calibration::from_file(&dir.join("calib/nebula/VLP32.yaml")).unwrap();
    let config = DecoderConfig {
        min_range_m: 0.4,
        max_range_m: 50.0,
        dual_selection: DualSelection::Strongest,
        azimuth_window: Some(AzimuthWindow { start_cdeg: 27_000, end_cdeg: 9_000 }),
        interpolate_azimuth: interpolate,
    };
    let dec = decoder(SensorModel::Vlp32c, cal, config);
    let mut out = PacketPoints::new();
    let mut points = Vec::new();
    for p in packets {
        dec.decode_payload(p, &mut out).unwrap();
        points.extend_from_slice(&out);
    }
    points
}

#[test]
fn nebula_vlp32c_matches_reference_cloud() {
    let Some(dir) = data_dir("nebula_vlp32c_matches_reference_cloud") else { return };
    let nebula = dir.join("nebula_vlp32");
    let bytes = std::fs::read(nebula.join("vlp32.payloads.bin")).unwrap();
    let all: Vec<Vec<u8>> = bytes.chunks_exact(DATA_PACKET_LEN).map(<[u8]>::to_vec).collect();
    assert_eq!(all.len(), 379);
    // The first bag message: packets up to the first timestamp jump (the sensor's field of
    // view is set to 270..90 degrees, so it sends half turns 100 ms apart).
    let ts = |p: &Vec<u8>| DataPacket::new_checked(p).unwrap().timestamp_us();
    let first_len = all.windows(2).position(|w| ts(&w[1]).wrapping_sub(ts(&w[0])) > 10_000).unwrap() + 1;
    let message = &all[..first_len];
    let reference = read_pcd_xyz(&nebula.join("1713492677464078412.pcd"));

    for interpolate in [true, false] {
        let ours = nebula_points(&dir, interpolate, message);
        assert_eq!(ours.len(), reference.len(), "point count");
        let mut within_1cm = 0;
        let mut polar_match = 0;
        let mut worst = 0f32;
        for (p, r) in ours.iter().zip(&reference) {
            let d = ((p.x - r[0]).powi(2) + (p.y - r[1]).powi(2) + (p.z - r[2]).powi(2)).sqrt();
            worst = worst.max(d);
            if d < 0.01 {
                within_1cm += 1;
            }
            // Range in the plane and height do not depend on the azimuth.
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let rho_ref = (r[0] * r[0] + r[1] * r[1]).sqrt();
            if (rho - rho_ref).abs() < 1e-3 && (p.z - r[2]).abs() < 1e-3 {
                polar_match += 1;
            }
        }
        let n = ours.len() as f64;
        println!(
            "nebula VLP-32C, {} packets, {} points, azimuth {}: within 1 cm {:.2} %, \
             range and height within 1 mm {:.2} %, worst {:.3} m",
            message.len(),
            ours.len(),
            if interpolate { "interpolated (manual timing)" } else { "per block" },
            100.0 * within_1cm as f64 / n,
            100.0 * polar_match as f64 / n,
            worst
        );
        assert!(polar_match as f64 / n > 0.999);
        assert!(within_1cm as f64 / n > 0.5);
    }

    // Frame: nebula and ROS agree: azimuth 0 is +x (forward) and azimuth 90 is -y (right).
    let ours = nebula_points(&dir, true, message);
    for p in ours.iter().filter(|p| p.distance > 2.0) {
        let az = p.azimuth_deg;
        if !(2.0..=358.0).contains(&az) {
            assert!(p.x > 0.0, "{p:?}");
        }
        if (85.0..89.0).contains(&az) {
            assert!(p.y < 0.0, "{p:?}");
        }
        if (271.0..275.0).contains(&az) {
            assert!(p.y > 0.0, "{p:?}");
        }
    }

    // Half turns assemble when coverage is relaxed.
    let model = SensorModel::Vlp32c;
    let config = AssemblerConfig { cut_azimuth_deg: 180.0, min_coverage: 0.45, ..AssemblerConfig::for_model(model) };
    let cal = Calibration::from_file(&dir.join("calib/nebula/VLP32.yaml")).unwrap();
    let (_, sizes, _) = assemble("nebula_vlp32 (half turns)", model, cal, DecoderConfig::default(), config, &all);
    assert_eq!(sizes.len(), 5, "{sizes:?}");
}

#[test]
fn calibration_files_load() {
    let Some(dir) = data_dir("calibration_files_load") else { return };
    let cases: [(&str, Option<usize>); 36] = [
        ("calib/nebula/HDL32.yaml", Some(32)),
        ("calib/nebula/HDL64e_utexas.yaml", Some(64)),
        ("calib/nebula/VLP32.yaml", Some(32)),
        ("calib/nebula/HDL64e_s3.yaml", Some(64)),
        ("calib/nebula/VLP16.yaml", Some(16)),
        ("calib/nebula/HDL64e_s2.yaml", Some(64)),
        ("calib/nebula/VLS128.yaml", Some(128)),
        ("calib/nebula/VLP16_hires.yaml", Some(16)),
        ("calib/nebula/VLP32MR.yaml", Some(32)),
        ("calib/ros-velodyne/64e_utexas.yaml", Some(64)),
        ("calib/ros-velodyne/VLP16db.yaml", Some(16)),
        ("calib/ros-velodyne/angles-calibrated.yaml", Some(64)),
        ("calib/ros-velodyne/32db.yaml", Some(32)),
        ("calib/ros-velodyne/VLP16_hires_db.yaml", Some(16)),
        ("calib/ros-velodyne/64e_s3-xiesc.yaml", Some(64)),
        ("calib/ros-velodyne/64e_s2.1-sztaki.yaml", Some(64)),
        ("calib/ros-velodyne/VLS128.yaml", Some(128)),
        ("calib/ros-velodyne/angles.yaml", Some(64)),
        ("calib/ros-velodyne/issue_84_float_intensities.yaml", Some(64)),
        ("calib/ros-velodyne/VeloView-VLP-32C.yaml", Some(32)),
        ("calib/ros-velodyne/64e_s2.1-sztaki.xml", Some(64)),
        ("calib/ros-velodyne/32db.xml", Some(32)),
        ("calib/ros-velodyne/test_db_without_intensities.xml", Some(64)),
        ("calib/ros-velodyne/empty.xml", None),
        ("calib/hdl64e_db_mdamien.xml", Some(64)),
        ("calib/hdl64e_db_ajaayc.xml", Some(64)),
        // VeloView's file lists laser id 68 twice and 38 never: rejected by validation.
        ("calib/veloview/VLS-128.xml", None),
        ("calib/veloview/VLP-32c.xml", Some(32)),
        ("calib/veloview/VLP-16.xml", Some(16)),
        ("calib/veloview/HDL-32.xml", Some(32)),
        ("calib/veloview/HDL-64.xml", Some(64)),
        ("calib/veloview/HDL-128.xml", Some(128)),
        ("calib/veloview/Puck_Hi-Res.xml", Some(16)),
        ("calib/veloview/Puck_LITE.xml", Some(16)),
        ("calib/veloview/VLP-32a.xml", Some(32)),
        ("calib/veloview/VLP-32b.xml", Some(32)),
    ];
    for (file, lasers) in cases {
        let result = Calibration::from_file(&dir.join(file));
        match (lasers, result) {
            (Some(n), Ok(c)) => {
                assert_eq!(c.num_lasers(), n, "{file}");
                // Rings are a permutation of 0..n.
                let mut rings: Vec<u16> = (0..n).map(|i| c.ring(i).unwrap()).collect();
                rings.sort_unstable();
                assert!(rings.iter().enumerate().all(|(i, r)| *r as usize == i), "{file}");
            }
            (None, Err(e)) => println!("{file}: rejected as expected: {e}"),
            (Some(_), Err(e)) => panic!("{file}: {e}"),
            (None, Ok(_)) => panic!("{file}: should have been rejected"),
        }
    }
    // The same unit in both formats gives the same values.
    let yaml = Calibration::from_file(&dir.join("calib/ros-velodyne/64e_s2.1-sztaki.yaml")).unwrap();
    let xml = Calibration::from_file(&dir.join("calib/ros-velodyne/64e_s2.1-sztaki.xml")).unwrap();
    for (a, b) in yaml.lasers().iter().zip(xml.lasers()) {
        assert!((a.vert_correction - b.vert_correction).abs() < 1e-5);
        assert!((a.rot_correction - b.rot_correction).abs() < 1e-5);
        assert!((a.dist_correction - b.dist_correction).abs() < 1e-5);
        assert!((a.vert_offset_correction - b.vert_offset_correction).abs() < 1e-5);
    }
    // Built-in VLP-32C angles equal the nebula file's.
    let file = Calibration::from_file(&dir.join("calib/nebula/VLP32.yaml")).unwrap();
    let builtin = Calibration::builtin(SensorModel::Vlp32c).unwrap();
    for (a, b) in file.lasers().iter().zip(builtin.lasers()) {
        assert!((a.vert_correction - b.vert_correction).abs() < 1e-5);
        assert!((a.rot_correction - b.rot_correction).abs() < 1e-5);
    }
}

#[test]
fn truncated_real_payloads_and_a_cut_capture_are_errors() {
    let Some(dir) = data_dir("truncated_real_payloads_and_a_cut_capture_are_errors") else { return };
    let (data, position) = read_capture(&dir.join("pcap/hdl32_example.pcap"));
    let model = SensorModel::Hdl32e;
    let dec = decoder(model, Calibration::builtin(model).unwrap(), DecoderConfig::default());
    let mut out = PacketPoints::new();
    let good = &data[0];
    let mut longer = good.clone();
    longer.push(0);
    for payload in [&good[..0], &good[..1], &good[..99], &good[..100], &good[..1000], &good[..1205], &longer[..]] {
        let wrong = PacketError::WrongLength { got: payload.len(), expected: DATA_PACKET_LEN };
        assert_eq!(DataPacket::new_checked(payload).unwrap_err(), wrong);
        assert_eq!(dec.decode_payload(payload, &mut out), Err(DecodeError::Packet(wrong)));
    }
    let short = &position[0][..POSITION_PACKET_LEN - 1];
    assert_eq!(
        PositionPacket::new_checked(short).unwrap_err(),
        PacketError::WrongLength { got: POSITION_PACKET_LEN - 1, expected: POSITION_PACKET_LEN }
    );

    // A capture cut inside its last (here only) record: a torn tail, no error and no datagram.
    let bytes = std::fs::read(dir.join("pcap/single.pcap")).unwrap();
    let cut = &bytes[..bytes.len() - 7];
    let mut replay = PcapReplay::new(std::io::Cursor::new(cut.to_vec())).unwrap();
    assert!(replay.next_datagram().is_none());
    let torn = replay.stats().torn_tail.expect("a torn tail");
    assert_eq!((torn.record, torn.expected - torn.have), (1, 7));
}

/// A simulated HDL-32E packet with returns in every block and empty slots, a decoder that keeps
/// every return (no range limits that a 16-bit distance can reach) and the packet's points.
fn simulated_packet() -> (Decoder, SimPacket, Vec<Point>) {
    let model = SensorModel::Hdl32e;
    let sim = Simulation::new(&SimConfig::new(model, 42, "unused")).unwrap();
    let config = DecoderConfig { min_range_m: 0.0, max_range_m: 300.0, ..DecoderConfig::default() };
    let dec = decoder(model, Calibration::builtin(model).unwrap(), config);
    let packet = (300..400)
        .map(|n| sim.packet(n))
        .find(|p| {
            p.returns.len() < RETURNS_PER_PACKET
                && (0..BLOCKS_PER_PACKET).all(|b| p.returns.iter().any(|r| r.block as usize == b))
        })
        .expect("a packet with returns in every block and empty slots");
    let mut out = PacketPoints::new();
    dec.decode_payload(&packet.payload, &mut out).unwrap();
    assert_eq!(out.len(), packet.returns.len());
    (dec, packet, out.to_vec())
}

fn u16_at(bytes: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([bytes[o], bytes[o + 1]])
}

/// Every single-byte corruption of a simulated packet gives what the field it lands in means:
/// a bank id that is no bank and an azimuth of 36000 or more are their errors, an azimuth that
/// stays in range moves the block's points in azimuth only, a distance byte changes or adds that
/// return's point only (a zeroed distance removes it), an intensity byte changes that point's
/// intensity only, the timestamp changes no point, the product byte changes no point but what the
/// assembler counts, and the return mode byte gives its mode or its error.
#[test]
fn corrupted_bytes_give_what_their_field_means() {
    let (dec, packet, good) = simulated_packet();
    let payload = packet.payload;
    let res = dec.calibration().distance_resolution_m();
    let mut out = PacketPoints::new();
    for len in [0, 1, 99, 100, 1000, 1205, 1207] {
        let mut bytes = payload.to_vec();
        bytes.resize(len, 0);
        let wrong = PacketError::WrongLength { got: len, expected: DATA_PACKET_LEN };
        assert_eq!(dec.decode_payload(&bytes, &mut out), Err(DecodeError::Packet(wrong)));
    }
    // Index among the points of the return in (block, channel), or of where it would go.
    let slot =
        |b: usize, c: usize| packet.returns.iter().position(|r| (r.block as usize, r.channel as usize) == (b, c));
    let rank =
        |b: usize, c: usize| packet.returns.iter().filter(|r| (r.block as usize, r.channel as usize) < (b, c)).count();
    let block_points = |b: usize| -> Vec<usize> {
        packet.returns.iter().enumerate().filter(|(_, r)| r.block as usize == b).map(|(k, _)| k).collect()
    };
    let same_but_azimuth = |p: &Point, g: &Point| {
        (p.laser, p.ring, p.distance, p.intensity, p.time_offset_us, p.return_kind)
            == (g.laser, g.ring, g.distance, g.intensity, g.time_offset_us, g.return_kind)
    };
    let (mut bank_errors, mut azimuth_errors, mut moved, mut retimed_modes) = (0, 0, 0, 0);
    let (mut distances, mut appeared, mut vanished, mut intensities, mut unchanged) = (0, 0, 0, 0, 0);

    for i in 0..DATA_PACKET_LEN {
        let values: Vec<u8> = if i >= RETURN_MODE_OFFSET { (0..=255).collect() } else { vec![0x00, 0xFF, 0x5A] };
        for v in values {
            let mut bytes = payload;
            bytes[i] = v;
            let result = dec.decode_payload(&bytes, &mut out).map(|_| out.to_vec());
            if bytes == payload {
                assert_eq!(result, Ok(good.clone()), "byte {i} unchanged");
                unchanged += 1;
                continue;
            }
            let what = format!("byte {i} = {v:#04x}");
            if (TIMESTAMP_OFFSET..TIMESTAMP_OFFSET + 4).contains(&i) {
                assert_eq!(result, Ok(good.clone()), "{what}: the timestamp moves no point");
            } else if i == RETURN_MODE_OFFSET {
                match ReturnMode::from_byte(v) {
                    ReturnMode::Unknown(b) => assert_eq!(result, Err(DecodeError::UnknownReturnMode(b)), "{what}"),
                    ReturnMode::Last => {
                        let want: Vec<Point> =
                            good.iter().map(|p| Point { return_kind: ReturnKind::Last, ..*p }).collect();
                        assert_eq!(result, Ok(want), "{what}");
                        retimed_modes += 1;
                    }
                    ReturnMode::Dual => {
                        // Dual: even blocks are last returns (dropped by the default selection).
                        let points = result.unwrap();
                        let odd: Vec<usize> = (0..good.len()).filter(|&k| packet.returns[k].block % 2 == 1).collect();
                        assert_eq!(points.len(), odd.len(), "{what}");
                        for (p, &k) in points.iter().zip(&odd) {
                            assert_eq!(
                                (p.laser, p.distance, p.return_kind),
                                (good[k].laser, good[k].distance, ReturnKind::Strongest)
                            );
                        }
                        retimed_modes += 1;
                    }
                    ReturnMode::Strongest => unreachable!("0x37 is the byte already there"),
                }
            } else if i == PRODUCT_ID_OFFSET {
                assert_eq!(result, Ok(good.clone()), "{what}: the decoder does not read the product byte");
                let small =
                    AssemblerConfig { max_points: RETURNS_PER_PACKET, ..AssemblerConfig::for_model(dec.model()) };
                let mut asm = ScanAssembler::new(dec.clone(), small);
                asm.push(&bytes);
                let st = asm.stats();
                let want = match ProductId::from_byte(v) {
                    ProductId::Unknown(_) => (1, 0, 0),
                    id if SensorModel::from_product_id(id) == Some(dec.model()) => (0, 1, 0),
                    _ => (0, 1, 1),
                };
                assert_eq!((st.unknown_product, st.decoded, st.product_mismatch), want, "{what}");
            } else {
                let (b, o) = (i / BLOCK_LEN, i % BLOCK_LEN);
                if (BANK_ID_OFFSET..BANK_ID_OFFSET + 2).contains(&o) {
                    let id = u16_at(&bytes, b * BLOCK_LEN + BANK_ID_OFFSET);
                    assert_eq!(Bank::from_id(id), None, "{what}: the values tried make no other bank");
                    assert_eq!(result, Err(DecodeError::Packet(PacketError::BadBankId { block: b, id })), "{what}");
                    bank_errors += 1;
                } else if (AZIMUTH_OFFSET..AZIMUTH_OFFSET + 2).contains(&o) {
                    let azimuth = u16_at(&bytes, b * BLOCK_LEN + AZIMUTH_OFFSET);
                    if azimuth >= AZIMUTH_UNITS {
                        let want = PacketError::BadAzimuth { block: b, azimuth };
                        assert_eq!(result, Err(DecodeError::Packet(want)), "{what}");
                        azimuth_errors += 1;
                    } else {
                        let points = result.unwrap();
                        assert_eq!(points.len(), good.len(), "{what}");
                        assert!(points.iter().zip(&good).all(|(p, g)| same_but_azimuth(p, g)), "{what}");
                        let block = block_points(b);
                        assert!(block.iter().any(|&k| points[k].azimuth_deg != good[k].azimuth_deg), "{what}");
                        moved += 1;
                    }
                } else {
                    let (c, part) = ((o - RETURNS_OFFSET) / RETURN_LEN, (o - RETURNS_OFFSET) % RETURN_LEN);
                    let at = return_offset(b, c);
                    let distance = u16_at(&bytes, at);
                    let points = result.unwrap();
                    match (part, slot(b, c)) {
                        (2, None) => assert_eq!(points, good, "{what}: intensity of an empty slot"),
                        (2, Some(k)) => {
                            let mut want = good.clone();
                            want[k].intensity = v;
                            assert_eq!(points, want, "{what}");
                            intensities += 1;
                        }
                        (_, Some(k)) if distance == 0 => {
                            let mut want = good.clone();
                            want.remove(k);
                            assert_eq!(points, want, "{what}: the return is gone");
                            vanished += 1;
                        }
                        (_, None) => {
                            let k = rank(b, c);
                            let mut rest = points.clone();
                            let new = rest.remove(k);
                            assert_eq!(rest, good, "{what}: only the new point is added");
                            let correction = dec.calibration().laser(new.laser as usize).unwrap().dist_correction;
                            assert_eq!(new.distance, distance as f32 * res + correction, "{what}");
                            assert_eq!(new.intensity, bytes[at + 2], "{what}");
                            appeared += 1;
                        }
                        (_, Some(k)) => {
                            assert_eq!(points.len(), good.len(), "{what}");
                            for (j, (p, g)) in points.iter().zip(&good).enumerate() {
                                if j != k {
                                    assert_eq!(p, g, "{what}: point {j}");
                                }
                            }
                            let (p, g) = (&points[k], &good[k]);
                            let correction = dec.calibration().laser(p.laser as usize).unwrap().dist_correction;
                            assert_eq!(p.distance, distance as f32 * res + correction, "{what}");
                            assert_eq!(
                                (p.laser, p.ring, p.azimuth_deg, p.intensity, p.time_offset_us),
                                (g.laser, g.ring, g.azimuth_deg, g.intensity, g.time_offset_us),
                                "{what}"
                            );
                            assert_ne!((p.x, p.y, p.z), (g.x, g.y, g.z), "{what}");
                            distances += 1;
                        }
                    }
                }
            }
        }
    }
    // A single byte rarely zeroes a distance: zero both bytes of each return.
    for (k, r) in packet.returns.iter().enumerate() {
        let mut bytes = payload;
        let at = return_offset(r.block as usize, r.channel as usize);
        bytes[at..at + 2].fill(0);
        let mut want = good.clone();
        want.remove(k);
        assert_eq!(dec.decode_payload(&bytes, &mut out).map(|_| out.to_vec()), Ok(want), "return {k}: gone");
        vanished += 1;
    }
    println!(
        "single-byte corruptions of a simulated HDL-32E packet ({} points): bank errors {bank_errors}, \
         azimuth errors {azimuth_errors}, moved in azimuth {moved}, other return modes {retimed_modes}, \
         distances changed {distances}, points added {appeared}, removed {vanished}, intensities {intensities}, \
         unchanged {unchanged}",
        good.len()
    );
    for n in [bank_errors, azimuth_errors, moved, retimed_modes, distances, appeared, vanished, intensities] {
        assert!(n > 0, "every kind of corruption happens");
    }
}

/// Xorshift32: the pseudo-random bytes of the garbage tests.
fn next(seed: &mut u32) -> u32 {
    *seed ^= *seed << 13;
    *seed ^= *seed >> 17;
    *seed ^= *seed << 5;
    *seed
}

/// Pseudo-random corruptions (1 to 8 bytes at random places) of simulated packets: the first
/// block, in packet order, whose bank id is no bank or whose azimuth is 36000 or more gives that
/// error; else an unknown return mode byte gives its error; else the packet decodes, with each of
/// its 384 returns accounted for once.
#[test]
fn randomly_corrupted_simulated_packets_give_the_first_error_in_the_layout() {
    let model = SensorModel::Hdl32e;
    let sim = Simulation::new(&SimConfig::new(model, 5, "unused")).unwrap();
    let dec = decoder(model, Calibration::builtin(model).unwrap(), DecoderConfig::default());
    let mut out = PacketPoints::new();
    let mut seed = 0x9E37_79B9u32;
    let (mut banks, mut azimuths, mut modes, mut decoded) = (0, 0, 0, 0);
    for n in 0..3000u64 {
        let mut bytes = sim.packet(200 + n % 300).payload;
        for _ in 0..1 + next(&mut seed) % 8 {
            let at = next(&mut seed) as usize % DATA_PACKET_LEN;
            bytes[at] = next(&mut seed) as u8;
        }
        let first_bad_block = (0..BLOCKS_PER_PACKET).find_map(|b| {
            let id = u16_at(&bytes, b * BLOCK_LEN + BANK_ID_OFFSET);
            let azimuth = u16_at(&bytes, b * BLOCK_LEN + AZIMUTH_OFFSET);
            if Bank::from_id(id).is_none() {
                Some(PacketError::BadBankId { block: b, id })
            } else if azimuth >= AZIMUTH_UNITS {
                Some(PacketError::BadAzimuth { block: b, azimuth })
            } else {
                None
            }
        });
        let result = dec.decode_payload(&bytes, &mut out);
        match (first_bad_block, ReturnMode::from_byte(bytes[RETURN_MODE_OFFSET])) {
            (Some(e), _) => {
                assert_eq!(result, Err(DecodeError::Packet(e)), "corruption {n}");
                match e {
                    PacketError::BadBankId { .. } => banks += 1,
                    _ => azimuths += 1,
                }
            }
            (None, ReturnMode::Unknown(b)) => {
                assert_eq!(result, Err(DecodeError::UnknownReturnMode(b)), "corruption {n}");
                modes += 1;
            }
            (None, _) => {
                let s = result.unwrap_or_else(|e| panic!("corruption {n}: {e}"));
                let accounted =
                    s.points + s.zero_distance + s.out_of_range + s.outside_window + s.duplicate_echo + s.skipped;
                assert_eq!((accounted, out.len()), (RETURNS_PER_PACKET, s.points), "corruption {n}");
                decoded += 1;
            }
        }
    }
    println!(
        "3000 random corruptions: bad bank {banks}, bad azimuth {azimuths}, bad return mode {modes}, decoded {decoded}"
    );
    assert!(banks > 0 && azimuths > 0 && modes > 0 && decoded > 0);
}

/// Pseudo-random garbage between the packets of a simulated drive: every piece is counted (wrong
/// length, or a bad packet) and dropped, and the revolutions come out exactly as without it.
#[test]
fn garbage_between_simulated_packets_is_counted_and_dropped() {
    let model = SensorModel::Hdl32e;
    let sim = Simulation::new(&SimConfig::new(model, 9, "unused")).unwrap();
    let count = (2.5 * sim.lidar().revolution_us() / sim.lidar().packet_period_us()) as u64;
    let packets: Vec<SimPacket> = (0..count).map(|n| sim.packet(n)).collect();
    let run = |garbage: bool| -> (Vec<Vec<Point>>, ScanStats, u64, u64) {
        let dec = decoder(model, Calibration::builtin(model).unwrap(), DecoderConfig::default());
        let mut asm = ScanAssembler::new(dec, AssemblerConfig::for_model(model));
        let (mut scans, mut short, mut full) = (Vec::new(), 0, 0);
        let mut seed = 0x2545_F491u32;
        for p in &packets {
            for g in 0..if garbage { 4 } else { 0 } {
                let len = if g % 2 == 0 { DATA_PACKET_LEN } else { next(&mut seed) as usize % 2000 };
                let buf: Vec<u8> = (0..len).map(|_| next(&mut seed) as u8).collect();
                if len == DATA_PACKET_LEN {
                    full += 1;
                } else {
                    short += 1;
                }
                assert!(asm.push(&buf).is_none());
            }
            if let Some(scan) = asm.push(&p.payload) {
                scans.push(scan.points.to_vec());
            }
        }
        if let Some(scan) = asm.flush() {
            scans.push(scan.points.to_vec());
        }
        (scans, *asm.stats(), short, full)
    };
    let (clean, clean_stats, _, _) = run(false);
    let (dirty, stats, short, full) = run(true);
    println!("{count} simulated packets, {short} short and {full} full-length garbage payloads: {stats:?}");
    assert_eq!(clean.len(), 2, "{clean_stats:?}");
    assert_eq!(dirty, clean);
    let want = ScanStats {
        packets: clean_stats.packets + short + full,
        wrong_length: clean_stats.wrong_length + short,
        bad_packets: clean_stats.bad_packets + full,
        ..clean_stats
    };
    assert_eq!(stats, want);
}
