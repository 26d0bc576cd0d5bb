//! The project's group convolution kernel (`model::kernels::group`) allocates nothing per run, on
//! the calling thread or on the pool threads that share its keypoints; handing the work to the pool
//! costs what rayon's queue allocates.

use bevplace_edge::model::kernels::conv5::Threads;
use bevplace_edge::model::kernels::group::{GroupConv3x3, CELLS};

use crate::{allocations, alone};

#[test]
fn a_group_convolution_run_does_not_allocate() {
    let _alone = alone();
    // The group CNN's costliest shape on one split lane, and its last layer.
    let make = |(n, cin, cout, relu): (usize, usize, usize, bool)| {
        let weights: Vec<f32> = (0..9 * cin * cout).map(|i| ((i * 7919) % 201) as f32 / 100.0 - 1.0).collect();
        let bias: Vec<f32> = (0..cout).map(|i| i as f32 / 64.0).collect();
        let input: Vec<f32> = (0..n * CELLS * cin).map(|i| ((i * 104729) % 255) as f32 / 255.0).collect();
        (GroupConv3x3::new(n, cin, cout, &weights, &bias, relu).unwrap(), input, vec![0.0f32; n * CELLS * cout])
    };
    let mut convs = [make((211, 64, 64, true)), make((211, 64, 8, false))];
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let workers = || pool.broadcast(|_| crate::allocations()).iter().sum::<usize>();
    for (conv, input, output) in &mut convs {
        conv.run(input, None, output, Threads::Pool(&pool)).unwrap();
    }
    let runs = 50;
    let before = allocations();
    for _ in 0..runs {
        for (conv, input, output) in &mut convs {
            conv.run(input, None, output, Threads::One).unwrap();
        }
    }
    let alone_on_caller = allocations() - before;
    let workers_before = workers();
    let before = allocations();
    for _ in 0..runs {
        for (conv, input, output) in &mut convs {
            conv.run(input, None, output, Threads::Pool(&pool)).unwrap();
        }
    }
    let (on_caller, on_workers) = (allocations() - before, workers() - workers_before);
    let handed = 2 * runs;
    println!(
        "{handed} runs on the caller alone: {alone_on_caller} allocations; {handed} shared with a 2-thread pool: \
         {on_caller} on the calling thread, {on_workers} on the pool's"
    );
    assert_eq!(alone_on_caller, 0);
    assert_eq!(on_workers, 0);
    // rayon's injector queue takes a new block of 63 slots once the last one is used.
    assert!(on_caller <= handed / 63 + 1, "{on_caller} allocations in {handed} hand-overs to the pool");
}
