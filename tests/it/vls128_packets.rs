//! VLS-128 (Alpha Prime) packets built here byte by byte, decoded and compared with points
//! computed from the user manual's formulas, not with the project's encoder (issue 11 item 10).
//!
//! The format, as checked against the manual and two peer decoders, ros-drivers/velodyne
//! `velodyne_pointcloud/src/lib/rawdata.cc` (`RawData::unpack_vls128`) and tier4/nebula
//! `nebula_decoders/src/nebula_decoders_velodyne/decoders/vls128_decoder.cpp`:
//! - distance unit 4 mm, whatever the calibration file says (both peers hard-code 0.004; the
//!   `VLS128.yaml` both ship says `distance_resolution: 0.007`);
//! - blocks carry banks 0xEEFF, 0xDDFF, 0xCCFF, 0xBBFF (lasers 0..32, 32..64, 64..96, 96..128);
//!   four blocks make one firing sequence and share its azimuth (ros-drivers/velodyne issue 569);
//!   three sequences per single-return packet;
//! - firing groups of 8 lasers every 2.665 us, a maintenance slot after group 8 (group =
//!   laser / 8 + laser / 64), sequences of 53.3 us, the timestamp 8.7 us after the first firing;
//!   a laser's azimuth is its sequence's plus the rotation over its group's delay;
//! - dual return: one sequence in blocks 0..8, two blocks per bank; blocks 8..12 are padding.
//! - x = d cos(w) cos(a - r), y = -d cos(w) sin(a - r), z = d sin(w) (ROS frame), w the
//!   laser's elevation, r its azimuth correction.

use crate::common;

use bevplace_edge::sensor::calibration::{Calibration, LaserCorrection};
use bevplace_edge::sensor::decode::{Decoder, DecoderConfig, DualSelection, PacketPoints, ReturnKind};
use bevplace_edge::sensor::model::SensorModel;
use bevplace_edge::sensor::packet::DataPacket;

const BANK_IDS: [[u8; 2]; 4] = [[0xFF, 0xEE], [0xFF, 0xDD], [0xFF, 0xCC], [0xFF, 0xBB]];

/// Elevation (degrees) and azimuth correction (degrees) of laser `l` in the test calibration.
fn angles(l: usize) -> (f64, f64) {
    (-25.0 + 0.3 * l as f64, 0.1 * (l % 8) as f64 - 0.35)
}

/// A calibration with [`angles`] and the shipped files' wrong distance unit, 7 mm.
fn calibration() -> Calibration {
    let lasers = (0..128)
        .map(|l| {
            let (w, r) = angles(l);
            LaserCorrection::from_angles(l, (w as f32).to_radians(), (r as f32).to_radians())
        })
        .collect();
    Calibration::new(lasers, 0.007).unwrap()
}

fn raw_distance(l: usize, echo: usize) -> u16 {
    (1000 + 37 * l + 500 * echo) as u16
}

fn put_return(p: &mut [u8], block: usize, channel: usize, raw: u16, intensity: u8) {
    let o = block * 100 + 4 + 3 * channel;
    p[o..o + 2].copy_from_slice(&raw.to_le_bytes());
    p[o + 2] = intensity;
}

fn put_block_header(p: &mut [u8], block: usize, bank: usize, azimuth: u16) {
    p[block * 100..block * 100 + 2].copy_from_slice(&BANK_IDS[bank]);
    p[block * 100 + 2..block * 100 + 4].copy_from_slice(&azimuth.to_le_bytes());
}

fn put_factory(p: &mut [u8], timestamp: u32, mode: u8) {
    p[1200..1204].copy_from_slice(&timestamp.to_le_bytes());
    p[1204] = mode;
    p[1205] = 0xA1;
}

/// The manual's point for laser `l` at encoder azimuth `az_cdeg`, raw distance `raw`.
fn expected(l: usize, az_cdeg: f64, raw: u16) -> [f64; 4] {
    let d = raw as f64 * 0.004;
    let (w, r) = angles(l);
    let (w, a) = (w.to_radians(), (az_cdeg / 100.0 - r).to_radians());
    [d * w.cos() * a.cos(), -d * w.cos() * a.sin(), d * w.sin(), d]
}

fn group(l: usize) -> f64 {
    (l / 8 + l / 64) as f64
}

fn decoder(selection: DualSelection) -> Decoder {
    let config = DecoderConfig { dual_selection: selection, ..DecoderConfig::default() };
    Decoder::new(SensorModel::Vls128, calibration(), config).unwrap()
}

fn assert_close(what: &str, got: [f32; 4], want: [f64; 4]) {
    for k in 0..4 {
        assert!((got[k] as f64 - want[k]).abs() < 2e-4, "{what}: got {got:?}, want {want:?}");
    }
}

