//! The map file: `BEVPMAP\0`, format version (u16), reserved (u16, zero), body length (u64),
//! SHA-256 of the body, then the body: the length of its metadata (u64), the metadata (postcard:
//! header, entries, descriptors, the image streams' offsets, as the records of `super::wire`), and
//! the entries' image streams.
//! Every byte is checked on load; a file's image streams are then read only when registered against.

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use sha2::{Digest, Sha256};

use super::compress::Compression;
use super::encoding::{EncodedDescriptors, Encoding};
use super::images::{check_stream, EntryImages};
use super::mapping::DistanceMapping;
use super::wire;
use crate::bev::{describe_projection, BevParams};

/// First bytes of every map file.
pub const MAGIC: [u8; 8] = *b"BEVPMAP\0";
/// Version of the layout this build reads and writes (2: the projection as typed parameters and
/// one reference radius; 3: each entry's BEV image, for registration; 4: the optional descriptor
/// projection, and the image streams after the metadata so that they can stay in the file).
pub const FORMAT_VERSION: u16 = 4;
const PREFIX_LEN: usize = 8 + 2 + 2 + 8 + 32;
/// Bytes of the metadata length at the start of the body.
const META_LEN: usize = 8;

/// A WGS84 point the map frame is tied to, and the map frame's heading there: the `[geodetic]`
/// section of the configuration and the origin a map file records.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeodeticOrigin {
    /// Latitude (degrees).
    pub lat_deg: f64,
    /// Longitude (degrees).
    pub lon_deg: f64,
    /// Altitude above the ellipsoid (m).
    pub alt_m: f64,
    /// Heading of the map frame's x axis, degrees clockwise from true north.
    pub heading_deg: f64,
}

impl GeodeticOrigin {
    /// Accepted `alt_m`: from below the lowest land on earth to above any aircraft.
    pub const ALT_M: std::ops::RangeInclusive<f64> = -1_000.0..=100_000.0;

    /// Latitude and longitude on the globe, altitude within [`GeodeticOrigin::ALT_M`], heading
    /// within one turn either way; the error names the first value outside.
    pub fn check(&self) -> Result<(), String> {
        let alt = GeodeticOrigin::ALT_M;
        let limits = [
            ("lat_deg", self.lat_deg, -90.0..=90.0),
            ("lon_deg", self.lon_deg, -180.0..=180.0),
            ("alt_m", self.alt_m, alt),
            ("heading_deg", self.heading_deg, -360.0..=360.0),
        ];
        match limits.into_iter().find(|(_, v, range)| !range.contains(v)) {
            Some((name, v, range)) => {
                Err(format!("{name} is {v}, must be within [{}, {}]", range.start(), range.end()))
            }
            None => Ok(()),
        }
    }
}

/// What a map was built with.
#[derive(Debug, Clone, PartialEq)]
pub struct MapHeader {
    /// SHA-256 of the ONNX model file whose descriptors the map holds.
    pub model_sha256: [u8; 32],
    /// Length of the model's descriptor (a query's).
    pub descriptor_dim: u32,
    /// Descriptor encoding.
    pub(crate) encoding: Encoding,
    /// The projection the stored descriptors went through (`None`: stored as the model gives them).
    pub compression: Option<Compression>,
    /// The projection the entries' BEV images were made with; `None` for BEV images whose
    /// projection was not stated at build time.
    pub projection: Option<BevParams>,
    /// Name of the map frame.
    pub(crate) frame: String,
    /// Optional tie of the map frame to WGS84.
    pub origin: Option<GeodeticOrigin>,
    /// The estimator's reference radius (m): the entries within it of the top match are its
    /// references (their neighbourhoods are computed once at load).
    pub(crate) reference_radius_m: f64,
    /// Mapping used for entries whose own fit failed.
    pub(crate) fallback_mapping: DistanceMapping,
    /// Free text: the tool and inputs that built the map.
    pub(crate) built_by: String,
}

/// One place of the map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapEntry {
    /// Position in the map frame (m).
    pub(crate) x: f64,
    /// Position in the map frame (m).
    pub(crate) y: f64,
    /// Height, when known (m).
    pub(crate) z: Option<f64>,
    /// Heading, when known (rad).
    pub(crate) yaw: Option<f64>,
    /// This entry's feature-to-geometric distance mapping.
    pub mapping: DistanceMapping,
    /// True when `mapping` is the global fallback.
    pub(crate) fallback: bool,
}

