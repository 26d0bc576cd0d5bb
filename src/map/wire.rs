//! The map file's metadata as stored: wire records, one per domain type the metadata holds. Their
//! field order and types are the postcard bytes of [`FORMAT_VERSION`](super::FORMAT_VERSION); the
//! domain types (the configuration's `BevParams` among them) are never serialized into a map.
//!
//! The conversions name every field of both sides, so a field added to a domain type or to a record
//! does not compile until it is converted here. A change of the bytes fails
//! `tests::the_bytes_of_a_map_are_those_of_its_format_version` until `FORMAT_VERSION` is bumped
//! and `GOLDEN` re-recorded with it (docs/map.md).

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

use super::{compress, encoding, file, mapping};
use crate::bev;

/// The metadata: borrowed when written, owned when read.
#[derive(Serialize, Deserialize)]
pub(crate) struct Meta<'a> {
    pub(crate) header: Header<'a>,
    pub(crate) entries: Vec<Entry>,
    pub(crate) residuals: Cow<'a, [f32]>,
    pub(crate) scales: Cow<'a, [f32]>,
    pub(crate) image_side: u32,
    pub(crate) image_offsets: Cow<'a, [u64]>,
}

/// [`file::MapHeader`].
#[derive(Serialize, Deserialize)]
pub(crate) struct Header<'a> {
    model_sha256: [u8; 32],
    descriptor_dim: u32,
    encoding: Encoding,
    compression: Option<Compression<'a>>,
    projection: Option<BevParams>,
    frame: Cow<'a, str>,
    origin: Option<GeodeticOrigin>,
    reference_radius_m: f64,
    fallback_mapping: DistanceMapping,
    built_by: Cow<'a, str>,
}

/// [`file::MapEntry`].
#[derive(Serialize, Deserialize)]
pub(crate) struct Entry {
    x: f64,
    y: f64,
    z: Option<f64>,
    yaw: Option<f64>,
    mapping: DistanceMapping,
    fallback: bool,
}

/// [`file::GeodeticOrigin`].
#[derive(Serialize, Deserialize)]
pub struct GeodeticOrigin {
    lat_deg: f64,
    lon_deg: f64,
    alt_m: f64,
    heading_deg: f64,
}

/// [`mapping::DistanceMapping`].
#[derive(Clone, Copy, Serialize, Deserialize)]
pub struct DistanceMapping {
    alpha: f64,
    beta: f64,
    gamma: f64,
}

/// [`encoding::Encoding`]; postcard stores a variant's index, so the order is part of the format.
#[derive(Serialize, Deserialize)]
pub enum Encoding {
    F32,
    F16,
    Int8,
}

/// [`compress::Compression`].
#[derive(Serialize, Deserialize)]
pub struct Compression<'a> {
    mean: Cow<'a, [f32]>,
    axes: Cow<'a, [f32]>,
    dims: u32,
    retained_variance: f32,
}

/// [`bev::BevParams`].
#[derive(Serialize, Deserialize)]
pub struct BevParams {
    crop: [f64; 3],
    ground: Ground,
    voxel_size: Option<f64>,
    voxel_origin: VoxelOrigin,
    cell_size: f64,
    half_cells: u64,
    cell_index: CellIndex,
    cell_offset: [f64; 2],
    cap: u8,
    count_scale: f64,
}

/// [`bev::Ground`] (variant order is part of the format).
#[derive(Serialize, Deserialize)]
pub enum Ground {
    None,
    HeightCut { z_min: f64 },
    AbovePlane { min_height_m: f64, sensor_height_m: f64, estimate: bool },
}

/// [`bev::VoxelOrigin`] (variant order is part of the format).
#[derive(Serialize, Deserialize)]
pub enum VoxelOrigin {
    MinBound,
    World,
}

/// [`bev::CellIndex`] (variant order is part of the format).
#[derive(Serialize, Deserialize)]
pub enum CellIndex {
    Floor,
    Truncate,
}

