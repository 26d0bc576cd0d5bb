//! The sensor model against the stream (issue 11 items 4 and 12) and revolutions cut inside an
//! azimuth gap (item 11), on packets built here byte by byte: a 16/32-laser stream at 600 rpm
//! whose packet spacing and product byte are chosen per test. The captures in
//! `../shared/datasets/velodyne`, when present, are checked too (else `SKIP`).

use crate::common;

use bevplace_edge::config::SensorConfig;
use bevplace_edge::localizer::assembler;
use bevplace_edge::sensor::packet::{BLOCKS_PER_PACKET, BLOCK_LEN, DATA_PACKET_LEN, RETURNS_PER_BLOCK};
use bevplace_edge::sensor::pcap::{PcapReplay, DATA_PORT};
use bevplace_edge::sensor::IDENTIFY_WINDOW;
use bevplace_edge::sensor::{ScanAssembler, SensorModel, StreamRefusal};

/// 600 rpm in 0.01 degree per microsecond.
const RATE_CDEG_PER_US: f64 = 0.36;

/// A data payload: every block 0xEEFF, block `b` at `az0 + b * block_us * rate`, every return 10 m
/// (5000 units of 2 mm), timestamp `ts`, strongest return, product byte `product`.
fn payload(ts: u32, az0_cdeg: f64, block_us: f64, product: u8) -> Vec<u8> {
    let mut p = vec![0u8; DATA_PACKET_LEN];
    for b in 0..BLOCKS_PER_PACKET {
        let o = b * BLOCK_LEN;
        p[o..o + 2].copy_from_slice(&[0xFF, 0xEE]);
        let az = (az0_cdeg + b as f64 * block_us * RATE_CDEG_PER_US).rem_euclid(36_000.0) as u16;
        p[o + 2..o + 4].copy_from_slice(&az.to_le_bytes());
        for c in 0..RETURNS_PER_BLOCK {
            p[o + 4 + 3 * c..o + 6 + 3 * c].copy_from_slice(&5000u16.to_le_bytes());
            p[o + 6 + 3 * c] = 40;
        }
    }
    p[1200..1204].copy_from_slice(&ts.to_le_bytes());
    p[1204] = 0x37;
    p[1205] = product;
    p
}

/// `n` packets of a sensor sending one every `period_us` (12 blocks of `period_us / 12`),
/// keeping only those whose first azimuth `keep` accepts (a limited field of view).
fn stream(n: usize, period_us: f64, product: u8, keep: impl Fn(f64) -> bool) -> Vec<Vec<u8>> {
    (0..n)
        .filter_map(|i| {
            let t = i as f64 * period_us;
            let az0 = (9_000.0 + t * RATE_CDEG_PER_US).rem_euclid(36_000.0);
            keep(az0 / 100.0).then(|| payload(1_000_000 + t.round() as u32, az0, period_us / 12.0, product))
        })
        .collect()
}

const HDL32E_US: f64 = 552.96;
const VLP16_US: f64 = 1327.104;

struct Outcome {
    scans: usize,
    model: Option<SensorModel>,
    refusal: Option<StreamRefusal>,
    decoded: u64,
}

fn run(mut asm: ScanAssembler, payloads: &[Vec<u8>]) -> Outcome {
    let mut scans = 0;
    for p in payloads {
        scans += usize::from(asm.push(p).is_some());
    }
    scans += usize::from(asm.flush().is_some());
    Outcome { scans, model: asm.model(), refusal: asm.refusal().cloned(), decoded: asm.stats().decoded }
}

fn configured(model: Option<SensorModel>, refuse: bool) -> ScanAssembler {
    assembler(&SensorConfig { refuse_model_mismatch: refuse, ..SensorConfig::new(model) }).unwrap()
}

