//! The map entries' BEV images, for registration: each stored as its non-zero cells, a run of zero
//! cells (LEB128) before each non-zero value (one byte), in row-major order. A KITTI image (151 x 151,
//! about 1,300-2,500 occupied cells) takes about 2-5 kB instead of 22.8 kB.

use serde::{Deserialize, Serialize};

use crate::bev::BevImage;

/// The BEV images of all entries, one encoded stream each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EntryImages {
    side: u32,
    /// Byte offset of each entry's stream in `bytes`, plus the end.
    offsets: Vec<u32>,
    bytes: Vec<u8>,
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

impl EntryImages {
    /// Encode square images of one size (`None` when they differ in size or there are none).
    pub fn encode<'a>(images: impl IntoIterator<Item = &'a BevImage>) -> Option<Self> {
        let mut images = images.into_iter().peekable();
        let side = images.peek()?.height();
        let mut offsets = vec![0];
        let mut bytes = Vec::new();
        for image in images {
            if image.height() != side || image.width() != side {
                return None;
            }
            let mut run = 0u32;
            for &p in image.pixels() {
                if p == 0 {
                    run += 1;
                } else {
                    push_varint(&mut bytes, run);
                    bytes.push(p);
                    run = 0;
                }
            }
            offsets.push(bytes.len() as u32);
        }
        Some(EntryImages { side: side as u32, offsets, bytes })
    }

    /// Image side in cells.
    pub fn side(&self) -> usize {
        self.side as usize
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stored bytes of all images.
    pub fn bytes(&self) -> usize {
        self.bytes.len() + 4 * self.offsets.len()
    }

    /// Decode image `i` into `out`, which must be `side` x `side` (no allocation).
    pub fn decode_into(&self, i: usize, out: &mut BevImage) -> Result<(), ImageStreamError> {
        let side = self.side();
        if out.height() != side || out.width() != side {
            return Err(ImageStreamError::Overrun(side));
        }
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        decode(&self.bytes[a..b], side, out.pixels_mut())
    }

    /// Check that there are `entries` streams and that each decodes within its image.
    pub fn validate(&self, entries: usize) -> Result<(), String> {
        let side = self.side();
        if side == 0 || side > 8193 {
            return Err(format!("entry image side {side}"));
        }
        if self.len() != entries {
            return Err(format!("{} entry images for {entries} entries", self.len()));
        }
        if self.offsets[0] != 0
            || self.offsets.windows(2).any(|w| w[0] > w[1])
            || *self.offsets.last().expect("non-empty") as usize != self.bytes.len()
        {
            return Err("entry image offsets are inconsistent".into());
        }
        let mut scratch = vec![0u8; side * side];
        for i in 0..entries {
            let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
            decode(&self.bytes[a..b], side, &mut scratch).map_err(|e| format!("entry {i} image: {e}"))?;
        }
        Ok(())
    }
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
            enc.decode_into(i, &mut out).unwrap();
            assert_eq!(&out, want, "image {i}");
        }
        assert!(EntryImages::encode(&[BevImage::zeros(3, 3), BevImage::zeros(4, 4)]).is_none());
    }

    #[test]
    fn corrupt_streams_are_errors() {
        let enc = EntryImages::encode(&[image(1, 20)]).unwrap();
        let n = enc.bytes.len();
        let mut long_run = enc.clone();
        long_run.bytes = vec![0xFF, 0xFF, 0xFF, 0x7F, 9];
        long_run.offsets = vec![0, 5];
        assert!(long_run.validate(1).is_err());
        let mut cut = enc.clone();
        cut.bytes.truncate(n - 1);
        cut.offsets = vec![0, (n - 1) as u32];
        assert!(cut.validate(1).is_err());
        let mut zero = enc.clone();
        zero.bytes[1] = 0;
        assert!(zero.validate(1).is_err());
        assert!(enc.validate(2).is_err());
    }
}
