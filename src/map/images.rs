//! The map entries' BEV images, for registration: each stored as its non-zero cells, a run of zero
//! cells (LEB128) before each non-zero value (one byte), in row-major order. A KITTI image (151 x 151,
//! about 1,300-2,500 occupied cells) takes about 2-5 kB instead of 22.8 kB.
//!
//! A map loaded from a file keeps its images in the file and reads one when it is registered
//! against, so a large map's images are not resident ([`EntryImages::decode_into`]).

use std::fs::File;
use std::io;
use std::os::unix::fs::FileExt;
use std::sync::Arc;

use crate::bev::BevImage;

/// The BEV images of all entries, one encoded stream each.
#[derive(Debug, Clone)]
pub struct EntryImages {
    side: u32,
    /// Byte offset of each entry's stream, plus the end.
    offsets: Vec<u64>,
    store: Store,
}

/// Where the streams are.
#[derive(Debug, Clone)]
enum Store {
    /// In memory (a map being built, or parsed from bytes).
    Memory(Vec<u8>),
    /// In a map file, from byte `start` on (checked when the map was loaded).
    File { file: Arc<File>, start: u64 },
}

impl PartialEq for EntryImages {
    /// Equal sizes and offsets, and equal bytes when both are in memory (images still in a file are
    /// not compared: decode them to compare).
    fn eq(&self, other: &Self) -> bool {
        let bytes = match (&self.store, &other.store) {
            (Store::Memory(a), Store::Memory(b)) => a == b,
            _ => false,
        };
        self.side == other.side && self.offsets == other.offsets && bytes
    }
}

/// Why an image stream cannot be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImageStreamError {
    /// A run of zero cells is cut short or overlong.
    #[error("truncated or overlong zero run")]
    BadRun,
    /// The cells overrun the image.
    #[error("the cells overrun the {0} x {0} image")]
    Overrun(usize),
    /// A stored value is zero (zeros are runs).
    #[error("a stored cell value is zero")]
    ZeroValue,
    /// The map file could not be read.
    #[error("cannot read the map file: {0}")]
    Read(String),
}

