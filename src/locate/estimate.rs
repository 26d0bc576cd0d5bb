//! The paper's position estimator over a loaded map.

use super::trilaterate::{trilaterate, SolveError};
use crate::fix::{Fix, FixQuality, Match};
use crate::map::{Map, MapQuery};

/// Entries whose feature distance to a scan is at most this factor times the top match's are the
/// top match's look-alikes: a fix that rests on the top match is as uncertain as the farthest of them
/// is from it (docs/map.md, "The estimator").
pub const LOOK_ALIKE_FACTOR: f64 = 1.2;

/// Estimator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateParams {
    /// Largest accepted top-1 feature distance (the loop-closure acceptance threshold).
    pub accept_feature_distance: f64,
    /// Standard deviation of a match-only fix without look-alikes (m).
    pub match_only_sigma_m: f64,
}

impl EstimateParams {
    /// Defaults for a map: accept every match; a match-only fix is as uncertain as the map's
    /// reference radius.
    pub fn for_map(map: &Map) -> Self {
        EstimateParams { accept_feature_distance: f64::INFINITY, match_only_sigma_m: map.reference_radius_m() }
    }
}

/// Why there is no fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoFix {
    /// The best match is too far in feature space: the place is not recognised.
    #[error("not recognised: top-1 feature distance {0:.3} above the acceptance threshold")]
    NotRecognised(f64),
    /// The query descriptor does not fit the map.
    #[error("query descriptor has {got} values, the map {want}")]
    WrongDescriptor {
        /// Query length.
        got: usize,
        /// Map length.
        want: usize,
    },
    /// Registration failed and the top-1 feature distance is above the threshold for a position
    /// without registration.
    #[error("not registered, and top-1 feature distance {0:.3} too far for a position without registration")]
    Unregistered(f64),
    /// Trilateration failed.
    #[error("position solver failed: {0}")]
    Solver(SolveError),
}

/// One reference of a query: a map entry near the top match and the geometric distance recovered
/// from its feature distance to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Map entry index.
    pub(crate) entry: usize,
    /// Its planar position.
    pub(crate) position: [f64; 2],
    /// Recovered geometric distance to the query (m).
    pub(crate) distance_m: f64,
    /// True when the feature distance saturated the entry's mapping.
    pub(crate) clamped: bool,
}

/// Work buffers of the estimator, sized for a map once so that estimating allocates nothing.
#[derive(Debug, Default)]
pub struct Scratch {
    distances: Vec<f32>,
    query: MapQuery,
    observations: Vec<([f64; 2], f64)>,
}

impl Scratch {
    /// Buffers for `map` (its entry count and largest neighbourhood).
    pub fn for_map(map: &Map) -> Self {
        Scratch {
            distances: Vec::with_capacity(map.entries().len()),
            query: MapQuery::for_map(map),
            observations: Vec::with_capacity(map.max_neighbours()),
        }
    }

    /// Squared feature distances of the last query to every entry.
    pub(crate) fn distances(&self) -> &[f32] {
        &self.distances
    }
}

fn reference(map: &Map, k: usize, distances_squared: &[f32]) -> Reference {
    let e = &map.entries()[k];
    let r = e.mapping.geometric_distance((distances_squared[k] as f64).max(0.0).sqrt());
    Reference { entry: k, position: [e.x, e.y], distance_m: r.distance_m, clamped: r.clamped }
}

/// The references of a query whose squared feature distances to every entry are `distances_squared`:
/// the `top` entry and every entry within the map's reference radius of it, with their recovered distances.
pub fn references(map: &Map, top: usize, distances_squared: &[f32]) -> Vec<Reference> {
    map.neighbours(top).iter().map(|&k| reference(map, k as usize, distances_squared)).collect()
}

/// The largest planar distance from entry `top` to an entry whose feature distance is at most
/// [`LOOK_ALIKE_FACTOR`] times `top_d` (`distances_squared`: the query's to every entry).
fn look_alike_m(map: &Map, top: usize, top_d: f64, distances_squared: &[f32]) -> f64 {
    let within = (top_d * LOOK_ALIKE_FACTOR).powi(2) as f32;
    let entries = map.entries();
    let (x, y) = (entries[top].x, entries[top].y);
    distances_squared
        .iter()
        .zip(entries)
        .filter(|(d, _)| **d <= within)
        .map(|(_, e)| (e.x - x).hypot(e.y - y))
        .fold(0.0, f64::max)
}

/// Estimate the position of a query descriptor; `scratch` is reused between calls.
pub fn estimate(map: &Map, query: &[f32], params: &EstimateParams, scratch: &mut Scratch) -> Result<Fix, NoFix> {
    let (top, top_d) = retrieve(map, query, scratch)?;
    locate(map, top, top_d, params, scratch)
}

/// Retrieval: the squared feature distances to every entry into `scratch`, and the top-1 entry with
/// its feature distance.
pub fn retrieve(map: &Map, query: &[f32], scratch: &mut Scratch) -> Result<(usize, f64), NoFix> {
    let want = map.header().descriptor_dim as usize;
    if query.len() != want {
        return Err(NoFix::WrongDescriptor { got: query.len(), want });
    }
    map.distances_squared(query, &mut scratch.query, &mut scratch.distances);
    let (top, top_d2) = scratch
        .distances
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, d)| (i, *d as f64))
        .expect("a map has entries");
    Ok((top, top_d2.max(0.0).sqrt()))
}