impl<'a> From<&'a file::MapHeader> for Header<'a> {
    fn from(h: &'a file::MapHeader) -> Self {
        let file::MapHeader {
            model_sha256,
            descriptor_dim,
            encoding,
            compression,
            projection,
            frame,
            origin,
            reference_radius_m,
            fallback_mapping,
            built_by,
        } = h;
        Header {
            model_sha256: *model_sha256,
            descriptor_dim: *descriptor_dim,
            encoding: (*encoding).into(),
            compression: compression.as_ref().map(Compression::from),
            projection: projection.as_ref().map(BevParams::from),
            frame: Cow::Borrowed(frame),
            origin: origin.map(GeodeticOrigin::from),
            reference_radius_m: *reference_radius_m,
            fallback_mapping: (*fallback_mapping).into(),
            built_by: Cow::Borrowed(built_by),
        }
    }
}

impl TryFrom<Header<'_>> for file::MapHeader {
    type Error = String;

    fn try_from(h: Header<'_>) -> Result<Self, String> {
        let Header {
            model_sha256,
            descriptor_dim,
            encoding,
            compression,
            projection,
            frame,
            origin,
            reference_radius_m,
            fallback_mapping,
            built_by,
        } = h;
        Ok(file::MapHeader {
            model_sha256,
            descriptor_dim,
            encoding: encoding.into(),
            compression: compression.map(compress::Compression::from),
            projection: projection.map(bev::BevParams::try_from).transpose()?,
            frame: frame.into_owned(),
            origin: origin.map(file::GeodeticOrigin::from),
            reference_radius_m,
            fallback_mapping: fallback_mapping.into(),
            built_by: built_by.into_owned(),
        })
    }
}

impl From<&file::MapEntry> for Entry {
    fn from(e: &file::MapEntry) -> Self {
        let file::MapEntry { x, y, z, yaw, mapping, fallback } = *e;
        Entry { x, y, z, yaw, mapping: mapping.into(), fallback }
    }
}

impl From<Entry> for file::MapEntry {
    fn from(e: Entry) -> Self {
        let Entry { x, y, z, yaw, mapping, fallback } = e;
        file::MapEntry { x, y, z, yaw, mapping: mapping.into(), fallback }
    }
}

impl From<file::GeodeticOrigin> for GeodeticOrigin {
    fn from(o: file::GeodeticOrigin) -> Self {
        let file::GeodeticOrigin { lat_deg, lon_deg, alt_m, heading_deg } = o;
        GeodeticOrigin { lat_deg, lon_deg, alt_m, heading_deg }
    }
}

impl From<GeodeticOrigin> for file::GeodeticOrigin {
    fn from(o: GeodeticOrigin) -> Self {
        let GeodeticOrigin { lat_deg, lon_deg, alt_m, heading_deg } = o;
        file::GeodeticOrigin { lat_deg, lon_deg, alt_m, heading_deg }
    }
}

impl From<mapping::DistanceMapping> for DistanceMapping {
    fn from(m: mapping::DistanceMapping) -> Self {
        let mapping::DistanceMapping { alpha, beta, gamma } = m;
        DistanceMapping { alpha, beta, gamma }
    }
}

impl From<DistanceMapping> for mapping::DistanceMapping {
    fn from(m: DistanceMapping) -> Self {
        let DistanceMapping { alpha, beta, gamma } = m;
        mapping::DistanceMapping { alpha, beta, gamma }
    }
}

impl From<encoding::Encoding> for Encoding {
    fn from(e: encoding::Encoding) -> Self {
        match e {
            encoding::Encoding::F32 => Encoding::F32,
            encoding::Encoding::F16 => Encoding::F16,
            encoding::Encoding::Int8 => Encoding::Int8,
        }
    }
}

impl From<Encoding> for encoding::Encoding {
    fn from(e: Encoding) -> Self {
        match e {
            Encoding::F32 => encoding::Encoding::F32,
            Encoding::F16 => encoding::Encoding::F16,
            Encoding::Int8 => encoding::Encoding::Int8,
        }
    }
}

impl<'a> From<&'a compress::Compression> for Compression<'a> {
    fn from(c: &'a compress::Compression) -> Self {
        let compress::Compression { mean, axes, dims, retained_variance } = c;
        Compression {
            mean: Cow::Borrowed(mean),
            axes: Cow::Borrowed(axes),
            dims: *dims,
            retained_variance: *retained_variance,
        }
    }
}

impl From<Compression<'_>> for compress::Compression {
    fn from(c: Compression<'_>) -> Self {
        let Compression { mean, axes, dims, retained_variance } = c;
        compress::Compression { mean: mean.into_owned(), axes: axes.into_owned(), dims, retained_variance }
    }
}

