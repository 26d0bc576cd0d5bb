//! The prebuilt map: entries with positions, descriptors and distance mappings, in one checked file.

mod build;
mod compress;
mod encoding;
mod file;
mod images;
pub(crate) mod int8_distance;
mod mapping;
pub mod synthetic;
mod wire;

pub use build::{build_map, BuildInput, BuildReport, MIN_SPREAD};
pub use compress::{CompressError, Compression, DEFAULT_DIMS};
pub use encoding::{EncodedDescriptors, Encoding};
pub use file::{hex, GeodeticOrigin, MapBody, MapEntry, MapError, MapHeader, PendingMap, FORMAT_VERSION, MAGIC};
pub(crate) use images::EntryImages;
pub(crate) use int8_distance::QuantisedQuery;
pub use mapping::{DistanceMapping, FitError, Recovered};

use std::path::Path;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::bev::{describe_projection, BevParams};

/// A loaded, validated map with its spatial index.
pub struct Map {
    body: MapBody,
    tree: ImmutableKdTree<f64, 2>,
    file_bytes: u64,
    neighbourhoods: Neighbourhoods,
}

/// For every entry, the entries within the map's reference radius of it (itself included), computed
/// once so that the estimator finds a match's references without allocating.
struct Neighbourhoods {
    offsets: Vec<u32>,
    items: Vec<u32>,
}

impl Map {
    /// Load `path`; with `model_sha256`, refuse a map built with another model.
    pub fn load(path: &Path, model_sha256: Option<&[u8; 32]>) -> Result<Self, MapError> {
        let body = MapBody::read(path)?;
        if let Some(want) = model_sha256 {
            if &body.header.model_sha256 != want {
                return Err(MapError::ModelMismatch {
                    path: path.display().to_string(),
                    map: hex(&body.header.model_sha256),
                    model: hex(want),
                });
            }
        }
        let file_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        Map::from_body(body, file_bytes, &path.display().to_string())
    }

    /// Index an already validated body.
    pub fn from_body(body: MapBody, file_bytes: u64, name: &str) -> Result<Self, MapError> {
        body.validate().map_err(|reason| MapError::Invalid { path: name.to_string(), reason })?;
        if body.entries.is_empty() {
            return Err(MapError::Invalid { path: name.to_string(), reason: "the map has no entries".into() });
        }
        let points: Vec<[f64; 2]> = body.entries.iter().map(|e| [e.x, e.y]).collect();
        let tree = ImmutableKdTree::new_from_slice(&points).map_err(|e| MapError::Invalid {
            path: name.to_string(),
            reason: format!("cannot index positions: {e}"),
        })?;
        let mut map =
            Map { body, tree, file_bytes, neighbourhoods: Neighbourhoods { offsets: vec![0], items: Vec::new() } };
        let radius_m = map.reference_radius_m();
        let mut offsets = Vec::with_capacity(map.body.entries.len() + 1);
        let mut items = Vec::new();
        offsets.push(0);
        for e in &map.body.entries {
            items.extend(map.within([e.x, e.y], radius_m).into_iter().map(|i| i as u32));
            offsets.push(items.len() as u32);
        }
        map.neighbourhoods = Neighbourhoods { offsets, items };
        Ok(map)
    }

    /// The estimator's reference radius (m), the one setting of it: chosen at `map build`.
    pub(crate) fn reference_radius_m(&self) -> f64 {
        self.body.header.reference_radius_m
    }

    /// Refuse a configured projection that differs from the one the map's images were made with
    /// (a map of images of unstated projection is refused too: nothing can vouch for it).
    pub fn check_projection(&self, configured: &BevParams, name: &str) -> Result<(), MapError> {
        match &self.body.header.projection {
            Some(p) if p.same_projection(configured) => Ok(()),
            recorded => Err(MapError::ProjectionMismatch {
                path: name.to_string(),
                map: recorded.as_ref().map_or("images of unstated projection".into(), describe_projection),
                config: describe_projection(configured),
            }),
        }
    }

    /// Entries within the reference radius of entry `i` (itself included).
    pub(crate) fn neighbours(&self, i: usize) -> &[u32] {
        let n = &self.neighbourhoods;
        &n.items[n.offsets[i] as usize..n.offsets[i + 1] as usize]
    }

    /// The largest neighbourhood.
    pub(crate) fn max_neighbours(&self) -> usize {
        self.neighbourhoods.offsets.windows(2).map(|w| (w[1] - w[0]) as usize).max().unwrap_or(0)
    }

    /// Header.
    pub fn header(&self) -> &MapHeader {
        &self.body.header
    }

    /// Entries.
    pub fn entries(&self) -> &[MapEntry] {
        &self.body.entries
    }

    /// Encoded descriptors.
    pub(crate) fn descriptors(&self) -> &EncodedDescriptors {
        &self.body.descriptors
    }

    /// The entries' BEV images (registration data).
    pub fn images(&self) -> &EntryImages {
        &self.body.images
    }

    /// Size of the file it was loaded from (0 when built in memory).
    pub fn file_bytes(&self) -> u64 {
        self.file_bytes
    }

    /// Indices of the entries within `radius_m` of `position`.
    pub(crate) fn within(&self, position: [f64; 2], radius_m: f64) -> Vec<usize> {
        self.tree
            .query(&position)
            .within::<SquaredEuclidean<f64>>(radius_m * radius_m)
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }

    /// The entry nearest to `position` (map frame) and its distance (m).
    pub(crate) fn nearest(&self, position: [f64; 2]) -> (usize, f64) {
        let n = self.tree.query(&position).nearest_one::<SquaredEuclidean<f64>>().execute();
        (n.item as usize, n.distance.max(0.0).sqrt())
    }

    /// Squared descriptor distances from `query` (a model descriptor) to every entry, into `out`;
    /// `buffers` hold the query's projection and quantised copy between calls. With a projection,
    /// the distance is that of the projections plus both residuals (`compress`).
    pub fn distances_squared(&self, query: &[f32], buffers: &mut MapQuery, out: &mut Vec<f32>) {
        let Some(c) = &self.body.header.compression else {
            return self.body.descriptors.distances_squared(query, &mut buffers.quantised, out);
        };
        let residual = c.project(query, &mut buffers.projected);
        self.body.descriptors.distances_squared(&buffers.projected, &mut buffers.quantised, out);
        for (d, r) in out.iter_mut().zip(&self.body.residuals) {
            *d += residual + r;
        }
    }
}

/// A query's buffers for [`Map::distances_squared`]: its projection and its quantised copy, sized
/// for a map once (no allocation after).
#[derive(Debug, Default)]
pub struct MapQuery {
    projected: Vec<f32>,
    quantised: QuantisedQuery,
}

impl MapQuery {
    /// Buffers for queries against `map`.
    pub fn for_map(map: &Map) -> Self {
        let dim = map.header().stored_dim();
        MapQuery { projected: Vec::with_capacity(dim), quantised: QuantisedQuery::with_dim(dim) }
    }
}
