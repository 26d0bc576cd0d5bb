//! Decoder throughput: points per second on one core, over a real capture's payloads.
//! Run: `cargo bench --bench decode` (needs ../shared/datasets/velodyne beside the checkout).

use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use bevplace_edge::sensor::{Calibration, Decoder, DecoderConfig, PacketPoints, SensorModel};

/// HDL-64E point rate (points per second) the throughput is compared with.
const HDL64_POINTS_PER_S: f64 = 1.3e6;

fn payloads(name: &str) -> Option<Vec<u8>> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/velodyne").join(name)).ok()
}

fn bench_decode(c: &mut Criterion) {
    let Some(bytes) = payloads("raw/vlp16_recording.bin") else {
        eprintln!("SKIP decode bench: ../shared/datasets/velodyne is absent");
        return;
    };
    let model = SensorModel::Vlp16;
    let decoder = Decoder::new(model, Calibration::builtin(model).unwrap(), DecoderConfig::default()).unwrap();
    let mut out = PacketPoints::new();
    let points: u64 = bytes
        .chunks_exact(1206)
        .map(|p| {
            decoder.decode_payload(p, &mut out).unwrap();
            out.len() as u64
        })
        .sum();
    let mut group = c.benchmark_group("decode");
    group.throughput(Throughput::Elements(points));
    group.bench_function("vlp16_1000_packets", |b| {
        b.iter(|| {
            for p in bytes.chunks_exact(1206) {
                decoder.decode_payload(std::hint::black_box(p), &mut out).unwrap();
            }
            out.len()
        })
    });
    group.finish();
    eprintln!(
        "{points} points per iteration; divide by the median time for points/s, then by {HDL64_POINTS_PER_S:.1e} (HDL-64E) for the ratio"
    );
}

criterion_group!(benches, bench_decode);
criterion_main!(benches);
