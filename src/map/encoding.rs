//! Compact descriptor encodings of the map and distance computation against them.

use std::borrow::Cow;
use std::io::{self, Read};

use half::f16;

use super::int8_distance::{self, QuantisedQuery};
use crate::model::Descriptor;

/// How the map stores its descriptors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// Full float32: 4 bytes a value.
    F32,
    /// IEEE half precision: 2 bytes a value.
    F16,
    /// Signed 8-bit with one float32 scale per entry: 1 byte a value.
    Int8,
}

impl Encoding {
    /// Parse `f32`, `f16` or `int8`.
    pub(crate) fn parse(s: &str) -> Option<Self> {
        match s {
            "f32" => Some(Encoding::F32),
            "f16" => Some(Encoding::F16),
            "int8" => Some(Encoding::Int8),
            _ => None,
        }
    }

    /// The name `parse` accepts.
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Encoding::F32 => "f32",
            Encoding::F16 => "f16",
            Encoding::Int8 => "int8",
        }
    }
}

/// The descriptors of all entries, encoded, row after row.
#[derive(Debug, Clone, PartialEq)]
pub enum EncodedDescriptors {
    /// Float32 values.
    F32(Vec<f32>),
    /// Half-precision values, two little-endian bytes each (raw bytes keep the file compact).
    F16(Vec<u8>),
    /// Int8 values and one scale per entry (value = code * scale).
    Int8 {
        /// Codes.
        codes: Vec<i8>,
        /// Per-entry scales.
        scales: Vec<f32>,
    },
}

impl EncodedDescriptors {
    /// Encode descriptors of equal length `dim`.
    pub(crate) fn encode(descriptors: &[Descriptor], encoding: Encoding) -> Self {
        let flat = descriptors.iter().flat_map(|d| d.values().iter().copied());
        match encoding {
            Encoding::F32 => EncodedDescriptors::F32(flat.collect()),
            Encoding::F16 => EncodedDescriptors::F16(flat.flat_map(|v| f16::from_f32(v).to_le_bytes()).collect()),
            Encoding::Int8 => {
                let mut codes = Vec::new();
                let mut scales = Vec::with_capacity(descriptors.len());
                for d in descriptors {
                    let peak = d.values().iter().fold(0f32, |m, v| m.max(v.abs()));
                    let scale = if peak > 0.0 { peak / 127.0 } else { 1.0 };
                    scales.push(scale);
                    codes.extend(d.values().iter().map(|v| (v / scale).round().clamp(-127.0, 127.0) as i8));
                }
                EncodedDescriptors::Int8 { codes, scales }
            }
        }
    }

    /// The encoding.
    pub(crate) fn encoding(&self) -> Encoding {
        match self {
            EncodedDescriptors::F32(_) => Encoding::F32,
            EncodedDescriptors::F16(_) => Encoding::F16,
            EncodedDescriptors::Int8 { .. } => Encoding::Int8,
        }
    }

    /// Number of stored values.
    pub(crate) fn values(&self) -> usize {
        match self {
            EncodedDescriptors::F32(v) => v.len(),
            EncodedDescriptors::F16(v) => v.len() / 2,
            EncodedDescriptors::Int8 { codes, .. } => codes.len(),
        }
    }

    /// Bytes the descriptors take in memory (and about as many in the file).
    pub(crate) fn bytes(&self) -> usize {
        match self {
            EncodedDescriptors::F32(v) => v.len() * 4,
            EncodedDescriptors::F16(v) => v.len(),
            EncodedDescriptors::Int8 { codes, scales } => codes.len() + scales.len() * 4,
        }
    }

    /// True when the layout holds `entries` descriptors of `dim` values and every value is finite.
    pub(crate) fn is_consistent(&self, entries: usize, dim: usize) -> bool {
        let sized = self.values() == entries * dim;
        match self {
            EncodedDescriptors::F32(v) => sized && v.iter().all(|x| x.is_finite()),
            EncodedDescriptors::F16(v) => sized && v.len() % 2 == 0 && halves(v).all(f32::is_finite),
            EncodedDescriptors::Int8 { scales, .. } => {
                sized && scales.len() == entries && scales.iter().all(|s| s.is_finite() && *s > 0.0)
            }
        }
    }

    /// Squared Euclidean distance from `query` to every entry, written into `out` (resized once);
    /// `quantised` is the int8 kernel's reusable copy of the query.
    pub(crate) fn distances_squared(&self, query: &[f32], quantised: &mut QuantisedQuery, out: &mut Vec<f32>) {
        let dim = query.len();
        let entries = self.values().checked_div(dim).unwrap_or(0);
        out.resize(entries, 0.0);
        match self {
            EncodedDescriptors::F32(v) => {
                for (slot, row) in out.iter_mut().zip(v.chunks_exact(dim)) {
                    *slot = squared(query, row, |x| x);
                }
            }
            EncodedDescriptors::F16(v) => {
                for (slot, row) in out.iter_mut().zip(v.chunks_exact(dim * 2)) {
                    *slot = squared(query, row.as_chunks::<2>().0, |b| f16::from_le_bytes(b).to_f32());
                }
            }
            EncodedDescriptors::Int8 { codes, scales } => {
                quantised.set(query);
                int8_distance::distances_squared(quantised, codes, scales, out);
            }
        }
    }

