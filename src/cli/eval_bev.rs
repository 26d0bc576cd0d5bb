//! `eval-bev`: recall@1 and recall@1% on a folder of BEV images with poses.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use crate::dataset::{BevSequence, FrameRange};
use crate::eval::{describe_paths, recall, DescriptorCache};
use crate::model::model_sha256;

use super::{median, ModelArgs};

/// Arguments of `eval-bev`.
#[derive(Args)]
pub(crate) struct EvalBevArgs {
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
    #[arg(long, default_value_t = crate::eval::POSITIVE_M)]
    positive_m: f64,
    /// Where descriptors are cached between runs.
    #[arg(long, default_value = crate::eval::DEFAULT_CACHE_DIR)]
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
pub(crate) fn run(args: &EvalBevArgs) -> anyhow::Result<()> {
    let seq = BevSequence::open(&args.seq)?;
    seq.check_range(args.db)?;
    seq.check_range(args.query)?;
    let spec = args.model.spec()?;
    let mut cache = open_cache(&args.cache_dir, &args.model.model, spec.descriptor_dim)?;
    let paths: Vec<PathBuf> = args.db.iter().chain(args.query.iter()).map(|f| seq.image(f).to_path_buf()).collect();
    let json = args.json;
    let mut described = describe_paths(&args.model.model, &spec, &paths, &mut cache, args.no_cache, |done, todo| {
        if !json && (done % 250 == 0 || done == todo) {
            eprintln!("{done}/{todo} images described");
        }
    })?;
    let (db, queries) = described.descriptors.split_at(args.db.len());
    let db_pos: Vec<[f64; 2]> = args.db.iter().map(|f| seq.position(f)).collect();
    let q_pos: Vec<[f64; 2]> = args.query.iter().map(|f| seq.position(f)).collect();
    let report = recall(db, &db_pos, queries, &q_pos, args.positive_m);
    let computed = described.times_ms.len();
    let summary = Summary {
        recall_at_1: report.recall_at_1,
        recall_at_1pct: report.recall_at_1pct,
        queries: report.queries,
        database: db.len(),
        one_percent: report.one_percent,
        median_ms_per_image: (computed > 0).then(|| median(&mut described.times_ms)),
        computed,
        cached: described.cached,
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
            Some(ms) => {
                println!("median time per image: {ms:.1} ms ({computed} computed, {} from cache)", summary.cached)
            }
            None => println!(
                "median time per image: n/a (all {} descriptors from cache {})",
                summary.cached,
                cache.path().display()
            ),
        }
    }
    Ok(())
}

/// The descriptor cache of a model (keyed by its [`model_sha256`]'s first 16 bytes: the file's
/// content, or a split model's manifest).
pub(crate) fn open_cache(dir: &Path, model: &Path, dim: usize) -> anyhow::Result<DescriptorCache> {
    let digest = model_sha256(model).with_context(|| format!("reading {}", model.display()))?;
    let mut key = [0u8; 16];
    key.copy_from_slice(&digest[..16]);
    Ok(DescriptorCache::open(dir, &key, dim)?)
}