impl MapHeader {
    /// Length of a stored descriptor: the projection's output, or the model's descriptor.
    pub fn stored_dim(&self) -> usize {
        self.compression.as_ref().map_or(self.descriptor_dim as usize, Compression::dims)
    }
}

/// The whole content of a map file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapBody {
    /// What the map was built with.
    pub header: MapHeader,
    /// Places.
    pub entries: Vec<MapEntry>,
    /// Their descriptors, in entry order (projected when the header has a projection).
    pub descriptors: EncodedDescriptors,
    /// With a projection: each entry's residual, the squared length of its descriptor outside the
    /// projection (`Compression`); empty without.
    pub residuals: Vec<f32>,
    /// Their BEV images, in entry order (what registration aligns a scan with).
    pub images: EntryImages,
}

/// Why a map file was refused.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file could not be read or written.
    #[error("map {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
    /// The file is not a valid map.
    #[error("map {path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The map was built with another projection than the configured one.
    #[error("map {path} was built with BEV {map}, the configuration projects with {config}: use the map's projection or rebuild the map")]
    ProjectionMismatch {
        /// The file.
        path: String,
        /// The map's projection.
        map: String,
        /// The configured projection.
        config: String,
    },
    /// The map was built with another model.
    #[error("map {path} was built with model sha256 {map}, not with the configured model ({model})")]
    ModelMismatch {
        /// The file.
        path: String,
        /// The map's model hash (hex).
        map: String,
        /// The configured model's hash (hex).
        model: String,
    },
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The metadata as read, converted from its wire records.
struct MetaIn {
    header: MapHeader,
    entries: Vec<MapEntry>,
    residuals: Vec<f32>,
    scales: Vec<f32>,
    image_side: u32,
    image_offsets: Vec<u64>,
}

impl TryFrom<wire::Meta<'_>> for MetaIn {
    type Error = String;

    fn try_from(meta: wire::Meta<'_>) -> Result<Self, String> {
        let wire::Meta { header, entries, residuals, scales, image_side, image_offsets } = meta;
        Ok(MetaIn {
            header: header.try_into()?,
            entries: entries.into_iter().map(MapEntry::from).collect(),
            residuals: residuals.into_owned(),
            scales: scales.into_owned(),
            image_side,
            image_offsets: image_offsets.into_owned(),
        })
    }
}

/// Longest string (and other borrowed run of bytes) the metadata may hold.
const META_SCRATCH: usize = 1 << 16;

/// Check the fixed prefix: the body's length (which must be `body_len`) and its SHA-256.
fn check_prefix(prefix: &[u8], body_len: u64, name: &str) -> Result<[u8; 32], MapError> {
    let invalid = |reason: String| MapError::Invalid { path: name.to_string(), reason };
    if prefix.len() < PREFIX_LEN {
        return Err(invalid(format!("{} bytes, shorter than the {PREFIX_LEN}-byte header", prefix.len())));
    }
    if prefix[..8] != MAGIC {
        return Err(invalid("not a bevplace-edge map (bad magic number)".into()));
    }
    let version = u16::from_le_bytes([prefix[8], prefix[9]]);
    if version != FORMAT_VERSION {
        return Err(invalid(format!(
            "format version {version}, this build reads version {FORMAT_VERSION}: rebuild the map with `bevplace-edge map build` (docs/map.md)"
        )));
    }
    if prefix[10..12] != [0, 0] {
        return Err(invalid("reserved header bytes are not zero".into()));
    }
    let stated = u64::from_le_bytes(prefix[12..20].try_into().expect("8 bytes"));
    if stated != body_len {
        return Err(invalid(format!("header says {stated} body bytes, the file has {body_len}")));
    }
    Ok(prefix[20..52].try_into().expect("32 bytes"))
}

/// A reader that hashes what passes through it.
struct Hashing<R> {
    inner: R,
    hash: Sha256,
}

impl<R: Read> Read for Hashing<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hash.update(&buf[..n]);
        Ok(n)
    }
}

/// Where the parsed body's image streams go.
enum Streams {
    /// Read into memory.
    Memory,
    /// Left in this file (the body starts at `PREFIX_LEN`).
    File(File),
}