/// Item 4: HDL-32E data (553 us spacing, product byte 0x21) given to a VLP-16 decoder is refused
/// after the identification window (no revolution, nothing decoded after it); with refusal off it is
/// decoded and the mismatch is reported. At the parent commit the stream decoded into revolutions.
#[test]
fn another_sensors_stream_is_refused() {
    let hdl = stream(2_000, HDL32E_US, 0x21, |_| true);
    let out = run(configured(Some(SensorModel::Vlp16), true), &hdl);
    assert_eq!(out.scans, 0);
    assert!(out.decoded <= u64::from(IDENTIFY_WINDOW), "decoded {} packets", out.decoded);
    let Some(StreamRefusal::Mismatch(m)) = out.refusal else { panic!("not refused: {:?}", out.refusal) };
    assert_eq!((m.configured, m.fits), (SensorModel::Vlp16, Some(SensorModel::Hdl32e)));
    let text = StreamRefusal::Mismatch(m).to_string();
    assert!(text.contains("553 us") && text.contains("VLP-16") && text.contains("HDL-32E"), "{text}");

    let mut asm = configured(Some(SensorModel::Vlp16), false);
    let out = {
        let mut scans = 0;
        for p in &hdl {
            scans += usize::from(asm.push(p).is_some());
        }
        scans
    };
    assert!(out >= 2 && asm.refusal().is_none());
    assert_eq!(asm.mismatch().map(|m| m.fits), Some(Some(SensorModel::Hdl32e)));
    assert_eq!(asm.stats().product_mismatch, hdl.len() as u64);

    // The same data named right is decoded; a VLP-16 whose firmware sends 0x21 is a VLP-16.
    assert!(run(configured(Some(SensorModel::Hdl32e), true), &hdl).scans >= 2);
    let vlp = stream(1_000, VLP16_US, 0x21, |_| true);
    let out = run(configured(Some(SensorModel::Vlp16), true), &vlp);
    assert!(out.refusal.is_none() && out.scans >= 2);
    // A layout no 16-laser sensor sends: HDL-32E timing and product byte given to a VLP-32C.
    assert!(run(configured(Some(SensorModel::Vlp32c), true), &hdl).refusal.is_some());
}

/// Item 12: without a model the stream names it: the product byte at the first packet, the
/// packet spacing over the first valid ones (which overrules a product byte that names another model).
#[test]
fn model_from_the_stream() {
    let hdl = stream(2_000, HDL32E_US, 0x21, |_| true);
    let out = run(configured(None, true), &hdl);
    assert_eq!(out.model, Some(SensorModel::Hdl32e));
    assert!(out.refusal.is_none() && out.scans >= 2);

    let vlp = stream(1_000, VLP16_US, 0x21, |_| true);
    assert_eq!(run(configured(None, true), &vlp).model, Some(SensorModel::Vlp16));
    let vlp22 = stream(1_000, VLP16_US, 0x22, |_| true);
    assert_eq!(run(configured(None, true), &vlp22).model, Some(SensorModel::Vlp16));

    // An unknown product byte and a spacing no model has: refused with the reason.
    let odd = stream(200, 900.0, 0x99, |_| true);
    let out = run(configured(None, true), &odd);
    assert!(matches!(out.refusal, Some(StreamRefusal::Unidentified(_))), "{:?}", out.refusal);
    assert_eq!(out.decoded, 0);

    // A config that leaves the model out, or says "auto", takes it from the stream.
    let base = "[source]\nkind = \"pcap\"\npath = \"c.pcap\"\n[model]\npath = \"m.onnx\"\n[map]\npath = \"m.map\"\n";
    for sensor in ["[sensor]\n", "[sensor]\nmodel = \"auto\"\n"] {
        let c = bevplace_edge::config::Config::from_str_with(&format!("{sensor}{base}"), "t", &[]).unwrap();
        assert_eq!(c.sensor.model, None);
        assert!(c.sensor.refuse_model_mismatch);
    }
}

/// Issue 27 item 8: a VLP-16 stream whose first five data packets are zero-filled (every other
/// packet of the first ten) is decoded as the VLP-16 it is, named or taken from the stream; the
/// zero-filled packets are counted as bad. At the parent commit the five good packets among them,
/// 2654 us apart, made the verdict "not from a VLP-16".
#[test]
fn a_disturbed_start_does_not_decide_the_model() {
    let mut vlp = stream(1_000, VLP16_US, 0x22, |_| true);
    for p in vlp.iter_mut().take(10).step_by(2) {
        p.fill(0);
    }
    let out = run(configured(Some(SensorModel::Vlp16), true), &vlp);
    assert!(out.refusal.is_none(), "{}", out.refusal.map(|r| r.to_string()).unwrap_or_default());
    assert!(out.scans >= 10 && out.decoded == vlp.len() as u64 - 5, "{} scans, {} decoded", out.scans, out.decoded);
    let out = run(configured(None, true), &vlp);
    assert_eq!((out.model, out.refusal), (Some(SensorModel::Vlp16), None));
    // Another sensor's stream behind the same disturbance is still refused.
    let mut hdl = stream(2_000, HDL32E_US, 0x21, |_| true);
    for p in hdl.iter_mut().take(10).step_by(2) {
        p.fill(0);
    }
    let out = run(configured(Some(SensorModel::Vlp16), true), &hdl);
    assert!(matches!(out.refusal, Some(StreamRefusal::Mismatch(_))) && out.scans == 0, "{:?}", out.refusal);
}

