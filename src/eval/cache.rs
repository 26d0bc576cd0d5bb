//! A file cache of descriptors keyed by the model's and the image's content hashes.
//!
//! One append-only file per model: a header (`BEVDC1`, descriptor length), then records of a
//! 16-byte image key and the descriptor as little-endian f32. A torn last record is ignored.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::model::Descriptor;

const MAGIC: &[u8; 6] = b"BEVDC1";

/// Errors of the descriptor cache.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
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
pub struct DescriptorCache {
    path: PathBuf,
    dim: usize,
    entries: HashMap<[u8; 16], Descriptor>,
    writer: BufWriter<File>,
}

/// The first 16 bytes of the SHA-256 of some bytes.
pub fn content_key(bytes: &[u8]) -> [u8; 16] {
    let digest = Sha256::digest(bytes);
    let mut key = [0u8; 16];
    key.copy_from_slice(&digest[..16]);
    key
}

impl DescriptorCache {
    /// Open (or create) the cache of the model with content hash `model_key` under `dir`.
    pub fn open(dir: &Path, model_key: &[u8; 16], dim: usize) -> Result<Self, CacheError> {
        let hex: String = model_key.iter().map(|b| format!("{b:02x}")).collect();
        let path = dir.join(format!("{hex}.bin"));
        let io = |source| CacheError::Io { path: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut entries = HashMap::new();
        let record = 16 + dim * 4;
        let mut valid_len = 0u64;
        match std::fs::read(&path) {
            Ok(bytes) if !bytes.is_empty() => {
                if bytes.len() < 10 || &bytes[..6] != MAGIC {
                    return Err(CacheError::Format { path, reason: "not a descriptor cache".into() });
                }
                let stored = u32::from_le_bytes([bytes[6], bytes[7], bytes[8], bytes[9]]) as usize;
                if stored != dim {
                    return Err(CacheError::Format {
                        path,
                        reason: format!("holds {stored}-d descriptors, not {dim}"),
                    });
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
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(e)),
        }
        let file = OpenOptions::new().create(true).truncate(false).write(true).open(&path).map_err(io)?;
        file.set_len(valid_len).map_err(io)?;
        let mut writer = BufWriter::new(file);
        use std::io::Seek;
        writer.seek(std::io::SeekFrom::End(0)).map_err(io)?;
        if valid_len == 0 {
            writer.write_all(MAGIC).map_err(io)?;
            writer.write_all(&(dim as u32).to_le_bytes()).map_err(io)?;
        }
        Ok(DescriptorCache { path, dim, entries, writer })
    }

    /// The cache file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of cached descriptors.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The cached descriptor of an image key.
    pub fn get(&self, key: &[u8; 16]) -> Option<&Descriptor> {
        self.entries.get(key)
    }

    /// Store a descriptor (appended to the file).
    pub fn insert(&mut self, key: [u8; 16], descriptor: Descriptor) -> Result<(), CacheError> {
        if descriptor.values().len() != self.dim {
            return Err(CacheError::Format { path: self.path.clone(), reason: "descriptor length differs".into() });
        }
        let io = |source| CacheError::Io { path: self.path.clone(), source };
        self.writer.write_all(&key).map_err(io)?;
        for v in descriptor.values() {
            self.writer.write_all(&v.to_le_bytes()).map_err(io)?;
        }
        self.entries.insert(key, descriptor);
        Ok(())
    }

    /// Write buffered records to disk.
    pub fn flush(&mut self) -> Result<(), CacheError> {
        let path = self.path.clone();
        self.writer.flush().map_err(|source| CacheError::Io { path, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
