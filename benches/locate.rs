//! Match + estimate time per query against synthetic route-shaped maps (`map::synthetic`) of 1k to
//! 100k entries: 8192-d int8, and projected onto the default number of axes.
//! Run: `cargo bench --bench locate`. `bevplace-edge map bench` adds registration, load time and memory.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use bevplace_edge::locate::{estimate, EstimateParams, Scratch};
use bevplace_edge::map::synthetic::{make, queries, Spec};
use bevplace_edge::map::{Map, DEFAULT_DIMS};

fn bench_locate(c: &mut Criterion) {
    let mut group = c.benchmark_group("match_estimate");
    group.sample_size(20);
    for (entries, dims) in [
        (1_000, None),
        (10_000, None),
        (100_000, None),
        (1_000, Some(DEFAULT_DIMS)),
        (10_000, Some(DEFAULT_DIMS)),
        (100_000, Some(DEFAULT_DIMS)),
    ] {
        let body = make(&Spec { entries, dims, like: None }).expect("synthetic map");
        let map = Map::from_body(body, 0, "bench").expect("valid map");
        let query = queries(&map, 0, 1).expect("a query").remove(0);
        let params = EstimateParams::for_map(&map);
        let mut scratch = Scratch::for_map(&map);
        let name = format!("int8x{}", map.header().stored_dim());
        group.bench_with_input(BenchmarkId::new(name, entries), &entries, |b, _| {
            b.iter(|| estimate(&map, query.descriptor.values(), &params, &mut scratch).ok())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_locate);
criterion_main!(benches);