fn push_varint(out: &mut Vec<u8>, mut v: u32) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn read_varint(bytes: &[u8], at: &mut usize) -> Result<u32, ImageStreamError> {
    let mut v = 0u32;
    for shift in (0..35).step_by(7) {
        let b = *bytes.get(*at).ok_or(ImageStreamError::BadRun)?;
        *at += 1;
        v |= u32::from(b & 0x7F).checked_shl(shift).ok_or(ImageStreamError::BadRun)?;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err(ImageStreamError::BadRun)
}

/// Decode one stream into `out` (a `side` x `side` image), without allocating.
fn decode(bytes: &[u8], side: usize, out: &mut [u8]) -> Result<(), ImageStreamError> {
    out.fill(0);
    let (mut at, mut cell) = (0usize, 0usize);
    while at < bytes.len() {
        cell += read_varint(bytes, &mut at)? as usize;
        let value = *bytes.get(at).ok_or(ImageStreamError::BadRun)?;
        at += 1;
        if value == 0 {
            return Err(ImageStreamError::ZeroValue);
        }
        *out.get_mut(cell).ok_or(ImageStreamError::Overrun(side))? = value;
        cell += 1;
    }
    Ok(())
}

/// Encodes images one at a time ([`EntryImages::builder`]).
#[derive(Debug)]
pub(crate) struct ImagesBuilder {
    side: usize,
    offsets: Vec<u64>,
    bytes: Vec<u8>,
}

impl ImagesBuilder {
    /// Append one image; false (and nothing appended) when it is not `side` x `side`.
    pub(crate) fn push(&mut self, image: &BevImage) -> bool {
        if image.height() != self.side || image.width() != self.side {
            return false;
        }
        let mut run = 0u32;
        for &p in image.pixels() {
            if p == 0 {
                run += 1;
            } else {
                push_varint(&mut self.bytes, run);
                self.bytes.push(p);
                run = 0;
            }
        }
        self.offsets.push(self.bytes.len() as u64);
        true
    }

    /// The encoded images.
    pub(crate) fn finish(self) -> EntryImages {
        EntryImages { side: self.side as u32, offsets: self.offsets, store: Store::Memory(self.bytes) }
    }
}

impl EntryImages {
    /// An empty set of `side` x `side` images to append to.
    pub(crate) fn builder(side: usize) -> ImagesBuilder {
        ImagesBuilder { side, offsets: vec![0], bytes: Vec::new() }
    }

    /// Encode square images of one size (`None` when they differ in size or there are none).
    pub(crate) fn encode<'a>(images: impl IntoIterator<Item = &'a BevImage>) -> Option<Self> {
        let mut images = images.into_iter().peekable();
        let side = images.peek()?.height();
        let mut builder = EntryImages::builder(side);
        for image in images {
            if !builder.push(image) {
                return None;
            }
        }
        Some(builder.finish())
    }

    /// Images whose streams lie in `bytes` (in memory), as a map file stores them.
    pub(super) fn from_parts(side: u32, offsets: Vec<u64>, bytes: Vec<u8>) -> Self {
        EntryImages { side, offsets, store: Store::Memory(bytes) }
    }

    /// Images whose streams lie in `file` from byte `start` on (checked by the caller).
    pub(super) fn in_file(side: u32, offsets: Vec<u64>, file: Arc<File>, start: u64) -> Self {
        EntryImages { side, offsets, store: Store::File { file, start } }
    }

    /// Offsets of the streams, plus the end.
    pub(super) fn offsets(&self) -> &[u64] {
        &self.offsets
    }

    /// All streams, one after the other (read from the file when they are there).
    pub(super) fn stream_bytes(&self) -> io::Result<std::borrow::Cow<'_, [u8]>> {
        match &self.store {
            Store::Memory(bytes) => Ok(std::borrow::Cow::Borrowed(bytes)),
            Store::File { file, start } => {
                let mut bytes = vec![0u8; self.stream_len() as usize];
                file.read_exact_at(&mut bytes, *start)?;
                Ok(std::borrow::Cow::Owned(bytes))
            }
        }
    }

    fn stream_len(&self) -> u64 {
        self.offsets.last().copied().unwrap_or(0)
    }

    /// Image side in cells.
    pub fn side(&self) -> usize {
        self.side as usize
    }

    /// Number of images.
    pub(crate) fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stored bytes of all images (with their offsets).
    pub(crate) fn bytes(&self) -> usize {
        self.stream_len() as usize + 8 * self.offsets.len()
    }

    /// Bytes of the images held in memory (0 when they stay in the map file).
    pub fn resident_bytes(&self) -> usize {
        match &self.store {
            Store::Memory(b) => b.len() + 8 * self.offsets.len(),
            Store::File { .. } => 8 * self.offsets.len(),
        }
    }

    /// The longest stream: a `scratch` of this capacity lets [`EntryImages::decode_into`] read any
    /// image from a file without allocating.
    pub fn max_stream_len(&self) -> usize {
        self.offsets.windows(2).map(|w| (w[1] - w[0]) as usize).max().unwrap_or(0)
    }

    /// Decode image `i` into `out`, which must be `side` x `side`; `scratch` holds the stream when the
    /// images are in a file (no allocation once it has [`EntryImages::max_stream_len`] capacity).
    pub fn decode_into(&self, i: usize, scratch: &mut Vec<u8>, out: &mut BevImage) -> Result<(), ImageStreamError> {
        let side = self.side();
        if out.height() != side || out.width() != side || i + 1 >= self.offsets.len() {
            return Err(ImageStreamError::Overrun(side));
        }
        let (a, b) = (self.offsets[i], self.offsets[i + 1]);
        match &self.store {
            Store::Memory(bytes) => decode(&bytes[a as usize..b as usize], side, out.pixels_mut()),
            Store::File { file, start } => {
                scratch.clear();
                scratch.resize((b - a) as usize, 0);
                file.read_exact_at(scratch, start + a).map_err(|e| ImageStreamError::Read(e.to_string()))?;
                decode(scratch, side, out.pixels_mut())
            }
        }
    }

    /// Check the sizes and offsets of `entries` streams (not their content: [`check_stream`]).
    fn validate_layout(&self, entries: usize) -> Result<(), String> {
        let side = self.side();
        if side == 0 || side > 8193 {
            return Err(format!("entry image side {side}"));
        }
        if self.len() != entries {
            return Err(format!("{} entry images for {entries} entries", self.len()));
        }
        let stored = match &self.store {
            Store::Memory(b) => Some(b.len() as u64),
            Store::File { .. } => None,
        };
        if self.offsets[0] != 0
            || self.offsets.windows(2).any(|w| w[0] > w[1])
            || stored.is_some_and(|len| len != self.stream_len())
        {
            return Err("entry image offsets are inconsistent".into());
        }
        Ok(())
    }

    /// Check that there are `entries` streams and that each decodes within its image (images in
    /// memory; a file's are checked as it is read).
    pub(crate) fn validate(&self, entries: usize) -> Result<(), String> {
        self.validate_layout(entries)?;
        let Store::Memory(bytes) = &self.store else { return Ok(()) };
        let mut scratch = vec![0u8; self.side() * self.side()];
        for i in 0..entries {
            let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
            check_stream(&bytes[a..b], self.side(), &mut scratch).map_err(|e| format!("entry {i} image: {e}"))?;
        }
        Ok(())
    }
}