impl From<&bev::BevParams> for BevParams {
    fn from(p: &bev::BevParams) -> Self {
        let bev::BevParams {
            crop,
            ground,
            voxel_size,
            voxel_origin,
            cell_size,
            half_cells,
            cell_index,
            cell_offset,
            cap,
            count_scale,
        } = *p;
        BevParams {
            crop,
            ground: ground.into(),
            voxel_size,
            voxel_origin: voxel_origin.into(),
            cell_size,
            half_cells: half_cells as u64,
            cell_index: cell_index.into(),
            cell_offset,
            cap,
            count_scale,
        }
    }
}

impl TryFrom<BevParams> for bev::BevParams {
    type Error = String;

    fn try_from(p: BevParams) -> Result<Self, String> {
        let BevParams {
            crop,
            ground,
            voxel_size,
            voxel_origin,
            cell_size,
            half_cells,
            cell_index,
            cell_offset,
            cap,
            count_scale,
        } = p;
        Ok(bev::BevParams {
            crop,
            ground: ground.into(),
            voxel_size,
            voxel_origin: voxel_origin.into(),
            cell_size,
            half_cells: usize::try_from(half_cells)
                .map_err(|_| format!("projection half_cells {half_cells} does not fit this machine"))?,
            cell_index: cell_index.into(),
            cell_offset,
            cap,
            count_scale,
        })
    }
}

impl From<bev::Ground> for Ground {
    fn from(g: bev::Ground) -> Self {
        match g {
            bev::Ground::None => Ground::None,
            bev::Ground::HeightCut { z_min } => Ground::HeightCut { z_min },
            bev::Ground::AbovePlane { min_height_m, sensor_height_m, estimate } => {
                Ground::AbovePlane { min_height_m, sensor_height_m, estimate }
            }
        }
    }
}

impl From<Ground> for bev::Ground {
    fn from(g: Ground) -> Self {
        match g {
            Ground::None => bev::Ground::None,
            Ground::HeightCut { z_min } => bev::Ground::HeightCut { z_min },
            Ground::AbovePlane { min_height_m, sensor_height_m, estimate } => {
                bev::Ground::AbovePlane { min_height_m, sensor_height_m, estimate }
            }
        }
    }
}

impl From<bev::VoxelOrigin> for VoxelOrigin {
    fn from(v: bev::VoxelOrigin) -> Self {
        match v {
            bev::VoxelOrigin::MinBound => VoxelOrigin::MinBound,
            bev::VoxelOrigin::World => VoxelOrigin::World,
        }
    }
}

impl From<VoxelOrigin> for bev::VoxelOrigin {
    fn from(v: VoxelOrigin) -> Self {
        match v {
            VoxelOrigin::MinBound => bev::VoxelOrigin::MinBound,
            VoxelOrigin::World => bev::VoxelOrigin::World,
        }
    }
}

impl From<bev::CellIndex> for CellIndex {
    fn from(c: bev::CellIndex) -> Self {
        match c {
            bev::CellIndex::Floor => CellIndex::Floor,
            bev::CellIndex::Truncate => CellIndex::Truncate,
        }
    }
}

impl From<CellIndex> for bev::CellIndex {
    fn from(c: CellIndex) -> Self {
        match c {
            CellIndex::Floor => bev::CellIndex::Floor,
            CellIndex::Truncate => bev::CellIndex::Truncate,
        }
    }
}

#[cfg(test)]
mod tests {
    use sha2::{Digest, Sha256};

    use super::super::{
        hex, Compression, DistanceMapping, EncodedDescriptors, Encoding, EntryImages, GeodeticOrigin, MapBody,
        MapEntry, MapHeader, FORMAT_VERSION,
    };
    use crate::bev::{BevImage, BevParams, CellIndex, Ground, VoxelOrigin};

    /// The format version and the SHA-256 of its bytes: [`golden_body`]'s file, then every variant of
    /// every wire enum. Changing the bytes needs a new `FORMAT_VERSION` and both re-recorded here.
    const GOLDEN: (u16, &str) = (4, "67f081b26de0340a788baa05e29481fd0ad895af7e791d4a0b2e191ca9a2f8de");

