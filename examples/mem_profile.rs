//! Where the memory of the global path goes: heap bytes live and at their peak in each phase (model
//! load, run states, first and later scans, map load), with the process's resident set after each:
//! `cargo run --release --example mem_profile -- MODEL [MAP] [RUNS] [NODES]`. With NODES, a single
//! ONNX graph is also run once node by node (tract, one thread) and the heap after each node is
//! printed for the NODES nodes around the peak: where a scan's intermediates pile up.
//!
//! The counts come from a global allocator that wraps the binary's (bevplace_edge::memory::ALLOCATOR) and tracks live bytes;
//! "calls" are the allocator calls (allocations and reallocations) of the phase; the memory policy is
//! the binary's (bevplace_edge::memory).

use std::alloc::{GlobalAlloc, Layout};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use bevplace_edge::bev::BevImage;
use bevplace_edge::map::Map;
use bevplace_edge::model::{ModelPlan, ModelSpec};

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static CALLS: AtomicUsize = AtomicUsize::new(0);
/// Allocations of at least 1 MiB in the phase, and their bytes.
static LARGE: AtomicUsize = AtomicUsize::new(0);
static LARGE_BYTES: AtomicUsize = AtomicUsize::new(0);
static LARGEST: AtomicUsize = AtomicUsize::new(0);

struct Tracking;

