//! `map bench`: query time, size, load time and memory of synthetic route-shaped maps
//! (`crate::map::synthetic`). Each map is written to a file, then loaded and queried in a
//! child process of this binary, so that its load time and peak resident set are its own.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;

use crate::config::offline_sections;
use crate::localizer::{Inference, ScanShape, Sections, Setup};
use crate::locate::LocateTimes;
use crate::map::synthetic::{self, Spec};
use crate::map::MapBody;

use super::bench::{peak_rss_kb, status_kb};
use super::median;

/// Arguments of `map bench`.
#[derive(Args)]
pub(crate) struct MapBenchArgs {
    /// Entries of each map (several give a side-by-side table).
    #[arg(long, required = true, num_args = 1..)]
    entries: Vec<usize>,
    /// Project the descriptors onto this many principal axes (default: 8192-d int8).
    #[arg(long)]
    dims: Option<usize>,
    /// Timed queries per map (after three untimed ones).
    #[arg(long, default_value_t = 30)]
    queries: usize,
    /// Start each map from this real map's entries, the synthetic ones 10 km east of them (a map
    /// that `run` can use with that map's data).
    #[arg(long)]
    like: Option<PathBuf>,
    /// Keep the map of the last `--entries` at this path (default: a temporary file, removed).
    #[arg(long)]
    keep: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Internal: load and query this map file (the child process)...
    #[arg(long, hide = true)]
    measure: Option<PathBuf>,
    /// ... whose first this many entries came from `--like`.
    #[arg(long, hide = true, default_value_t = 0)]
    measure_real: usize,
}

/// What the child measured.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Measured {
    load_ms: f64,
    query_ms_median: f64,
    query_ms_p90: f64,
    retrieve_ms_median: f64,
    register_ms_median: f64,
    /// Queries whose fix lies within 10 m of the entry they were made from.
    found: usize,
    queries: usize,
    rss_before_load_kb: Option<u64>,
    peak_rss_kb: Option<u64>,
}

#[derive(serde::Serialize)]
struct Row {
    entries: usize,
    dims: usize,
    bytes_per_entry: f64,
    file_bytes_per_entry: f64,
    projection_bytes: usize,
    build_s: f64,
    #[serde(flatten)]
    measured: Measured,
}

#[derive(serde::Serialize)]
struct Report {
    threads: usize,
    maps: Vec<Row>,
}

/// `map bench`.
pub(crate) fn run(args: &MapBenchArgs) -> anyhow::Result<()> {
    if let Some(path) = &args.measure {
        let measured = measure(path, args)?;
        println!("{}", serde_json::to_string(&measured)?);
        return Ok(());
    }
    let like = args.like.as_ref().map(|p| MapBody::read(p)).transpose()?;
    let temp = std::env::temp_dir().join(format!("bevplace-map-bench-{}", std::process::id()));
    let mut rows = Vec::new();
    for (i, &entries) in args.entries.iter().enumerate() {
        let keep = args.keep.as_ref().filter(|_| i + 1 == args.entries.len());
        let path = keep.cloned().unwrap_or_else(|| temp.with_extension(format!("{entries}.map")));
        let t = Instant::now();
        let spec = Spec { entries, dims: args.dims, like: like.as_ref() };
        let made = synthetic::make(&spec).map_err(anyhow::Error::msg)?;
        let descriptors = made.descriptors.bytes();
        let projection_bytes = made.header.compression.as_ref().map_or(0, |c| c.bytes());
        let dims = made.header.stored_dim();
        made.write(&path)?;
        drop(made);
        let build_s = t.elapsed().as_secs_f64();
        let file_bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        let measured = child(&path, args, like.as_ref().map_or(0, |b| b.entries.len()));
        if keep.is_none() {
            let _ = std::fs::remove_file(&path);
        }
        let measured = measured?;
        if !args.json {
            print_row(entries, dims, descriptors, file_bytes, build_s, &measured);
        }
        rows.push(Row {
            entries,
            dims,
            bytes_per_entry: descriptors as f64 / entries as f64,
            file_bytes_per_entry: file_bytes as f64 / entries as f64,
            projection_bytes,
            build_s,
            measured,
        });
    }
    if args.json {
        println!("{}", serde_json::to_string(&Report { threads: rayon::current_num_threads(), maps: rows })?);
    }
    Ok(())
}