/// Single return: three sequences of four banks; every point's position, distance and time.
#[test]
fn single_return_packet_follows_the_manual() {
    let seq_az = [1000u16, 1019, 1038]; // 19 cdeg per 53.3 us: about 590 rpm
    let mut p = vec![0u8; 1206];
    for b in 0..12 {
        put_block_header(&mut p, b, b % 4, seq_az[b / 4]);
        for c in 0..32 {
            let l = 32 * (b % 4) + c;
            put_return(&mut p, b, c, raw_distance(l, 0), l as u8);
        }
    }
    put_factory(&mut p, 1_234_567, 0x37);

    let mut out = PacketPoints::new();
    let summary = decoder(DualSelection::Strongest).decode_payload(&p, &mut out).unwrap();
    assert_eq!((summary.points, out.len()), (384, 384));
    for (k, pt) in out.iter().enumerate() {
        let (b, c) = (k / 32, k % 32);
        let (s, l) = (b / 4, 32 * (b % 4) + c);
        // The last sequence turns as fast as the one before it.
        let step = if s < 2 { seq_az[s + 1] - seq_az[s] } else { seq_az[2] - seq_az[1] } as f64;
        let delay = 2.665 * group(l);
        let az = seq_az[s] as f64 + step * delay / 53.3;
        let what = format!("block {b} channel {c} (laser {l})");
        assert_eq!(pt.laser as usize, l, "{what}");
        assert_close(&what, [pt.x, pt.y, pt.z, pt.distance], expected(l, az, raw_distance(l, 0)));
        let t = 53.3 * s as f64 + delay - 8.7;
        assert!((pt.time_offset_us as f64 - t).abs() < 1e-3, "{what}: time {} want {t}", pt.time_offset_us);
        assert!((pt.azimuth_deg as f64 - az / 100.0).abs() < 1e-4, "{what}");
    }
}

/// Dual return: blocks 0..8 hold one sequence as (last, strongest) pairs per bank; blocks 8..12
/// are zero padding, which must not make the packet invalid. The rotation rate comes from
/// across packets.
#[test]
fn dual_return_packet_follows_the_manual() {
    let az0 = 20_000u16;
    let mut p = vec![0u8; 1206];
    for b in 0..8 {
        put_block_header(&mut p, b, b / 2, az0);
        for c in 0..32 {
            let l = 32 * (b / 2) + c;
            // Even blocks: last return (farther); odd: strongest.
            let echo = if b % 2 == 0 { 1 } else { 0 };
            // Laser 5's strongest echo is its last one (same distance in both blocks).
            let echo = if l == 5 { 1 } else { echo };
            put_return(&mut p, b, c, raw_distance(l, echo), 10);
        }
    }
    put_factory(&mut p, 42, 0x39);
    assert_eq!(DataPacket::new_checked(&p).unwrap().blocks_in_use(), 8);

    let rate = 0.356f32; // cdeg per us, as measured between packets
    let packet = DataPacket::new_checked(&p).unwrap();
    let mut out = PacketPoints::new();
    decoder(DualSelection::Strongest).decode_at_rate(&packet, &mut out, rate).unwrap();
    assert_eq!(out.len(), 128);
    for (k, pt) in out.iter().enumerate() {
        let l = k;
        let delay = 2.665 * group(l);
        let az = az0 as f64 + rate as f64 * delay;
        let raw = raw_distance(l, if l == 5 { 1 } else { 0 });
        assert_eq!((pt.laser as usize, pt.return_kind), (l, ReturnKind::Strongest));
        assert_close(&format!("laser {l}"), [pt.x, pt.y, pt.z, pt.distance], expected(l, az, raw));
        assert!((pt.time_offset_us as f64 - (delay - 8.7)).abs() < 1e-3, "laser {l}");
    }

    // Both echoes: 256, less laser 5's strongest, which repeats its last.
    decoder(DualSelection::Both).decode_at_rate(&packet, &mut out, rate).unwrap();
    assert_eq!(out.len(), 255);
    assert_eq!(out.iter().filter(|p| p.return_kind == ReturnKind::Last).count(), 128);
}

/// The calibration files shipped by the peers say 7 mm; the decoder keeps 4 mm.
#[test]
fn shipped_calibration_keeps_the_4_mm_unit() {
    let Some(path) = common::shared_path(
        "shipped_calibration_keeps_the_4_mm_unit",
        "datasets/velodyne/calib/ros-velodyne/VLS128.yaml",
    ) else {
        return;
    };
    let cal = Calibration::from_file(&path).unwrap();
    assert!((cal.distance_resolution_m() - 0.007).abs() < 1e-6);
    let dec = Decoder::new(SensorModel::Vls128, cal, DecoderConfig::default()).unwrap();
    let mut p = vec![0u8; 1206];
    for b in 0..12 {
        put_block_header(&mut p, b, b % 4, 500 + 19 * (b / 4) as u16);
        for c in 0..32 {
            put_return(&mut p, b, c, 2500, 1);
        }
    }
    put_factory(&mut p, 7, 0x37);
    let mut out = PacketPoints::new();
    dec.decode_payload(&p, &mut out).unwrap();
    assert_eq!(out.len(), 384);
    assert!(out.iter().all(|pt| (pt.distance - 10.0).abs() < 1e-4), "{}", out[0].distance);
}