/// Check that one stream decodes within a `side` x `side` image (`scratch`: that many cells).
pub(crate) fn check_stream(bytes: &[u8], side: usize, scratch: &mut [u8]) -> Result<(), ImageStreamError> {
    decode(bytes, side, scratch)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(seed: u32, side: usize) -> BevImage {
        let mut s = seed;
        let pixels = (0..side * side)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                if s >> 28 == 0 {
                    (s >> 20) as u8 | 1
                } else {
                    0
                }
            })
            .collect();
        BevImage::from_pixels(side, side, pixels).unwrap()
    }

    #[test]
    fn round_trip_and_size() {
        let images: Vec<BevImage> = (0..5).map(|i| image(i, 151)).collect();
        let mut all = images.clone();
        all.push(BevImage::zeros(151, 151));
        let mut full = BevImage::zeros(151, 151);
        full.pixels_mut().fill(255);
        all.push(full);
        let enc = EntryImages::encode(&all).unwrap();
        println!("{} bytes for {} images", enc.bytes(), all.len());
        enc.validate(all.len()).unwrap();
        let mut out = BevImage::zeros(151, 151);
        for (i, want) in all.iter().enumerate() {
            enc.decode_into(i, &mut Vec::new(), &mut out).unwrap();
            assert_eq!(&out, want, "image {i}");
        }
        assert!(EntryImages::encode(&[BevImage::zeros(3, 3), BevImage::zeros(4, 4)]).is_none());
    }

    #[test]
    fn corrupt_streams_are_errors() {
        let enc = EntryImages::encode(&[image(1, 20)]).unwrap();
        let Store::Memory(bytes) = &enc.store else { unreachable!("built in memory") };
        let n = bytes.len();
        let long_run = EntryImages::from_parts(20, vec![0, 5], vec![0xFF, 0xFF, 0xFF, 0x7F, 9]);
        assert!(long_run.validate(1).is_err());
        let cut = EntryImages::from_parts(20, vec![0, (n - 1) as u64], bytes[..n - 1].to_vec());
        assert!(cut.validate(1).is_err());
        let mut zeroed = bytes.clone();
        zeroed[1] = 0;
        assert!(EntryImages::from_parts(20, vec![0, n as u64], zeroed).validate(1).is_err());
        assert!(EntryImages::from_parts(20, vec![0, n as u64 + 1], bytes.clone()).validate(1).is_err());
        assert!(enc.validate(2).is_err());
        let mut out = BevImage::zeros(20, 20);
        assert!(enc.decode_into(1, &mut Vec::new(), &mut out).is_err(), "no image 1");
    }
}
