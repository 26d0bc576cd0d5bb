//! Building a map: fit the optional descriptor projection, fit each entry's distance mapping (on
//! the distances the map will compute), encode the descriptors.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::compress::Compression;
use super::encoding::{EncodedDescriptors, Encoding};
use super::file::{GeodeticOrigin, MapBody, MapEntry, MapHeader};
use super::images::EntryImages;
use super::mapping::{DistanceMapping, FitError, MIN_PAIRS};
use crate::bev::{BevImage, BevParams};
use crate::model::Descriptor;

/// Neighbours (in space) of an entry whose distances feed its mapping fit.
pub(crate) const FIT_RADIUS_M: f64 = 50.0;
/// Most pairs of the pooled global fit.
const GLOBAL_PAIRS: usize = 20_000;
/// Smallest median feature distance between the model's descriptors of the map's entries (over the
/// pooled pairs) a map is built with (docs/map.md, "Descriptor spread").
pub const MIN_SPREAD: f64 = 0.1;

/// What a map is built from.
pub struct BuildInput<'a> {
    /// Planar positions (m), one per descriptor.
    pub positions: &'a [[f64; 2]],
    /// Height and yaw (m, rad) per descriptor, when known.
    pub z_yaw: Option<&'a [[f64; 2]]>,
    /// Descriptors.
    pub descriptors: &'a [Descriptor],
    /// The BEV images the descriptors were computed from (square, one size).
    pub images: &'a [BevImage],
    /// Storage encoding.
    pub encoding: Encoding,
    /// Project the descriptors onto this many principal axes fitted on them (`None`: store them whole).
    pub dims: Option<usize>,
    /// SHA-256 of the model file.
    pub model_sha256: [u8; 32],
    /// The projection of the BEV images (`None`: images of unstated projection).
    pub projection: Option<BevParams>,
    /// Map frame name.
    pub frame: String,
    /// Optional geodetic tie.
    pub origin: Option<GeodeticOrigin>,
    /// Estimator reference radius (m).
    pub reference_radius_m: f64,
    /// Free text recorded in the header.
    pub built_by: String,
}

/// What building found.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildReport {
    /// Entries whose own fit failed and that use the global mapping.
    pub(crate) fallbacks: usize,
    /// The global mapping.
    pub(crate) global: DistanceMapping,
    /// Share of the descriptors' variance the projection keeps (with `dims`).
    pub retained_variance: Option<f32>,
    /// Median feature distance between the entries' descriptors as the model gave them (over the
    /// pooled pairs): at least [`MIN_SPREAD`].
    pub spread: f64,
}

