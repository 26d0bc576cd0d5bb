//! Synthetic route-shaped maps for benchmarks (`map bench`, `benches/locate.rs`): entries every
//! [`SPACING_M`] along parallel streets, 8192-d unit descriptors that change smoothly along the route
//! (a few shared directions with slowly varying weights, plus noise), sparse BEV images, int8 codes.
//! They measure search time and memory, not accuracy: synthetic entries get one fixed distance
//! mapping instead of a fit.
//!
//! With `like`, the map starts with the entries of a real map (its descriptors, images, header) and
//! the synthetic entries lie [`OFFSET_M`] east of them, so a run on the real map's data still
//! localises while the map has the size asked for.

use rayon::prelude::*;

use super::build::fit_mappings;
use super::compress::Compression;
use super::encoding::{EncodedDescriptors, Encoding};
use super::file::{MapBody, MapEntry, MapHeader};
use super::images::EntryImages;
use super::mapping::DistanceMapping;
use super::Map;
use crate::bev::{BevImage, BevParams};
use crate::model::Descriptor;

/// Distance between consecutive entries (m).
pub(crate) const SPACING_M: f64 = 2.0;
/// Length of one street (m) and the distance between streets.
const STREET_M: f64 = 2000.0;
const BLOCK_M: f64 = 40.0;
/// How far east of a real map's entries the synthetic ones begin (m).
pub(crate) const OFFSET_M: f64 = 10_000.0;
/// Descriptor length of the synthetic descriptors.
pub(crate) const DIM: usize = 8192;
/// Descriptors the projection is fitted on (all of a smaller map).
pub(crate) const FIT_SAMPLE: usize = 2048;
/// Shared directions of the descriptors.
const RANK: usize = 48;
/// Amplitude of the per-visit noise: about 15 % of a descriptor's variance, so two visits of a
/// place are about 0.55 apart (real revisits: 0.3-0.7).
const NOISE: f32 = 0.136;
/// Distance between the knots of their weights along the route (m).
const KNOT_M: f64 = 16.0;
/// Distinct synthetic images (entries take them in turn).
const IMAGES: usize = 64;
/// Occupied cells of a synthetic image (at most: runs leave the image or cross).
const OCCUPIED: usize = 2000;
/// Straight runs of a synthetic image.
const SEGMENTS: usize = 40;
/// Shift (cells) of a query image against its entry's.
const QUERY_SHIFT: usize = 2;

/// What to make.
#[derive(Debug, Clone, Copy)]
pub struct Spec<'a> {
    /// Entries in all (with `like`, its entries included).
    pub entries: usize,
    /// Project onto this many principal axes (`None`: store 8192-d int8).
    pub dims: Option<usize>,
    /// Start from this real map's entries (it must store its descriptors unprojected).
    pub like: Option<&'a MapBody>,
}

/// A query of a synthetic map: the entry it was made from, its descriptor and BEV image.
#[derive(Debug, Clone)]
pub struct Query {
    /// Entry index.
    pub(crate) entry: usize,
    /// Model descriptor (8192-d).
    pub descriptor: Descriptor,
    /// BEV image.
    pub(crate) image: BevImage,
}

