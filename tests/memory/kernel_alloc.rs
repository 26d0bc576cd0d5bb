//! The project's convolution kernel (`model::kernels::conv5`) allocates nothing per run once warm,
//! on the calling thread or on the pool threads that share its work (tract's executor in a model).

use bevplace_edge::model::kernels::conv5::{Conv5x5, Threads};

use crate::{allocations, alone};

#[test]
fn a_warm_convolution_run_does_not_allocate() {
    let _alone = alone();
    // The extractor's second layer on a 214-pixel warp, then a smaller shape: the scratch is sized
    // by the largest shape run before.
    let (big, small) = ((16, 32, 214, 214), (32, 32, 75, 75));
    let make = |(cin, cout, h, w): (usize, usize, usize, usize)| {
        let weights: Vec<f32> = (0..cout * cin * 25).map(|i| ((i * 7919) % 201) as f32 / 100.0 - 1.0).collect();
        let input: Vec<f32> = (0..cin * h * w).map(|i| ((i * 104729) % 255) as f32).collect();
        (Conv5x5::new(cin, cout, h, w, &weights).unwrap(), input, vec![0.0f32; cout * h * w])
    };
    let (mut a, mut b) = (make(big), make(small));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let workers = || pool.broadcast(|_| crate::allocations()).iter().sum::<usize>();
    for conv in [&mut a, &mut b] {
        conv.0.run(&conv.1, &mut conv.2, Threads::Pool(&pool)).unwrap();
        conv.0.run(&conv.1, &mut conv.2, Threads::One).unwrap();
    }
    // The broadcast that reads the workers' counts allocates on this thread: before the count starts.
    let workers_before = workers();
    let mine_before = allocations();
    let runs = 20;
    for _ in 0..runs {
        for conv in [&mut a, &mut b] {
            conv.0.run(&conv.1, &mut conv.2, Threads::Pool(&pool)).unwrap();
            conv.0.run(&conv.1, &mut conv.2, Threads::One).unwrap();
        }
    }
    let (mine, on_workers) = (allocations() - mine_before, workers() - workers_before);
    let before = allocations();
    b.0.run(&b.1, &mut b.2, Threads::Spawn(2)).unwrap();
    let spawned = allocations() - before;
    println!(
        "{} warm runs: {mine} allocations on the calling thread, {on_workers} on the pool's; a run that starts its second thread: {spawned}",
        4 * runs
    );
    assert_eq!((mine, on_workers), (0, 0));
}