/// Item 11: a sensor sending 270..90 degrees, cut at 180 (inside the part it does not send):
/// every jump across the cut closes a revolution. At the parent commit none closed and the
/// buffer overflowed.
#[test]
fn a_cut_inside_an_azimuth_gap_cuts() {
    let fov = |az: f64| !(90.0..270.0).contains(&az);
    let vlp = stream(3_000, VLP16_US, 0x22, fov);
    let sensor = SensorConfig { cut_deg: 180.0, min_coverage: 0.45, ..SensorConfig::for_model(SensorModel::Vlp16) };
    let mut asm = assembler(&sensor).unwrap();
    let mut sizes = Vec::new();
    for p in &vlp {
        if let Some(scan) = asm.push(p) {
            let az: Vec<f32> = scan.points.iter().map(|p| p.azimuth_deg).collect();
            // One revolution runs from 270 through 0 to 90 (plus the last packet's 4.8 degrees):
            // never inside the gap.
            let (first, last) = (az[0], az[az.len() - 1]);
            assert!(az.iter().all(|a| !(95.0..270.0).contains(a)), "{first}..{last}");
            assert!(first >= 270.0 && last < 95.0, "{first}..{last}");
            assert!(scan.coverage_deg > 170.0 && scan.coverage_deg < 190.0, "{}", scan.coverage_deg);
            sizes.push(scan.points.len());
        }
    }
    let st = asm.stats();
    // 3000 packets at 4.78 degrees: 39.8 turns, the first partial.
    assert!(sizes.len() >= 38, "{} revolutions, {st:?}", sizes.len());
    assert_eq!(st.overflow_points, 0);
}

/// The README's captures: a VLP-16 that sends 0x21 decodes as a VLP-16; the HDL-32E example is
/// refused as a VLP-16 and named HDL-32E when no model is given.
#[test]
fn shared_captures_against_their_models() {
    let Some(dir) = common::shared_path("shared_captures_against_their_models", "datasets/velodyne/pcap") else {
        return;
    };
    let read = |name: &str| -> Vec<Vec<u8>> {
        let mut replay = PcapReplay::open(&dir.join(name)).unwrap();
        let mut out = Vec::new();
        while let Some(d) = replay.next_datagram() {
            let d = d.unwrap();
            if d.dst_port == DATA_PORT {
                out.push(d.payload.to_vec());
            }
        }
        out
    };
    let hdl = read("hdl32_example.pcap");
    let out = run(configured(Some(SensorModel::Vlp16), true), &hdl);
    println!("hdl32_example.pcap as VLP-16: {:?}", out.refusal.as_ref().map(|r| r.to_string()));
    assert!(matches!(out.refusal, Some(StreamRefusal::Mismatch(_))) && out.scans == 0);
    let out = run(configured(None, true), &hdl);
    assert_eq!((out.model, out.refusal.is_none()), (Some(SensorModel::Hdl32e), true));
    assert!(out.scans >= 3);
    for (name, model) in [
        ("velodyne_vlp16.pcap", SensorModel::Vlp16),
        ("velodyne_example.pcap", SensorModel::Vlp16),
        ("velodyne_vlp32.pcap", SensorModel::Hdl32e),
    ] {
        let data = read(name);
        let out = run(configured(Some(model), true), &data);
        assert!(out.refusal.is_none(), "{name}: {:?}", out.refusal);
        assert_eq!(out.decoded, data.len() as u64, "{name}");
        assert_eq!(run(configured(None, true), &data).model, Some(model), "{name}");
    }
}