fn grow(size: usize) {
    let live = LIVE.fetch_add(size, Ordering::Relaxed) + size;
    PEAK.fetch_max(live, Ordering::Relaxed);
    CALLS.fetch_add(1, Ordering::Relaxed);
    if size >= 1 << 20 {
        LARGE.fetch_add(1, Ordering::Relaxed);
        LARGE_BYTES.fetch_add(size, Ordering::Relaxed);
        LARGEST.fetch_max(size, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        unsafe { bevplace_edge::memory::ALLOCATOR.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { bevplace_edge::memory::ALLOCATOR.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        grow(new_size);
        unsafe { bevplace_edge::memory::ALLOCATOR.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Tracking = Tracking;

fn status_kb(key: &str) -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// Runs `f` as a phase and prints its heap and resident figures.
fn phase<T>(name: &str, f: impl FnOnce() -> T) -> T {
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let calls = CALLS.load(Ordering::Relaxed);
    for counter in [&LARGE, &LARGE_BYTES, &LARGEST] {
        counter.store(0, Ordering::Relaxed);
    }
    let out = f();
    let mib = |b: usize| b as f64 / (1 << 20) as f64;
    let live = LIVE.load(Ordering::Relaxed);
    println!(
        "{name:>13}: heap {:6.1} MiB ({:+6.1}), peak {:6.1} (+{:5.1}); {:7} calls, {:3} of >= 1 MiB ({:5.1} MiB, largest {:4.1}); RSS {:6.1} MiB (anon {:6.1}, file {:5.1}), peak {:6.1}{}",
        mib(live),
        mib(live) - mib(before),
        mib(PEAK.load(Ordering::Relaxed)),
        mib(PEAK.load(Ordering::Relaxed) - before),
        CALLS.load(Ordering::Relaxed) - calls,
        LARGE.load(Ordering::Relaxed),
        mib(LARGE_BYTES.load(Ordering::Relaxed)),
        mib(LARGEST.load(Ordering::Relaxed)),
        status_kb("VmRSS:") as f64 / 1024.0,
        status_kb("RssAnon:") as f64 / 1024.0,
        status_kb("RssFile:") as f64 / 1024.0,
        status_kb("VmHWM:") as f64 / 1024.0,
        bevplace_edge::memory::large_range()
            .map(|r| format!(
                "; large blocks {:.1} MiB (peak {:.1}) in a range of {:.1}, lost {:.1}",
                mib(r.live),
                mib(r.peak),
                mib(r.extent),
                mib(r.lost)
            ))
            .unwrap_or_default()
    );
    out
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let model_path = PathBuf::from(args.get(1).expect("usage: mem_profile MODEL [MAP] [RUNS]"));
    let map_path = args.get(2).filter(|a| !a.is_empty()).map(PathBuf::from);
    let runs: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5);
    let nodes: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0);
    bevplace_edge::memory::loading();
    let image = BevImage::read_png(std::path::Path::new("models/fixtures/bevplace-ref/scene_a.png"))?;
    phase("start", || ());
    let spec = ModelSpec { threads: 2, ..ModelSpec::default() };
    let plan = phase("model load", || ModelPlan::load(&model_path, &spec))?;
    let mut model = phase("run states", || plan.instance())?;
    phase("steady", bevplace_edge::memory::steady);
    let mut out = model.new_descriptor();
    phase("first scan", || model.describe_into(&image, &mut out))?;
    for i in 0..runs {
        phase(&format!("scan {}", i + 2), || model.describe_into(&image, &mut out))?;
    }
    if let Some(path) = map_path {
        bevplace_edge::memory::loading();
        let map = phase("map load", || Map::load(&path, None))?;
        phase("steady", bevplace_edge::memory::steady);
        println!("map: {} entries, {} file bytes", map.entries().len(), map.file_bytes());
        phase("scan with map", || model.describe_into(&image, &mut out))?;
    }
    if nodes > 0 {
        node_trace(&model_path, &image, nodes)?;
    }
    Ok(())
}

/// Heap live after each node of one run of the ONNX graph at `path`; prints `around` nodes about
/// the peak and the largest rises.
fn node_trace(path: &std::path::Path, image: &BevImage, around: usize) -> anyhow::Result<()> {
    use tract_onnx::prelude::*;
    let (h, w) = (image.height(), image.width());
    let plan =
        tract_onnx::onnx().model_for_path(path)?.with_input_fact(0, f32::fact([1, 1, h, w]).into())?.into_typed()?;
    let plan =
        bevplace_edge::model::optimize_with(plan, bevplace_edge::model::kernels::Kernels::Project { threads: 1 })?;
    let plan = plan.into_runnable_with_options(&bevplace_edge::model::run_options())?;
    let (mut plain, mut plain_bytes, mut exotic) = (0usize, 0usize, 0usize);
    for node in plan.model().nodes() {
        if let Some(k) = node.op_as::<tract_core::ops::konst::Const>() {
            if k.exotic_fact().is_some() {
                exotic += 1;
            } else {
                plain += 1;
                plain_bytes += k.val().len() * k.val().datum_type().size_of();
            }
        }
    }
    println!("plan constants: {plain} plain ({:.1} MiB), {exotic} packed", plain_bytes as f64 / (1 << 20) as f64);
    let mut state = TypedSimpleState::new(&plan)?;
    let pixels: Vec<f32> = image.pixels().iter().map(|&p| p as f32).collect();
    let input = Tensor::from_shape(&[1, 1, h, w], &pixels)?;
    let base = LIVE.load(Ordering::Relaxed);
    let mut trace: Vec<(usize, String)> = Vec::new();
    state.run_plan_with_eval(tvec![input.into()], |ctx, op_state, node, inputs| {
        let out = tract_core::plan::eval(ctx, op_state, node, inputs);
        let shapes: Vec<String> = out.iter().flatten().map(|t| format!("{:?}", t.shape())).collect();
        trace.push((
            LIVE.load(Ordering::Relaxed),
            format!("{} ({}) -> {}", node.name, node.op.name(), shapes.join(", ")),
        ));
        out
    })?;
    let mib = |b: usize| b as f64 / (1 << 20) as f64;
    let peak = (0..trace.len()).max_by_key(|&i| trace[i].0).unwrap_or(0);
    println!(
        "node trace: {} nodes, heap above the plan at the peak {:.1} MiB (node {peak})",
        trace.len(),
        mib(trace[peak].0.saturating_sub(base))
    );
    for (i, (live, what)) in trace.iter().enumerate().skip(peak.saturating_sub(around)).take(2 * around + 1) {
        println!("{i:5} {:7.1} MiB  {what}", mib(live.saturating_sub(base)));
    }
    Ok(())
}