/// The sizes of the body's sections, from the metadata; `None` when they do not add up.
fn sections(meta: &MetaIn, after_meta: u64) -> Option<(usize, u64)> {
    let values = meta.entries.len().checked_mul(meta.header.stored_dim())?;
    let bytes = values.checked_mul(EncodedDescriptors::value_bytes(meta.header.encoding))? as u64;
    let streams = after_meta.checked_sub(bytes)?;
    let offsets = &meta.image_offsets;
    let layout =
        offsets.first() == Some(&0) && offsets.windows(2).all(|w| w[0] <= w[1]) && offsets.last() == Some(&streams);
    let scales = match meta.header.encoding {
        Encoding::Int8 => meta.scales.len() == meta.entries.len(),
        Encoding::F32 | Encoding::F16 => meta.scales.is_empty(),
    };
    (layout && scales).then_some((values, streams))
}

/// Parse and check a whole map from `reader` (`body_len` bytes after the prefix, which was read).
/// Every byte is hashed and every image stream decoded before anything is trusted; the checksum is
/// reported first, so a corrupt file says so whatever part of it is damaged.
fn parse_body(
    reader: impl Read,
    body_len: u64,
    hash: [u8; 32],
    streams: Streams,
    name: &str,
) -> Result<MapBody, MapError> {
    let io = |source| MapError::Io { path: name.to_string(), source };
    let invalid = |reason: String| MapError::Invalid { path: name.to_string(), reason };
    let mut r = Hashing { inner: reader, hash: Sha256::new() };
    let mut len = [0u8; META_LEN];
    if body_len < META_LEN as u64 {
        return Err(invalid(format!("{body_len} body bytes, too short for a map")));
    }
    r.read_exact(&mut len).map_err(io)?;
    let meta_len = u64::from_le_bytes(len);
    let after_meta = (body_len - META_LEN as u64)
        .checked_sub(meta_len)
        .ok_or_else(|| invalid(format!("metadata length {meta_len} exceeds the body")))?;
    let mut scratch = vec![0u8; META_SCRATCH];
    let mut meta_reader = (&mut r).take(meta_len);
    let decoded = postcard::from_io::<wire::Meta, _>((&mut meta_reader, &mut scratch[..]))
        .map_err(|e| e.to_string())
        .and_then(|(meta, _)| MetaIn::try_from(meta))
        .map_err(|e| format!("cannot decode the metadata: {e}"));
    let trailing = std::io::copy(&mut meta_reader, &mut std::io::sink()).map_err(io)?;
    let mut fault = match (&decoded, trailing) {
        (Err(e), _) => Some(e.clone()),
        (Ok(_), 0) => None,
        (Ok(_), n) => Some(format!("{n} bytes after the metadata")),
    };
    let layout = decoded.as_ref().ok().and_then(|m| sections(m, after_meta));
    if fault.is_none() && layout.is_none() {
        fault = Some("the sections' sizes do not match the metadata".into());
    }
    let mut parts = None;
    let mut buffer = Vec::new();
    match (decoded, layout, fault.is_none()) {
        (Ok(mut meta), Some((values, streams_len)), true) => {
            let scales = std::mem::take(&mut meta.scales);
            let descriptors = EncodedDescriptors::read_raw(meta.header.encoding, values, scales, &mut r).map_err(io)?;
            let side = meta.image_side as usize;
            let mut cells = vec![0u8; if side <= 8193 { side * side } else { 0 }];
            let mut kept = Vec::new();
            for (i, w) in meta.image_offsets.windows(2).enumerate() {
                buffer.resize((w[1] - w[0]) as usize, 0);
                r.read_exact(&mut buffer).map_err(io)?;
                if matches!(streams, Streams::Memory) {
                    kept.extend_from_slice(&buffer);
                }
                if fault.is_none() && side <= 8193 {
                    if let Err(e) = check_stream(&buffer, side, &mut cells) {
                        fault = Some(format!("entry {i} image: {e}"));
                    }
                }
            }
            let start = PREFIX_LEN as u64 + body_len - streams_len;
            parts = Some((meta, descriptors, kept, start));
        }
        _ => {
            buffer.resize(1 << 20, 0);
            let mut left = after_meta;
            while left > 0 {
                let n = left.min(buffer.len() as u64) as usize;
                r.read_exact(&mut buffer[..n]).map_err(io)?;
                left -= n as u64;
            }
        }
    }
    if r.hash.finalize()[..] != hash {
        return Err(invalid("checksum mismatch: the file is corrupt".into()));
    }
    if let Some(fault) = fault {
        return Err(invalid(fault));
    }
    let (meta, descriptors, kept, start) = parts.expect("parsed when nothing is at fault");
    let images = match streams {
        Streams::Memory => EntryImages::from_parts(meta.image_side, meta.image_offsets, kept),
        Streams::File(file) => EntryImages::in_file(meta.image_side, meta.image_offsets, Arc::new(file), start),
    };
    let map = MapBody { header: meta.header, entries: meta.entries, descriptors, residuals: meta.residuals, images };
    map.validate().map_err(invalid)?;
    Ok(map)
}

