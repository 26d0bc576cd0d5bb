//! The project's convolution kernel (`model::kernels::conv5`) allocates nothing per run once warm,
//! on the calling thread or on the pool threads that share its work (tract's executor in a model);
//! handing the work to the pool costs what rayon's queue allocates.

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
    let mut convs = [make(big), make(small)];
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let workers = || pool.broadcast(|_| crate::allocations()).iter().sum::<usize>();
    for (conv, input, output) in &mut convs {
        conv.run(input, output, Threads::Pool(&pool)).unwrap();
        conv.run(input, output, Threads::One).unwrap();
    }
    let runs = 100;
    let before = allocations();
    for _ in 0..runs {
        for (conv, input, output) in &mut convs {
            conv.run(input, output, Threads::One).unwrap();
        }
    }
    let alone_on_caller = allocations() - before;
    // The broadcast that reads the workers' counts allocates on this thread: before the count starts.
    let workers_before = workers();
    let before = allocations();
    for _ in 0..runs {
        for (conv, input, output) in &mut convs {
            conv.run(input, output, Threads::Pool(&pool)).unwrap();
        }
    }
    let (on_caller, on_workers) = (allocations() - before, workers() - workers_before);
    let (conv, input, output) = &mut convs[1];
    let before = allocations();
    conv.run(input, output, Threads::Spawn(2)).unwrap();
    let spawned = allocations() - before;
    let handed = 2 * runs;
    println!(
        "{handed} warm runs on the caller alone: {alone_on_caller} allocations; {handed} shared with a 2-thread pool: \
         {on_caller} on the calling thread, {on_workers} on the pool's; one run that starts its second thread: {spawned}"
    );
    assert_eq!(alone_on_caller, 0);
    assert_eq!(on_workers, 0);
    // rayon's injector queue (crossbeam) takes a new block of 63 slots once the last one is used:
    // one allocation per 63 hand-overs, the same that each of tract's own multi-threaded products pays.
    assert!(on_caller <= handed / 63 + 1, "{on_caller} allocations in {handed} hand-overs to the pool");
}