fn planar(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Build the map body; errors when inputs disagree in length, a descriptor is not finite and of
/// unit norm, the descriptors do not spread ([`MIN_SPREAD`]), or no global fit is possible.
pub fn build_map(input: &BuildInput) -> Result<(MapBody, BuildReport), String> {
    let n = input.positions.len();
    if n == 0 || input.descriptors.len() != n {
        return Err(format!("{n} positions for {} descriptors", input.descriptors.len()));
    }
    if input.images.len() != n {
        return Err(format!("{n} positions for {} BEV images", input.images.len()));
    }
    let images = EntryImages::encode(input.images).ok_or("the BEV images are not square images of one size")?;
    if input.z_yaw.is_some_and(|v| v.len() != n) {
        return Err(format!("{n} positions, but heights and yaws for a different count"));
    }
    let dim = input.descriptors[0].values().len();
    if input.descriptors.iter().any(|d| d.values().len() != dim) {
        return Err("descriptors differ in length".into());
    }
    // The model checks what it computes; this also covers descriptors read back from a cache.
    for (i, d) in input.descriptors.iter().enumerate() {
        d.check_unit()
            .map_err(|fault| format!("descriptor {i} is not a valid descriptor ({fault}): no map written"))?;
    }
    let spread = spread(input.descriptors)?;
    let compression = match input.dims {
        Some(dims) => {
            Some(Compression::fit(input.descriptors, dims).map_err(|e| format!("descriptor projection: {e}"))?)
        }
        None => None,
    };
    let projected: Vec<Descriptor>;
    let mut residuals = Vec::new();
    let stored = match &compression {
        Some(c) => {
            (projected, residuals) = input.descriptors.iter().map(|d| c.project_descriptor(d)).unzip();
            &projected[..]
        }
        None => input.descriptors,
    };
    let (mappings, global) = fit_mappings(input.positions, stored, &residuals)?;
    let fallbacks = mappings.iter().filter(|(_, fallback)| *fallback).count();
    let entries = mappings
        .into_iter()
        .enumerate()
        .map(|(i, (mapping, fallback))| {
            let [x, y] = input.positions[i];
            let (z, yaw) = input.z_yaw.map_or((None, None), |v| (Some(v[i][0]), Some(v[i][1])));
            MapEntry { x, y, z, yaw, mapping, fallback }
        })
        .collect();
    let descriptors = EncodedDescriptors::encode(stored, input.encoding);
    let retained_variance = compression.as_ref().map(|c| c.retained_variance);
    let header = MapHeader {
        model_sha256: input.model_sha256,
        descriptor_dim: dim as u32,
        encoding: input.encoding,
        compression,
        projection: input.projection.clone(),
        frame: input.frame.clone(),
        origin: input.origin,
        reference_radius_m: input.reference_radius_m,
        fallback_mapping: global,
        built_by: input.built_by.clone(),
    };
    Ok((
        MapBody { header, entries, descriptors, residuals, images },
        BuildReport { fallbacks, global, retained_variance, spread },
    ))
}

/// Each entry's distance mapping, fitted to its pairs with the entries within [`FIT_RADIUS_M`] (the
/// global fit, flagged `true`, where that fails), and the global fit of pooled pairs. `stored` and
/// `residuals`: the descriptors as the map stores them (projected, with their residuals, when it
/// projects; no residuals otherwise), so the fit sees the distances the map computes.
pub(super) fn fit_mappings(
    positions: &[[f64; 2]],
    stored: &[Descriptor],
    residuals: &[f32],
) -> Result<(Vec<(DistanceMapping, bool)>, DistanceMapping), String> {
    let n = positions.len();
    let residual = |i: usize| residuals.get(i).copied().unwrap_or(0.0) as f64;
    let distance = |i: usize, j: usize| {
        ((stored[i].distance_squared(&stored[j]) as f64).max(0.0) + residual(i) + residual(j)).sqrt()
    };
    let pooled: Vec<(f64, f64)> =
        pooled_pairs(n).map(|(i, j)| (planar(&positions[i], &positions[j]), distance(i, j))).collect();
    let global = DistanceMapping::fit(&pooled).map_err(|e| format!("global distance mapping: {e}"))?;
    let tree =
        ImmutableKdTree::<f64, 2>::new_from_slice(positions).map_err(|e| format!("cannot index the positions: {e}"))?;
    let mappings = (0..n)
        .map(|i| {
            let near = tree.query(&positions[i]).within::<SquaredEuclidean<f64>>(FIT_RADIUS_M * FIT_RADIUS_M).execute();
            let mut near: Vec<usize> = near.iter().map(|r| r.item as usize).filter(|&j| j != i).collect();
            // In entry order: the fit sees its pairs in a reproducible order.
            near.sort_unstable();
            let pairs: Vec<(f64, f64)> =
                near.into_iter().map(|j| (planar(&positions[i], &positions[j]), distance(i, j))).collect();
            match DistanceMapping::fit(&pairs) {
                Ok(m) => (m, false),
                Err(_) => (global, true),
            }
        })
        .collect();
    Ok((mappings, global))
}

/// The pairs of distinct entries the global fit pools: at most about [`GLOBAL_PAIRS`], spread evenly
/// over all of them.
fn pooled_pairs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    let step = ((n * n) / GLOBAL_PAIRS).max(1);
    (0..n * n).step_by(step).map(move |k| (k / n, k % n)).filter(|(i, j)| i != j)
}

/// The median feature distance of the model's descriptors over the pooled pairs, or why it is
/// below [`MIN_SPREAD`].
fn spread(descriptors: &[Descriptor]) -> Result<f64, String> {
    let mut feature: Vec<f64> = pooled_pairs(descriptors.len())
        .map(|(i, j)| (descriptors[i].distance_squared(&descriptors[j]) as f64).max(0.0).sqrt())
        .collect();
    if feature.len() < MIN_PAIRS {
        return Err(format!("global distance mapping: {}", FitError::TooFewPairs(feature.len())));
    }
    feature.sort_by(f64::total_cmp);
    let at = |q: f64| feature[(q * (feature.len() - 1) as f64).round() as usize];
    let (median, p90) = (at(0.5), at(0.9));
    if median >= MIN_SPREAD {
        return Ok(median);
    }
    Err(format!(
        "the descriptors do not spread: the median feature distance between map entries is {median:.4} (90th \
         percentile {p90:.4}, {} pairs), at least {MIN_SPREAD} is needed (docs/map.md, \"Descriptor spread\"): \
         the model gives nearly the same descriptor for every scan, so no place can be told from another; no map \
         written",
        feature.len()
    ))
}