impl MapBody {
    /// Write the whole file to `out`.
    fn write_to(&self, out: &mut impl Write) -> Result<(), MapError> {
        let fail = |reason: String| MapError::Invalid { path: "(map being written)".into(), reason };
        let (values, scales) = self.descriptors.raw();
        let meta = postcard::to_allocvec(&wire::Meta {
            header: (&self.header).into(),
            entries: self.entries.iter().map(wire::Entry::from).collect(),
            residuals: Cow::Borrowed(&self.residuals),
            scales: Cow::Borrowed(scales),
            image_side: self.images.side() as u32,
            image_offsets: Cow::Borrowed(self.images.offsets()),
        })
        .map_err(|e| fail(e.to_string()))?;
        let streams = self.images.stream_bytes().map_err(|e| fail(format!("reading the entry images: {e}")))?;
        let meta_len = (meta.len() as u64).to_le_bytes();
        let body_len = (META_LEN + meta.len() + values.len() + streams.len()) as u64;
        let mut hash = Sha256::new();
        for part in [&meta_len[..], &meta, &values, &streams] {
            hash.update(part);
        }
        let io = |source| MapError::Io { path: "(map being written)".into(), source };
        let prefix = [&MAGIC[..], &FORMAT_VERSION.to_le_bytes(), &0u16.to_le_bytes(), &body_len.to_le_bytes()];
        for part in prefix.into_iter().chain([&hash.finalize()[..], &meta_len, &meta, &values, &streams]) {
            out.write_all(part).map_err(io)?;
        }
        Ok(())
    }

    /// The file bytes of this map.
    pub fn to_bytes(&self) -> Result<Vec<u8>, MapError> {
        let mut out = Vec::new();
        self.write_to(&mut out)?;
        Ok(out)
    }

