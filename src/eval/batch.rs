//! Describing many BEV images: one single-threaded model per worker thread, results cached.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use super::cache::{content_key, CacheError, DescriptorCache};
use crate::bev::{BevImage, ImageError};
use crate::model::{Descriptor, DescriptorModel, ModelError, ModelPlan, ModelSpec};

/// Errors describing a batch of images.
#[derive(Debug, thiserror::Error)]
pub(crate) enum BatchError {
    /// An image file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// An image is not a valid BEV PNG.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The model failed to load or run.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The cache failed.
    #[error(transparent)]
    Cache(#[from] CacheError),
}

/// Descriptors of a batch and how they were obtained.
pub(crate) struct Described {
    /// One descriptor per input path, in order.
    pub(crate) descriptors: Vec<Descriptor>,
    /// Inference time of every image computed in this call (ms).
    pub(crate) times_ms: Vec<f64>,
    /// Descriptors taken from the cache.
    pub(crate) cached: usize,
}

/// Describe `paths` with the model at `model_path` on `spec.threads` workers; `progress(done, todo)`
/// is called as images finish. With `recompute`, cached descriptors are computed again. Cache keys
/// are the PNG files' content hashes.
pub(crate) fn describe_paths(
    model_path: &Path,
    spec: &ModelSpec,
    paths: &[PathBuf],
    cache: &mut DescriptorCache,
    recompute: bool,
    progress: impl FnMut(usize, usize),
) -> Result<Described, BatchError> {
    let mut keys = Vec::with_capacity(paths.len());
    for path in paths {
        let bytes = std::fs::read(path).map_err(|source| BatchError::Io { path: path.clone(), source })?;
        keys.push(content_key(&bytes));
    }
    let load = |i: usize| BevImage::read_png(&paths[i]).map_err(BatchError::from);
    describe_keyed(model_path, spec, &keys, load, cache, recompute, progress)
}

/// Describe in-memory images; cache keys hash their size and pixels.
pub(crate) fn describe_images(
    model_path: &Path,
    spec: &ModelSpec,
    images: &[BevImage],
    cache: &mut DescriptorCache,
    progress: impl FnMut(usize, usize),
) -> Result<Described, BatchError> {
    let keys: Vec<[u8; 16]> = images
        .iter()
        .map(|img| {
            let mut bytes = Vec::with_capacity(16 + img.pixels().len());
            bytes.extend_from_slice(&(img.height() as u64).to_le_bytes());
            bytes.extend_from_slice(&(img.width() as u64).to_le_bytes());
            bytes.extend_from_slice(img.pixels());
            content_key(&bytes)
        })
        .collect();
    describe_keyed(model_path, spec, &keys, |i| Ok(images[i].clone()), cache, false, progress)
}

fn describe_keyed(
    model_path: &Path,
    spec: &ModelSpec,
    keys: &[[u8; 16]],
    load: impl Fn(usize) -> Result<BevImage, BatchError> + Sync,
    cache: &mut DescriptorCache,
    recompute: bool,
    mut progress: impl FnMut(usize, usize),
) -> Result<Described, BatchError> {
    let todo: Vec<usize> = (0..keys.len()).filter(|&i| recompute || cache.get(&keys[i]).is_none()).collect();
    let workers = spec.threads.min(todo.len()).max(1);
    let plan = if todo.is_empty() {
        None
    } else {
        Some(ModelPlan::load(model_path, &ModelSpec { threads: 1, ..spec.clone() })?)
    };
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Result<(usize, Descriptor, f64), BatchError>>();
    let mut times_ms = Vec::with_capacity(todo.len());
    std::thread::scope(|scope| -> Result<(), BatchError> {
        for _ in 0..workers {
            let Some(plan) = &plan else { break };
            let tx = tx.clone();
            let (next, todo, load) = (&next, &todo, &load);
            scope.spawn(move || {
                let mut model = match plan.instance() {
                    Ok(m) => m,
                    Err(e) => return drop(tx.send(Err(e.into()))),
                };
                loop {
                    let Some(&i) = todo.get(next.fetch_add(1, Ordering::Relaxed)) else { return };
                    let result = load(i).and_then(|image| describe_one(&mut model, &image)).map(|(d, ms)| (i, d, ms));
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
            times_ms.push(ms);
            if times_ms.len() % 100 == 0 {
                cache.flush()?;
            }
            progress(times_ms.len(), todo.len());
        }
        Ok(())
    })?;
    cache.flush()?;
    let descriptors = keys.iter().map(|k| cache.get(k).cloned().expect("every image described")).collect();
    Ok(Described { descriptors, times_ms, cached: keys.len() - todo.len() })
}

fn describe_one(model: &mut DescriptorModel, image: &BevImage) -> Result<(Descriptor, f64), BatchError> {
    let start = Instant::now();
    let d = model.describe(image)?;
    Ok((d, start.elapsed().as_secs_f64() * 1e3))
}
