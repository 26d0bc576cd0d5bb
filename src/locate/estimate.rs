//! The paper's position estimator over a loaded map.

use super::trilaterate::{trilaterate, SolveError};
use crate::fix::{Fix, FixQuality, Match};
use crate::map::{Map, MapQuery};

/// Estimator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateParams {
    /// Largest accepted top-1 feature distance (the loop-closure acceptance threshold).
    pub(crate) accept_feature_distance: f64,
    /// Standard deviation reported for a match-only fix (m).
    pub(crate) match_only_sigma_m: f64,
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
    let v = params.match_only_sigma_m.powi(2);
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
    Ok(Fix {
        position: solution.position,
        covariance: solution.covariance,
        yaw_rad: None,
        yaw_variance: None,
        quality: FixQuality::Estimated,
        matched,
        track: None,
    })
}
