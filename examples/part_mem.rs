//! Heap bytes that tract's model of each ONNX file holds once typed, optimised and made runnable
//! (weights, packed copies, tables): `cargo run --release --example part_mem -- A.onnx [B.onnx ...]`.
//! The files are loaded one after the other and kept, as a split model's parts are.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use tract_onnx::prelude::*;

static LIVE: AtomicUsize = AtomicUsize::new(0);

struct Tracking;

unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        LIVE.fetch_add(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Tracking = Tracking;

fn mib_since(start: usize) -> f64 {
    (LIVE.load(Ordering::Relaxed) - start) as f64 / (1 << 20) as f64
}

fn main() -> TractResult<()> {
    let mut plans = Vec::new();
    for path in std::env::args().skip(1) {
        let start = LIVE.load(Ordering::Relaxed);
        let typed = tract_onnx::onnx().model_for_path(&path)?.into_typed()?;
        let typed_mib = mib_since(start);
        let plan = typed.into_optimized()?.into_runnable()?;
        let file_mb = std::fs::metadata(&path)?.len() as f64 / 1e6;
        println!("{path}: file {file_mb:.1} MB, typed {typed_mib:.1} MiB, runnable {:.1} MiB", mib_since(start));
        plans.push(plan);
    }
    Ok(())
}
