//! Match + estimate time per query against maps of 1k to 100k entries (synthetic descriptors,
//! int8 encoding; 3000 entries also in f32), with the paper's estimator.
//! Run: `cargo bench --bench locate`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use bevplace_edge::bev::BevImage;
use bevplace_edge::locate::{estimate, EstimateParams, Scratch};
use bevplace_edge::map::DistanceMapping;
use bevplace_edge::map::{EncodedDescriptors, Encoding, EntryImages, Map, MapBody, MapEntry, MapHeader};
use bevplace_edge::model::Descriptor;

const DIM: usize = 8192;

fn unit(seed: u64) -> Descriptor {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let v: Vec<f32> = (0..DIM)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect();
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    Descriptor::from_values(v.into_iter().map(|x| x / n).collect())
}

fn synthetic_map(entries: usize, encoding: Encoding) -> Map {
    let mapping = DistanceMapping { alpha: 1.2, beta: 2.0, gamma: 1.0 };
    let descriptors: Vec<Descriptor> = (0..entries as u64).map(unit).collect();
    let entries: Vec<MapEntry> = (0..entries)
        .map(|i| MapEntry {
            x: i as f64 * 1.0,
            y: (i as f64 * 0.01).sin() * 3.0,
            z: None,
            yaw: None,
            mapping,
            fallback: false,
        })
        .collect();
    let header = MapHeader {
        model_sha256: [0; 32],
        descriptor_dim: DIM as u32,
        encoding,
        projection: Some(bevplace_edge::bev::BevParams::default()),
        frame: "bench".into(),
        origin: None,
        reference_radius_m: 5.0,
        fallback_mapping: mapping,
        built_by: "benches/locate.rs".into(),
    };
    let blank = BevImage::zeros(151, 151);
    let images = EntryImages::encode(std::iter::repeat_n(&blank, entries.len())).expect("one image size");
    let body = MapBody { header, entries, descriptors: EncodedDescriptors::encode(&descriptors, encoding), images };
    Map::from_body(body, 0, "bench").unwrap()
}

fn bench_locate(c: &mut Criterion) {
    let mut group = c.benchmark_group("match_estimate");
    group.sample_size(20);
    let query = unit(1_000_003);
    for (entries, encoding) in [
        (1_000, Encoding::Int8),
        (3_000, Encoding::Int8),
        (3_000, Encoding::F32),
        (10_000, Encoding::Int8),
        (30_000, Encoding::Int8),
        (100_000, Encoding::Int8),
    ] {
        let map = synthetic_map(entries, encoding);
        let params = EstimateParams::for_map(&map);
        let mut scratch = Scratch::for_map(&map);
        group.bench_with_input(BenchmarkId::new(encoding.name(), entries), &entries, |b, _| {
            b.iter(|| estimate(&map, query.values(), &params, &mut scratch).ok())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_locate);
criterion_main!(benches);
