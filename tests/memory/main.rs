//! Tests that measure the process's memory, in a binary of their own: allocations counted by one
//! global allocator ([`Counting`]) and the resident set. Each test holds [`alone`] throughout, so
//! that no other test's threads or memory are in its figures.

#[path = "../it/common/mod.rs"]
mod common;

mod alloc_run;
mod alloc_steady_state;
mod group_kernel_alloc;
mod kernel_alloc;
mod live_udp_silence;
mod register_alloc;
mod track_alloc;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use bevplace_edge::live::{current_stage, Stage};

/// One test at a time: every test here takes it first and holds it to its end.
pub fn alone() -> MutexGuard<'static, ()> {
    static ALONE: Mutex<()> = Mutex::new(());
    ALONE.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

thread_local! {
    static ON_THIS_THREAD: Cell<usize> = const { Cell::new(0) };
}

/// Allocations (and reallocations) made on the calling thread so far. Per thread, so that the test
/// harness's own allocations (starting the next test's thread) are not counted: the code measured
/// with it runs on the test's thread.
pub fn allocations() -> usize {
    ON_THIS_THREAD.with(Cell::get)
}

/// Allocations of pipeline threads outside the inference call, all threads together.
pub static PIPELINE: AtomicU64 = AtomicU64::new(0);
/// Allocations inside the inference call, all threads together.
pub static INFERENCE: AtomicU64 = AtomicU64::new(0);
/// Bytes asked for inside the inference call.
pub static BYTES_IN_INFERENCE: AtomicU64 = AtomicU64::new(0);
/// Allocations per stage (index: `Stage as usize`).
pub static BY_STAGE: [AtomicU64; 6] = [const { AtomicU64::new(0) }; 6];

fn count(size: usize) {
    let _ = ON_THIS_THREAD.try_with(|n| n.set(n.get() + 1));
    let stage = current_stage();
    BY_STAGE[stage as usize].fetch_add(1, Ordering::Relaxed);
    match stage {
        Stage::Inference => {
            INFERENCE.fetch_add(1, Ordering::Relaxed);
            BYTES_IN_INFERENCE.fetch_add(size as u64, Ordering::Relaxed);
        }
        Stage::None => {}
        _ => {
            PIPELINE.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The system allocator, counting every allocation and reallocation by thread and by pipeline stage.
struct Counting;

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The counter is live: an allocation on the test's thread shows in [`allocations`].
#[test]
fn the_counter_sees_this_threads_allocations() {
    let _alone = alone();
    let before = allocations();
    let block = std::hint::black_box(vec![1u8; 64]);
    assert_eq!(allocations() - before, 1, "{} bytes", block.len());
}
