//! Building a map: fit each entry's distance mapping, encode the descriptors.

use super::encoding::{EncodedDescriptors, Encoding};
use super::file::{GeodeticOrigin, MapBody, MapEntry, MapHeader};
use super::images::EntryImages;
use super::mapping::DistanceMapping;
use crate::bev::{BevImage, BevParams};
use crate::model::Descriptor;

/// Neighbours (in space) of an entry whose distances feed its mapping fit.
pub const FIT_RADIUS_M: f64 = 50.0;
/// Most pairs of the pooled global fit.
const GLOBAL_PAIRS: usize = 20_000;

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
    pub fallbacks: usize,
    /// The global mapping.
    pub global: DistanceMapping,
}

fn distance(a: &Descriptor, b: &Descriptor) -> f64 {
    (a.distance_squared(b) as f64).max(0.0).sqrt()
}

fn planar(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Build the map body; errors when inputs disagree in length, a descriptor is not finite and of
/// unit norm, or no global fit is possible.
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
    let step = ((n * n) / GLOBAL_PAIRS).max(1);
    let pooled: Vec<(f64, f64)> = (0..n * n)
        .step_by(step)
        .filter(|k| k / n != k % n)
        .map(|k| {
            (
                planar(&input.positions[k / n], &input.positions[k % n]),
                distance(&input.descriptors[k / n], &input.descriptors[k % n]),
            )
        })
        .collect();
    let global = DistanceMapping::fit(&pooled).map_err(|e| format!("global distance mapping: {e}"))?;
    let mut fallbacks = 0;
    let mut entries = Vec::with_capacity(n);
    for i in 0..n {
        let pairs: Vec<(f64, f64)> = (0..n)
            .filter(|&j| j != i && planar(&input.positions[i], &input.positions[j]) <= FIT_RADIUS_M)
            .map(|j| {
                (
                    planar(&input.positions[i], &input.positions[j]),
                    distance(&input.descriptors[i], &input.descriptors[j]),
                )
            })
            .collect();
        let (mapping, fallback) = match DistanceMapping::fit(&pairs) {
            Ok(m) => (m, false),
            Err(_) => (global, true),
        };
        fallbacks += usize::from(fallback);
        let [x, y] = input.positions[i];
        let (z, yaw) = input.z_yaw.map_or((None, None), |v| (Some(v[i][0]), Some(v[i][1])));
        entries.push(MapEntry { x, y, z, yaw, mapping, fallback });
    }
    let header = MapHeader {
        model_sha256: input.model_sha256,
        descriptor_dim: dim as u32,
        encoding: input.encoding,
        projection: input.projection.clone(),
        frame: input.frame.clone(),
        origin: input.origin,
        reference_radius_m: input.reference_radius_m,
        fallback_mapping: global,
        built_by: input.built_by.clone(),
    };
    let descriptors = EncodedDescriptors::encode(input.descriptors, input.encoding);
    Ok((MapBody { header, entries, descriptors, images }, BuildReport { fallbacks, global }))
}
