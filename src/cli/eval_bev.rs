//! `eval-bev`: recall@1 and recall@1% on a folder of BEV images with poses.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use bevplace_edge::bev::BevImage;
use bevplace_edge::dataset::{BevSequence, FrameRange};
use bevplace_edge::eval::{content_key, recall, DescriptorCache};
use bevplace_edge::model::{Descriptor, DescriptorModel, ModelSpec};

use super::{median, ModelArgs};

/// Arguments of `eval-bev`.
#[derive(Args)]
pub struct EvalBevArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Sequence folder with imgs/ and pose.txt.
    #[arg(long)]
    seq: PathBuf,
    /// Database frames, end-exclusive (KITTI 00: 0..3000).
    #[arg(long)]
    db: FrameRange,
    /// Query frames, end-exclusive (KITTI 00: 3200..4541).
    #[arg(long)]
    query: FrameRange,
    /// A database entry within this distance of the query is a true match.
    #[arg(long, default_value_t = 5.0)]
    positive_m: f64,
    /// Where descriptors are cached between runs.
    #[arg(long, default_value = "target/descriptor-cache")]
    cache_dir: PathBuf,
    /// Compute every descriptor again (still updates the cache).
    #[arg(long)]
    no_cache: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct Summary {
    recall_at_1: f64,
    recall_at_1pct: f64,
    queries: usize,
    database: usize,
    one_percent: usize,
    median_ms_per_image: Option<f64>,
    computed: usize,
    cached: usize,
}

/// Run `eval-bev`.
pub fn run(args: &EvalBevArgs) -> anyhow::Result<()> {
    let seq = BevSequence::open(&args.seq)?;
    seq.check_range(args.db)?;
    seq.check_range(args.query)?;
    let model_bytes =
        std::fs::read(&args.model.model).with_context(|| format!("reading {}", args.model.model.display()))?;
    let spec = args.model.spec();
    let mut cache = DescriptorCache::open(&args.cache_dir, &content_key(&model_bytes), spec.descriptor_dim)?;
    let frames: Vec<usize> = args.db.iter().chain(args.query.iter()).collect();
    let mut keys = Vec::with_capacity(frames.len());
    for &frame in &frames {
        let path = seq.image(frame);
        keys.push(content_key(&std::fs::read(path).with_context(|| format!("reading {}", path.display()))?));
    }
    let todo: Vec<usize> = (0..frames.len()).filter(|&i| args.no_cache || cache.get(&keys[i]).is_none()).collect();
    let cached = frames.len() - todo.len();
    let mut times_ms = describe_all(args, &seq, &frames, &keys, &todo, &mut cache)?;
    let descriptors: Vec<Descriptor> =
        keys.iter().map(|k| cache.get(k).cloned().expect("every frame described")).collect();
    let (db, queries) = descriptors.split_at(args.db.len());
    let db_pos: Vec<[f64; 2]> = args.db.iter().map(|f| seq.position(f)).collect();
    let q_pos: Vec<[f64; 2]> = args.query.iter().map(|f| seq.position(f)).collect();
    let report = recall(db, &db_pos, queries, &q_pos, args.positive_m);
    let computed = times_ms.len();
    let summary = Summary {
        recall_at_1: report.recall_at_1,
        recall_at_1pct: report.recall_at_1pct,
        queries: report.queries,
        database: db.len(),
        one_percent: report.one_percent,
        median_ms_per_image: (computed > 0).then(|| median(&mut times_ms)),
        computed,
        cached,
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("sequence: {}", seq.dir().display());
        println!(
            "database {} frames, {} queries with a positive within {} m",
            db.len(),
            report.queries,
            args.positive_m
        );
        println!("recall@1: {:.4}", summary.recall_at_1);
        println!("recall@1% ({} entries): {:.4}", report.one_percent, summary.recall_at_1pct);
        match summary.median_ms_per_image {
            Some(ms) => println!("median time per image: {ms:.1} ms ({computed} computed, {cached} from cache)"),
            None => {
                println!("median time per image: n/a (all {cached} descriptors from cache {})", cache.path().display())
            }
        }
    }
    Ok(())
}

/// Describe the frames `todo` (indices into `frames`) on one single-threaded model per thread;
/// results go into the cache. Returns the inference time of each image.
fn describe_all(
    args: &EvalBevArgs,
    seq: &BevSequence,
    frames: &[usize],
    keys: &[[u8; 16]],
    todo: &[usize],
    cache: &mut DescriptorCache,
) -> anyhow::Result<Vec<f64>> {
    let spec = args.model.spec();
    let workers = spec.threads.min(todo.len()).max(1);
    let worker_spec = ModelSpec { threads: 1, ..spec };
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<anyhow::Result<(usize, Descriptor, f64)>>();
    let mut times = Vec::with_capacity(todo.len());
    std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..workers {
            let tx = tx.clone();
            let (next, worker_spec) = (&next, &worker_spec);
            scope.spawn(move || {
                let mut model = match DescriptorModel::load(&args.model.model, worker_spec) {
                    Ok(m) => m,
                    Err(e) => return drop(tx.send(Err(e.into()))),
                };
                loop {
                    let n = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = todo.get(n) else { return };
                    let result = describe_frame(&mut model, seq.image(frames[i])).map(|(d, ms)| (i, d, ms));
                    let failed = result.is_err();
                    if tx.send(result).is_err() || failed {
                        next.store(todo.len(), Ordering::Relaxed);
                        return;
                    }
                }
            });
        }
        drop(tx);
        for result in rx {
            let (i, d, ms) = result?;
            cache.insert(keys[i], d)?;
            times.push(ms);
            if times.len() % 250 == 0 {
                cache.flush()?;
                if !args.json {
                    eprintln!("{}/{} images described", times.len(), todo.len());
                }
            }
        }
        Ok(())
    })?;
    cache.flush()?;
    Ok(times)
}

fn describe_frame(model: &mut DescriptorModel, path: &Path) -> anyhow::Result<(Descriptor, f64)> {
    let image = BevImage::read_png(path)?;
    let start = Instant::now();
    let d = model.describe(&image)?;
    Ok((d, start.elapsed().as_secs_f64() * 1e3))
}