    /// A small map with every field of the metadata set, away from the defaults where it has one.
    fn golden_body() -> MapBody {
        let projection = BevParams {
            crop: [30.5, 20.25, 4.0],
            ground: Ground::HeightCut { z_min: -1.5 },
            voxel_size: Some(0.25),
            voxel_origin: VoxelOrigin::World,
            cell_size: 0.5,
            half_cells: 7,
            cell_index: CellIndex::Truncate,
            cell_offset: [0.125, -0.25],
            cap: 9,
            count_scale: 12.5,
        };
        let compression = Compression {
            mean: (0..8).map(|i| i as f32 * 0.125 - 0.5).collect(),
            axes: (0..16).map(|i| if i % 9 == 0 { 1.0 } else { 0.0 }).collect(),
            dims: 2,
            retained_variance: 0.75,
        };
        let header = MapHeader {
            model_sha256: std::array::from_fn(|i| i as u8 * 7),
            descriptor_dim: 8,
            encoding: Encoding::Int8,
            compression: Some(compression),
            projection: Some(projection),
            frame: "golden".into(),
            origin: Some(GeodeticOrigin { lat_deg: 48.25, lon_deg: -11.5, alt_m: 520.75, heading_deg: 12.5 }),
            reference_radius_m: 7.5,
            fallback_mapping: DistanceMapping { alpha: 1.25, beta: 3.5, gamma: 0.75 },
            built_by: "src/map/wire.rs".into(),
        };
        let mapping = DistanceMapping { alpha: 1.5, beta: 2.25, gamma: 1.125 };
        let entries = vec![
            MapEntry { x: 1.5, y: -2.25, z: Some(0.5), yaw: Some(-0.75), mapping, fallback: false },
            MapEntry { x: -3.0, y: 4.5, z: None, yaw: None, mapping: header.fallback_mapping, fallback: true },
        ];
        let images: Vec<BevImage> = (0..2)
            .map(|i| {
                let mut image = BevImage::zeros(15, 15);
                image.pixels_mut()[17 + i * 40] = 255;
                image.pixels_mut()[200 - i] = 26;
                image
            })
            .collect();
        MapBody {
            header,
            entries,
            descriptors: EncodedDescriptors::Int8 { codes: vec![127, -64, 3, -127], scales: vec![0.01, 0.02] },
            residuals: vec![0.5, 0.25],
            images: EntryImages::encode(&images).expect("images of one size"),
        }
    }

    #[test]
    fn the_bytes_of_a_map_are_those_of_its_format_version() {
        let mut bytes = golden_body().to_bytes().unwrap();
        for e in [Encoding::F32, Encoding::F16, Encoding::Int8] {
            bytes.extend(postcard::to_allocvec(&super::Encoding::from(e)).unwrap());
        }
        for g in [Ground::None, Ground::HeightCut { z_min: 0.5 }] {
            bytes.extend(postcard::to_allocvec(&super::Ground::from(g)).unwrap());
        }
        for v in [VoxelOrigin::MinBound, VoxelOrigin::World] {
            bytes.extend(postcard::to_allocvec(&super::VoxelOrigin::from(v)).unwrap());
        }
        for c in [CellIndex::Floor, CellIndex::Truncate] {
            bytes.extend(postcard::to_allocvec(&super::CellIndex::from(c)).unwrap());
        }
        assert_eq!(FORMAT_VERSION, GOLDEN.0, "FORMAT_VERSION changed: record GOLDEN with the new version's bytes");
        assert_eq!(
            hex(&Sha256::digest(&bytes)),
            GOLDEN.1,
            "the bytes of a map changed under FORMAT_VERSION {FORMAT_VERSION}: bump it and re-record GOLDEN (docs/map.md)"
        );
    }

    #[test]
    fn a_fully_populated_map_reads_back_whole() {
        let body = golden_body();
        assert_eq!(MapBody::from_bytes(&body.to_bytes().unwrap(), "golden").unwrap(), body);
    }

    #[test]
    fn the_demo_map_saves_to_the_bytes_it_was_read_from() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo/sim-vlp16.map");
        let file = std::fs::read(path).unwrap();
        let saved = MapBody::from_bytes(&file, path).unwrap().to_bytes().unwrap();
        assert!(saved == file, "{path}: {} bytes read, {} saved, or different", file.len(), saved.len());
    }
}