/// The position from a retrieval: acceptance, references, trilateration (see the module docs).
pub fn locate(map: &Map, top: usize, top_d: f64, params: &EstimateParams, scratch: &mut Scratch) -> Result<Fix, NoFix> {
    if top_d > params.accept_feature_distance {
        return Err(NoFix::NotRecognised(top_d));
    }
    let entries = map.entries();
    let start = [entries[top].x, entries[top].y];
    let mut clamped = 0;
    scratch.observations.clear();
    for &k in map.neighbours(top) {
        let r = reference(map, k as usize, &scratch.distances);
        clamped += usize::from(r.clamped);
        scratch.observations.push((r.position, r.distance_m));
    }
    let observations = &scratch.observations;
    // Variance on each axis for the chance that the scan is at a look-alike of the top match.
    let look_alike = look_alike_m(map, top, top_d, &scratch.distances).powi(2);
    let v = params.match_only_sigma_m.powi(2) + look_alike;
    let matched = Some(Match {
        registration_score: None,
        top_entry: top,
        top_feature_distance: top_d,
        references: observations.len(),
        clamped,
    });
    let match_only = Fix {
        position: start,
        covariance: [[v, 0.0], [0.0, v]],
        yaw_rad: None,
        yaw_variance: None,
        quality: FixQuality::MatchOnly,
        matched,
        track: None,
    };
    if observations.len() < 3 {
        return Ok(match_only);
    }
    let solution = trilaterate(observations, start).map_err(NoFix::Solver)?;
    let moved = ((solution.position[0] - start[0]).powi(2) + (solution.position[1] - start[1]).powi(2)).sqrt();
    if moved > map.reference_radius_m() {
        // The references all lie within eps of the top match, and so must the query if the match is
        // right: a solution further away says the recovered distances are not consistent.
        return Ok(match_only);
    }
    let [[xx, xy], [yx, yy]] = solution.covariance;
    Ok(Fix {
        position: solution.position,
        covariance: [[xx + look_alike, xy], [yx, yy + look_alike]],
        yaw_rad: None,
        yaw_variance: None,
        quality: FixQuality::Estimated,
        matched,
        track: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bev::BevImage;
    use crate::map::{build_map, BuildInput, Encoding};
    use crate::model::Descriptor;

    /// A street of 30 entries 1 m apart whose descriptors turn with the distance along it; with
    /// `repeated`, 30 more 200 m further on with the same descriptors (a street that looks the same).
    fn street(repeated: bool, reference_radius_m: f64) -> Map {
        let look = |i: usize| {
            let a = i as f32 * 0.08;
            let mut v = vec![a.cos(), a.sin(), 0.2 * (i as f32 * 0.7).sin(), 0.2 * (i as f32 * 1.3).cos()];
            v.resize(16, 0.05);
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            Descriptor::from_values(v.iter().map(|x| x / n).collect())
        };
        let positions: Vec<[f64; 2]> = (0..60).map(|i| [(i % 30) as f64 + 200.0 * (i / 30) as f64, 0.0]).collect();
        let second = if repeated { 0 } else { 60 };
        let descriptors: Vec<Descriptor> = (0..60).map(|i| look(if i < 30 { i } else { i - 30 + second })).collect();
        let images: Vec<BevImage> = (0..positions.len())
            .map(|i| {
                let mut image = BevImage::zeros(31, 31);
                image.pixels_mut()[i * 37 % 961] = 200;
                image
            })
            .collect();
        let input = BuildInput {
            positions: &positions,
            z_yaw: None,
            descriptors: &descriptors,
            images: &images,
            encoding: Encoding::F32,
            dims: None,
            model_sha256: [1; 32],
            projection: None,
            frame: "test".into(),
            origin: None,
            reference_radius_m,
            built_by: "locate::estimate tests".into(),
        };
        let (body, _) = build_map(&input).unwrap();
        Map::from_body(body, 0, "street").unwrap()
    }

    /// Squared Mahalanobis distance of `truth` from the fix.
    fn sigmas_squared(fix: &Fix, truth: [f64; 2]) -> f64 {
        let [[a, b], [_, d]] = fix.covariance;
        let (x, y) = (fix.position[0] - truth[0], fix.position[1] - truth[1]);
        (d * x * x - 2.0 * b * x * y + a * y * y) / (a * d - b * b)
    }

    /// A scan on the repeated street matches the first one equally well: its fix (trilaterated with a
    /// 5 m reference radius, match-only with 0.5 m) is 200 m off, and its covariance says so. On a
    /// street without a look-alike it stays the estimator's.
    #[test]
    fn a_fix_is_as_uncertain_as_the_farthest_look_alike_of_its_match() {
        for (radius, quality) in [(5.0, FixQuality::Estimated), (0.5, FixQuality::MatchOnly)] {
            let map = street(true, radius);
            let mut values = map.descriptors().decode(12, 16).values().to_vec();
            values[5] += 0.02;
            let n = values.iter().map(|x| x * x).sum::<f32>().sqrt();
            let query: Vec<f32> = values.iter().map(|x| x / n).collect();
            let fix = estimate(&map, &query, &EstimateParams::for_map(&map), &mut Scratch::for_map(&map)).unwrap();
            let sigmas = sigmas_squared(&fix, [212.0, 0.0]).sqrt();
            // Along the street: the axis of the look-alike (across it a line of references leaves
            // the trilateration unsure anyway).
            let along = |fix: &Fix| fix.covariance[0][0].sqrt();
            println!("repeated street: {fix:?}, {:.1} m along it, {sigmas:.2} sigmas off", along(&fix));
            assert!(fix.quality == quality && fix.position[0] < 30.0, "{fix:?}");
            assert!(sigmas <= 3.0, "{sigmas:.1} sigmas off: {fix:?}");
            let map = street(false, radius);
            let fix = estimate(&map, &query, &EstimateParams::for_map(&map), &mut Scratch::for_map(&map)).unwrap();
            println!("one street: {fix:?}, {:.2} m along it", along(&fix));
            assert!(fix.quality == quality && along(&fix) <= radius, "{fix:?}");
        }
    }
}
