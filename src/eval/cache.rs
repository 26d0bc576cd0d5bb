//! A file cache of descriptors keyed by the model's and the image's content hashes.
//!
//! One append-only file per model: a header (`BEVDC1`, descriptor length), then records of a
//! 16-byte image key and the descriptor as little-endian f32. A torn last record is ignored.
//! Processes may share a cache: opening (with its trimming of a torn record) and every append happen
//! under an exclusive lock of the file, each record in one write at the end, so records of two
//! processes never mix.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::model::Descriptor;

const MAGIC: &[u8; 6] = b"BEVDC1";

/// Errors of the descriptor cache.
#[derive(Debug, thiserror::Error)]
pub(crate) enum CacheError {
    /// Reading or writing the cache failed.
    #[error("descriptor cache {path}: {source}")]
    Io {
        /// The cache file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The cache file is not one of ours or was made for another descriptor length.
    #[error("descriptor cache {path}: {reason}")]
    Format {
        /// The cache file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Descriptors already computed with one model.
pub(crate) struct DescriptorCache {
    path: PathBuf,
    dim: usize,
    entries: HashMap<[u8; 16], Descriptor>,
    file: File,
}

/// The first 16 bytes of the SHA-256 of some bytes.
pub(crate) fn content_key(bytes: &[u8]) -> [u8; 16] {
    let digest = Sha256::digest(bytes);
    let mut key = [0u8; 16];
    key.copy_from_slice(&digest[..16]);
    key
}

impl DescriptorCache {
    /// Open (or create) the cache of the model with content hash `model_key` under `dir`.
    pub(crate) fn open(dir: &Path, model_key: &[u8; 16], dim: usize) -> Result<Self, CacheError> {
        let hex: String = model_key.iter().map(|b| format!("{b:02x}")).collect();
        let path = dir.join(format!("{hex}.bin"));
        let io = |source| CacheError::Io { path: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut file = OpenOptions::new().create(true).read(true).append(true).open(&path).map_err(io)?;
        file.lock().map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let mut entries = HashMap::new();
        let record = 16 + dim * 4;
        let mut valid_len = 0u64;
        if !bytes.is_empty() {
            if bytes.len() < 10 || &bytes[..6] != MAGIC {
                return Err(CacheError::Format { path, reason: "not a descriptor cache".into() });
            }
            let stored = u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]) as usize;
            if stored != dim {
                return Err(CacheError::Format { path, reason: format!("holds {stored}-d descriptors, not {dim}") });
            }
            for chunk in bytes[10..].chunks_exact(record) {
                let mut key = [0u8; 16];
                key.copy_from_slice(&chunk[..16]);
                let values =
                    chunk[16..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
                entries.insert(key, Descriptor::from_values(values));
            }
            valid_len = 10 + ((bytes.len() - 10) / record * record) as u64;
        }
        file.set_len(valid_len).map_err(io)?;
        if valid_len == 0 {
            let mut header = MAGIC.to_vec();
            header.extend_from_slice(&(dim as u32).to_le_bytes());
            file.write_all(&header).map_err(io)?;
        }
        file.unlock().map_err(io)?;
        Ok(DescriptorCache { path, dim, entries, file })
    }

    /// The cache file.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Number of cached descriptors.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// The cached descriptor of an image key.
    pub(crate) fn get(&self, key: &[u8; 16]) -> Option<&Descriptor> {
        self.entries.get(key)
    }

    /// Store a descriptor (appended to the file).
    pub(crate) fn insert(&mut self, key: [u8; 16], descriptor: Descriptor) -> Result<(), CacheError> {
        if descriptor.values().len() != self.dim {
            return Err(CacheError::Format { path: self.path.clone(), reason: "descriptor length differs".into() });
        }
        let io = |source| CacheError::Io { path: self.path.clone(), source };
        let mut record = Vec::with_capacity(16 + 4 * self.dim);
        record.extend_from_slice(&key);
        for v in descriptor.values() {
            record.extend_from_slice(&v.to_le_bytes());
        }
        self.file.lock().map_err(io)?;
        let written = self.file.write_all(&record);
        self.file.unlock().map_err(io)?;
        written.map_err(io)?;
        self.entries.insert(key, descriptor);
        Ok(())
    }

    /// Kept for callers that batch: every record is already written at [`DescriptorCache::insert`].
    pub(crate) fn flush(&mut self) -> Result<(), CacheError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_writers_on_one_file_keep_every_record_whole() {
        let dir = std::env::temp_dir().join(format!("dcache-two-{}", std::process::id()));
        let model = content_key(b"model");
        let dim = 4096;
        let value = |k: u32, j: usize| (k * 10_000 + j as u32) as f32;
        {
            let mut a = DescriptorCache::open(&dir, &model, dim).unwrap();
            let mut b = DescriptorCache::open(&dir, &model, dim).unwrap();
            for k in 0..20u32 {
                let (cache, key) = if k % 2 == 0 { (&mut a, k) } else { (&mut b, k) };
                let d = Descriptor::from_values((0..dim).map(|j| value(key, j)).collect());
                cache.insert(content_key(&key.to_le_bytes()), d).unwrap();
            }
        }
        let c = DescriptorCache::open(&dir, &model, dim).unwrap();
        assert_eq!(c.len(), 20);
        for k in 0..20u32 {
            let d = c.get(&content_key(&k.to_le_bytes())).unwrap();
            assert!(d.values().iter().enumerate().all(|(j, &v)| v == value(k, j)), "record {k} mixed");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn persists_and_survives_a_torn_record() {
        let dir = std::env::temp_dir().join(format!("dcache-{}", std::process::id()));
        let model = content_key(b"model");
        {
            let mut c = DescriptorCache::open(&dir, &model, 3).unwrap();
            c.insert(content_key(b"a"), Descriptor::from_values(vec![1.0, 2.0, 3.0])).unwrap();
            c.insert(content_key(b"b"), Descriptor::from_values(vec![4.0, 5.0, 6.0])).unwrap();
            c.flush().unwrap();
        }
        let path = DescriptorCache::open(&dir, &model, 3).unwrap().path().to_path_buf();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let c = DescriptorCache::open(&dir, &model, 3).unwrap();
        assert_eq!(c.len(), 1);
        assert_eq!(c.get(&content_key(b"a")).unwrap().values(), &[1.0, 2.0, 3.0]);
        assert!(DescriptorCache::open(&dir, &model, 4).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