fn print_row(entries: usize, dims: usize, descriptors: usize, file_bytes: u64, build_s: f64, m: &Measured) {
    let kb = |v: Option<u64>| v.map_or("unknown".into(), |v| format!("{v} kB"));
    println!(
        "{entries} entries x {dims} dims: {:.0} descriptor bytes an entry ({:.0} in the file), built in {build_s:.1} s, \
         loaded in {:.0} ms; query median {:.2} ms (p90 {:.2}; retrieval {:.2}, registration {:.2}), {}/{} found; \
         peak RSS {} ({} before loading)",
        descriptors as f64 / entries as f64,
        file_bytes as f64 / entries as f64,
        m.load_ms,
        m.query_ms_median,
        m.query_ms_p90,
        m.retrieve_ms_median,
        m.register_ms_median,
        m.found,
        m.queries,
        kb(m.peak_rss_kb),
        kb(m.rss_before_load_kb),
    );
}

/// Run the measurement in a child process of this binary.
fn child(path: &Path, args: &MapBenchArgs, real: usize) -> anyhow::Result<Measured> {
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut command = Command::new(exe);
    command.args(["map", "bench", "--entries", "1", "--queries", &args.queries.to_string(), "--measure"]).arg(path);
    command.args(["--measure-real", &real.to_string()]);
    let out = command.output().context("running the measurement")?;
    if !out.status.success() {
        bail!("measuring {} failed: {}", path.display(), String::from_utf8_lossy(&out.stderr).trim());
    }
    serde_json::from_slice(&out.stdout).context("reading the measurement")
}

/// The localizer's setup for a synthetic map: no model (the `[model]` section's defaults, its file
/// never read), the `[map]` section's defaults, the map's own projection, no tracking.
fn synthetic_setup(path: &Path) -> anyhow::Result<Setup> {
    let (model, map, track) = offline_sections(Path::new(""), Some(path), &["track.enabled=false".into()])?;
    let sections = Sections { bev: None, model, map, track, scans: ScanShape::recorded(1) };
    Ok(Setup::new(sections, Inference::Unchecked)?)
}

/// Load `path` and time queries of it (the child process).
fn measure(path: &Path, args: &MapBenchArgs) -> anyhow::Result<Measured> {
    let rss_before_load_kb = status_kb("VmRSS:");
    let t = Instant::now();
    let setup = synthetic_setup(path)?;
    let load_ms = t.elapsed().as_secs_f64() * 1e3;
    let map = setup.map().context("a map")?.clone();
    let queries = synthetic::queries(&map, args.measure_real, args.queries + 3).map_err(anyhow::Error::msg)?;
    let mut localizer = setup.localizer()?;
    let locator = localizer.locator().context("a map")?;
    let (mut total, mut retrieve, mut register) = (Vec::new(), Vec::new(), Vec::new());
    let mut found = 0;
    for (i, q) in queries.iter().enumerate() {
        let mut times = LocateTimes::default();
        let t = Instant::now();
        let located = locator.locate_all(&q.image, q.descriptor.values(), &mut times);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if i < 3 {
            continue;
        }
        total.push(ms);
        retrieve.push(times.retrieve.as_secs_f64() * 1e3);
        register.push(times.register.as_secs_f64() * 1e3);
        let truth = &map.entries()[q.entry];
        found +=
            usize::from(located.fix.is_ok_and(|f| (f.position[0] - truth.x).hypot(f.position[1] - truth.y) <= 10.0));
    }
    let mut sorted = total.clone();
    sorted.sort_by(f64::total_cmp);
    let p90 = sorted.get((sorted.len() * 9 / 10).min(sorted.len().saturating_sub(1))).copied().unwrap_or(0.0);
    Ok(Measured {
        load_ms,
        query_ms_median: median(&mut total),
        query_ms_p90: p90,
        retrieve_ms_median: median(&mut retrieve),
        register_ms_median: median(&mut register),
        found,
        queries: total.len(),
        rss_before_load_kb,
        peak_rss_kb: peak_rss_kb(),
    })
}