    /// Parse and check file bytes (`name` is used in messages); the images are kept in memory.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, MapError> {
        let body = bytes.get(PREFIX_LEN..).unwrap_or_default();
        let hash = check_prefix(bytes, body.len() as u64, name)?;
        parse_body(body, body.len() as u64, hash, Streams::Memory, name)
    }

    /// Read and check a map file. Every byte is read and checked (checksum, every image stream),
    /// but the image streams stay in the file: an image is read when it is registered against.
    pub fn read(path: &Path) -> Result<Self, MapError> {
        let name = path.display().to_string();
        let io = |source| MapError::Io { path: name.clone(), source };
        let file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let mut reader = BufReader::with_capacity(1 << 20, file.try_clone().map_err(io)?);
        let mut prefix = [0u8; PREFIX_LEN];
        let have = file_len.min(PREFIX_LEN as u64) as usize;
        reader.read_exact(&mut prefix[..have]).map_err(io)?;
        let body_len = file_len.saturating_sub(PREFIX_LEN as u64);
        let hash = check_prefix(&prefix[..have], body_len, &name)?;
        parse_body(reader, body_len, hash, Streams::File(file), &name)
    }

    /// Write the map file, replacing `path` only once the whole file is on disk ([`PendingMap`]).
    pub fn write(&self, path: &Path) -> Result<(), MapError> {
        PendingMap::create(path)?.commit(self)
    }

    /// Check the content is self-consistent (sizes, finite values, valid mappings).
    pub(crate) fn validate(&self) -> Result<(), String> {
        let dim = self.header.stored_dim();
        if dim == 0 || self.header.descriptor_dim == 0 {
            return Err("descriptor length is zero".into());
        }
        let residuals = if self.header.compression.is_some() { self.entries.len() } else { 0 };
        if self.residuals.len() != residuals || !self.residuals.iter().all(|r| r.is_finite() && *r >= 0.0) {
            return Err(format!(
                "{} descriptor residuals for {residuals} expected, or one not finite",
                self.residuals.len()
            ));
        }
        if let Some(c) = &self.header.compression {
            if !c.is_consistent() || c.input_dim() != self.header.descriptor_dim as usize {
                return Err(format!(
                    "descriptor projection is not a finite {} -> {} projection",
                    self.header.descriptor_dim,
                    c.dims()
                ));
            }
        }
        if self.descriptors.encoding() != self.header.encoding {
            return Err("descriptor block does not match the header's encoding".into());
        }
        if !self.descriptors.is_consistent(self.entries.len(), dim) {
            return Err(format!("descriptor block does not hold {} finite {dim}-d descriptors", self.entries.len()));
        }
        if !self.header.fallback_mapping.is_valid()
            || !self.header.reference_radius_m.is_finite()
            || self.header.reference_radius_m <= 0.0
        {
            return Err("invalid estimator parameters".into());
        }
        self.images.validate(self.entries.len())?;
        if let Some(p) = &self.header.projection {
            p.validate().map_err(|e| format!("projection {}: {e}", describe_projection(p)))?;
        }
        for (i, e) in self.entries.iter().enumerate() {
            let finite = e.x.is_finite()
                && e.y.is_finite()
                && e.z.is_none_or(f64::is_finite)
                && e.yaw.is_none_or(f64::is_finite);
            if !finite || !e.mapping.is_valid() {
                return Err(format!("entry {i} has a non-finite position or an invalid mapping"));
            }
        }
        if let Some(o) = self.header.origin {
            o.check().map_err(|e| format!("geodetic origin: {e}"))?;
        }
        Ok(())
    }
}

/// A map file being written: a temporary file beside `path`, renamed over it only once complete
/// and synced, so a write cut short leaves any previous map whole. Dropped without
/// [`PendingMap::commit`], it removes the temporary file.
pub struct PendingMap {
    path: PathBuf,
    temp: PathBuf,
    file: File,
    committed: bool,
}

impl PendingMap {
    /// Create the temporary file: fails at once when `path` cannot be written (no such folder, no
    /// permission, a folder of that name), before any work is done for it.
    pub(crate) fn create(path: &Path) -> Result<Self, MapError> {
        let io = |source| MapError::Io { path: path.display().to_string(), source };
        if path.is_dir() {
            return Err(io(std::io::Error::new(std::io::ErrorKind::IsADirectory, "is a folder")));
        }
        let name = path.file_name().ok_or_else(|| io(std::io::ErrorKind::InvalidInput.into()))?;
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(name);
        temp_name.push(format!(".{}.tmp", std::process::id()));
        let temp = path.with_file_name(temp_name);
        let file = File::options().write(true).create(true).truncate(true).open(&temp).map_err(io)?;
        Ok(PendingMap { path: path.to_path_buf(), temp, file, committed: false })
    }

    /// Write `body`, sync it and rename it over the target.
    pub(crate) fn commit(mut self, body: &MapBody) -> Result<(), MapError> {
        let name = self.path.display().to_string();
        let named = |e: MapError| match e {
            MapError::Io { source, .. } => MapError::Io { path: name.clone(), source },
            MapError::Invalid { reason, .. } => MapError::Invalid { path: name.clone(), reason },
            other => other,
        };
        let mut out = BufWriter::with_capacity(1 << 20, &self.file);
        body.write_to(&mut out).map_err(named)?;
        out.flush().map_err(|source| MapError::Io { path: name.clone(), source })?;
        drop(out);
        let io = |source| MapError::Io { path: name.clone(), source };
        self.file.sync_all().map_err(io)?;
        std::fs::rename(&self.temp, &self.path).map_err(io)?;
        self.committed = true;
        // The rename is durable once the folder is synced (best effort: not every system allows it).
        if let Some(dir) = self.path.parent().map(|d| if d.as_os_str().is_empty() { Path::new(".") } else { d }) {
            let _ = File::open(dir).and_then(|d| d.sync_all());
        }
        Ok(())
    }
}

impl Drop for PendingMap {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}