    /// Bytes a value takes in the file.
    pub(crate) fn value_bytes(encoding: Encoding) -> usize {
        match encoding {
            Encoding::F32 => 4,
            Encoding::F16 => 2,
            Encoding::Int8 => 1,
        }
    }

    /// The values as the file stores them (little-endian), and the per-entry scales (int8).
    pub(super) fn raw(&self) -> (Cow<'_, [u8]>, &[f32]) {
        match self {
            EncodedDescriptors::F32(v) => (Cow::Owned(v.iter().flat_map(|x| x.to_le_bytes()).collect()), &[]),
            EncodedDescriptors::F16(v) => (Cow::Borrowed(v), &[]),
            EncodedDescriptors::Int8 { codes, scales } => (Cow::Borrowed(bytemuck::cast_slice(codes)), scales),
        }
    }

    /// Read `values` values of `encoding` as [`EncodedDescriptors::raw`] wrote them (int8 codes go
    /// straight into their buffer).
    pub(super) fn read_raw(
        encoding: Encoding,
        values: usize,
        scales: Vec<f32>,
        reader: &mut impl Read,
    ) -> io::Result<Self> {
        Ok(match encoding {
            Encoding::Int8 => {
                let mut codes = vec![0i8; values];
                reader.read_exact(bytemuck::cast_slice_mut(&mut codes))?;
                EncodedDescriptors::Int8 { codes, scales }
            }
            Encoding::F16 => {
                let mut bytes = vec![0u8; values * 2];
                reader.read_exact(&mut bytes)?;
                EncodedDescriptors::F16(bytes)
            }
            Encoding::F32 => {
                let mut bytes = vec![0u8; values * 4];
                reader.read_exact(&mut bytes)?;
                EncodedDescriptors::F32(
                    bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
                )
            }
        })
    }

    /// Decode entry `i` (of length `dim`).
    pub fn decode(&self, i: usize, dim: usize) -> Descriptor {
        let range = i * dim..(i + 1) * dim;
        Descriptor::from_values(match self {
            EncodedDescriptors::F32(v) => v[range].to_vec(),
            EncodedDescriptors::F16(v) => halves(&v[range.start * 2..range.end * 2]).collect(),
            EncodedDescriptors::Int8 { codes, scales } => codes[range].iter().map(|&c| c as f32 * scales[i]).collect(),
        })
    }
}

fn halves(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes.chunks_exact(2).map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32())
}

fn squared<T: Copy>(query: &[f32], row: &[T], decode: impl Fn(T) -> f32) -> f32 {
    let mut acc = [0f32; 8];
    let mut q = query.chunks_exact(8);
    let mut r = row.chunks_exact(8);
    for (qc, rc) in (&mut q).zip(&mut r) {
        for k in 0..8 {
            let d = qc[k] - decode(rc[k]);
            acc[k] += d * d;
        }
    }
    let tail: f32 = q.remainder().iter().zip(r.remainder()).map(|(a, &b)| (a - decode(b)).powi(2)).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodings_preserve_distances_approximately() {
        let a = Descriptor::from_values((0..64).map(|i| ((i * 7 % 13) as f32 - 6.0) / 40.0).collect());
        let b = Descriptor::from_values((0..64).map(|i| ((i * 5 % 11) as f32 - 5.0) / 35.0).collect());
        let exact = a.distance_squared(&b);
        for enc in [Encoding::F32, Encoding::F16, Encoding::Int8] {
            let set = EncodedDescriptors::encode(&[a.clone(), b.clone()], enc);
            assert!(set.is_consistent(2, 64));
            let mut out = Vec::new();
            set.distances_squared(a.values(), &mut QuantisedQuery::default(), &mut out);
            assert!(out[0] < 1e-3, "{enc:?} self distance {}", out[0]);
            assert!((out[1] - exact).abs() < 0.02 * exact, "{enc:?}: {} vs {exact}", out[1]);
        }
    }

    #[test]
    fn inconsistent_layouts_are_detected() {
        let set = EncodedDescriptors::F32(vec![0.0; 10]);
        assert!(!set.is_consistent(2, 4));
        assert!(!EncodedDescriptors::F32(vec![f32::NAN; 4]).is_consistent(1, 4));
        assert!(!EncodedDescriptors::Int8 { codes: vec![0; 4], scales: vec![0.0] }.is_consistent(1, 4));
    }
}