fn xorshift(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

fn uniform(state: &mut u64) -> f32 {
    (xorshift(state) >> 40) as f32 / (1u64 << 24) as f32 - 0.5
}

/// Position and heading of synthetic entry `k` (streets back and forth, [`BLOCK_M`] apart).
fn pose(k: usize, east: f64) -> [f64; 3] {
    let per_street = (STREET_M / SPACING_M) as usize;
    let (street, along) = (k / per_street, (k % per_street) as f64 * SPACING_M);
    let y = street as f64 * BLOCK_M;
    if street % 2 == 0 {
        [east + along, y, 0.0]
    } else {
        [east + STREET_M - along, y, std::f64::consts::PI]
    }
}

/// Value of shared direction `r`'s weight at knot `knot`: a hash, so the weights along the route
/// vary smoothly (interpolated between knots) and never repeat.
fn knot_value(r: usize, knot: u64) -> f32 {
    // splitmix64's finaliser: every input bit reaches every output bit.
    let mut z = knot.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (r as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    2.0 * ((z >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
}

/// The shared directions.
fn basis() -> Vec<f32> {
    let mut s = 0x000B_A515_u64;
    (0..RANK * DIM).map(|_| uniform(&mut s)).collect()
}

/// Descriptor of place `k` seen on drive `visit` (the map's is 0): the place's smooth mix of the
/// shared directions plus noise of that visit ([`NOISE`]).
fn descriptor(basis: &[f32], k: usize, visit: u64) -> Descriptor {
    let t = k as f64 * SPACING_M / KNOT_M;
    let (knot, f) = (t.floor() as u64, t.fract() as f32);
    let smooth = f * f * (3.0 - 2.0 * f);
    let weights: [f32; RANK] = std::array::from_fn(|r| {
        let (a, b) = (knot_value(r, knot), knot_value(r, knot + 1));
        (a + (b - a) * smooth) * (1.0 + r as f32 * 0.05)
    });
    let mut s = ((k as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ visit.wrapping_mul(0xD6E8_FEB8_6659_FD93)) | 1;
    let mut v: Vec<f32> = (0..DIM).map(|_| NOISE * uniform(&mut s)).collect();
    for (r, w) in weights.iter().enumerate() {
        for (x, b) in v.iter_mut().zip(&basis[r * DIM..(r + 1) * DIM]) {
            *x += w * b * 0.08;
        }
    }
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    Descriptor::from_values(v.into_iter().map(|x| x / n).collect())
}

/// Synthetic scene `i`: [`SEGMENTS`] straight runs of occupied cells (walls and kerbs), about
/// [`OCCUPIED`] cells in all.
fn image(i: usize, side: usize) -> BevImage {
    let mut s = (i as u64 + 7).wrapping_mul(0xA24B_AED4_963E_E407) | 1;
    let mut out = BevImage::zeros(side, side);
    let length = OCCUPIED / SEGMENTS;
    for _ in 0..SEGMENTS {
        let (r0, c0) = ((xorshift(&mut s) % side as u64) as f64, (xorshift(&mut s) % side as u64) as f64);
        let angle = (xorshift(&mut s) % 360) as f64 * std::f64::consts::PI / 180.0;
        for step in 0..length {
            let (r, c) = (r0 + step as f64 * angle.sin(), c0 + step as f64 * angle.cos());
            if r >= 0.0 && c >= 0.0 && (r as usize) < side && (c as usize) < side {
                out.pixels_mut()[r as usize * side + c as usize] = (xorshift(&mut s) % 200 + 56) as u8;
            }
        }
    }
    out
}

/// Make the map.
pub fn make(spec: &Spec) -> Result<MapBody, String> {
    let real = spec.like.map_or(0, |b| b.entries.len());
    if let Some(like) = spec.like {
        if like.header.compression.is_some() || like.header.descriptor_dim as usize != DIM {
            return Err("--like needs a map of unprojected 8192-d descriptors".into());
        }
    }
    if spec.entries <= real {
        return Err(format!("{} entries asked, the real map has {real} already", spec.entries));
    }
    let synthetic = spec.entries - real;
    let side = spec.like.map_or(BevParams::kitti_published_images().side(), |b| b.images.side());
    let basis = basis();
    let real_descriptors: Vec<Descriptor> =
        spec.like.map(|b| (0..real).map(|i| b.descriptors.decode(i, DIM)).collect()).unwrap_or_default();
    let compression = match spec.dims {
        Some(dims) => {
            let want = FIT_SAMPLE.min(spec.entries).saturating_sub(real_descriptors.len());
            let stride = (synthetic / want.max(1)).max(1);
            let mut sample = real_descriptors.clone();
            sample.extend((0..synthetic).step_by(stride).take(want).map(|k| descriptor(&basis, k, 0)));
            Some(Compression::fit(&sample, dims).map_err(|e| e.to_string())?)
        }
        None => None,
    };
    let store = |d: &Descriptor| compression.as_ref().map_or_else(|| (d.clone(), 0.0), |c| c.project_descriptor(d));
    let mut residuals = Vec::new();
    let mut entries = Vec::with_capacity(spec.entries);
    let mut codes = Vec::new();
    let mut scales = Vec::with_capacity(spec.entries);
    let mut append = |set: &[Descriptor]| match EncodedDescriptors::encode(set, Encoding::Int8) {
        EncodedDescriptors::Int8 { codes: c, scales: s } => {
            codes.extend_from_slice(&c);
            scales.extend_from_slice(&s);
        }
        _ => unreachable!("int8 encoding"),
    };
    let mut images = EntryImages::builder(side);
    let mut scratch = Vec::new();
    let mut decoded = BevImage::zeros(side, side);
    if let Some(like) = spec.like {
        let (stored, r): (Vec<Descriptor>, Vec<f32>) = real_descriptors.iter().map(store).unzip();
        let positions: Vec<[f64; 2]> = like.entries.iter().map(|e| [e.x, e.y]).collect();
        let refit = if compression.is_some() { Some(fit_mappings(&positions, &stored, &r)?.0) } else { None };
        residuals.extend(r);
        for (i, e) in like.entries.iter().enumerate() {
            let (mapping, fallback) = refit.as_ref().map_or((e.mapping, e.fallback), |m| m[i]);
            entries.push(MapEntry { mapping, fallback, ..*e });
            like.images.decode_into(i, &mut scratch, &mut decoded).map_err(|e| format!("entry {i} image: {e}"))?;
            images.push(&decoded);
        }
        append(&stored);
    }
    let mapping = DistanceMapping { alpha: 1.2, beta: 2.0, gamma: 1.0 };
    let east = if spec.like.is_some() { OFFSET_M } else { 0.0 };
    // With a real map, the synthetic entries reuse its images (registration then costs what it
    // costs on real scenes); otherwise they take synthetic street scenes.
    let pool: Vec<BevImage> = match spec.like {
        Some(like) => (0..IMAGES.min(real))
            .map(|i| {
                let mut out = BevImage::zeros(side, side);
                like.images.decode_into(i * real / IMAGES.min(real), &mut scratch, &mut out).map(|()| out)
            })
            .collect::<Result<_, _>>()
            .map_err(|e| format!("a real entry's image: {e}"))?,
        None => (0..IMAGES).map(|i| image(i, side)).collect(),
    };
    const CHUNK: usize = 4096;
    for start in (0..synthetic).step_by(CHUNK) {
        let (chunk, r): (Vec<Descriptor>, Vec<f32>) =
            (start..(start + CHUNK).min(synthetic)).into_par_iter().map(|k| store(&descriptor(&basis, k, 0))).unzip();
        append(&chunk);
        residuals.extend(r);
    }
    for k in 0..synthetic {
        let [x, y, yaw] = pose(k, east);
        entries.push(MapEntry { x, y, z: None, yaw: Some(yaw), mapping, fallback: false });
        images.push(&pool[k % pool.len()]);
    }
    let header = match spec.like {
        Some(like) => MapHeader {
            compression,
            built_by: format!("{} + {synthetic} synthetic entries (map bench)", like.header.built_by),
            ..like.header.clone()
        },
        None => MapHeader {
            model_sha256: [0; 32],
            descriptor_dim: DIM as u32,
            encoding: Encoding::Int8,
            compression,
            projection: Some(BevParams::kitti_published_images()),
            frame: "synthetic".into(),
            origin: None,
            reference_radius_m: 5.0,
            fallback_mapping: mapping,
            built_by: format!("bevplace-edge map bench: {synthetic} synthetic entries"),
        },
    };
    // Residuals belong to a projection: an unprojected map has none.
    if header.compression.is_none() {
        residuals.clear();
    }
    Ok(MapBody {
        header,
        entries,
        descriptors: EncodedDescriptors::Int8 { codes, scales },
        residuals,
        images: images.finish(),
    })
}

/// `n` queries of a map [`make`] made (`real`: the entries it took from `like`), spread over its
/// synthetic entries: each entry's descriptor with noise, and its stored image shifted right by
/// [`QUERY_SHIFT`] cells.
pub fn queries(map: &Map, real: usize, n: usize) -> Result<Vec<Query>, String> {
    let synthetic = map.entries().len().saturating_sub(real);
    if synthetic == 0 {
        return Ok(Vec::new());
    }
    let (basis, side) = (basis(), map.images().side());
    let (mut stored, mut scratch) = (BevImage::zeros(side, side), Vec::new());
    (0..n)
        .map(|q| {
            let k = ((2 * q + 1) * synthetic / (2 * n)).min(synthetic - 1);
            map.images().decode_into(real + k, &mut scratch, &mut stored).map_err(|e| format!("entry image: {e}"))?;
            let mut image = BevImage::zeros(side, side);
            for (row, out) in stored.pixels().chunks_exact(side).zip(image.pixels_mut().chunks_exact_mut(side)) {
                out[QUERY_SHIFT..].copy_from_slice(&row[..side - QUERY_SHIFT]);
            }
            Ok(Query { entry: real + k, descriptor: descriptor(&basis, k, 1), image })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_map_is_valid_and_its_queries_retrieve_their_entries() {
        for dims in [None, Some(32)] {
            let body = make(&Spec { entries: 300, dims, like: None }).unwrap();
            body.validate().unwrap();
            assert_eq!(body.entries.len(), 300);
            assert_eq!(body.header.stored_dim(), dims.unwrap_or(DIM));
            let map = Map::from_body(body, 0, "synthetic").unwrap();
            let mut buffers = crate::map::MapQuery::for_map(&map);
            let mut out = Vec::new();
            let queries = queries(&map, 0, 4).unwrap();
            assert_eq!(queries.len(), 4);
            for q in &queries {
                map.distances_squared(q.descriptor.values(), &mut buffers, &mut out);
                let best = out.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
                let [x, y] = [map.entries()[best].x, map.entries()[best].y];
                let truth = &map.entries()[q.entry];
                assert!((x - truth.x).hypot(y - truth.y) <= 10.0, "{dims:?}: query of {} found {best}", q.entry);
            }
        }
    }
}
