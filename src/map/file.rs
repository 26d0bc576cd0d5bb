//! The map file: `BEVPMAP\0`, format version (u16), reserved (u16, zero), body length (u64),
//! SHA-256 of the body, then the postcard-encoded body. Every field is checked on load.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::encoding::{EncodedDescriptors, Encoding};
use super::images::EntryImages;
use super::mapping::DistanceMapping;
use crate::bev::{describe_projection, BevParams};

/// First bytes of every map file.
pub const MAGIC: [u8; 8] = *b"BEVPMAP\0";
/// Version of the layout this build reads and writes (2: the projection as typed parameters and
/// one reference radius; 3: each entry's BEV image, for registration).
pub const FORMAT_VERSION: u16 = 3;
const PREFIX_LEN: usize = 8 + 2 + 2 + 8 + 32;

/// A WGS84 point the map frame is tied to, and the map frame's heading there.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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

/// What a map was built with.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapHeader {
    /// SHA-256 of the ONNX model file whose descriptors the map holds.
    pub model_sha256: [u8; 32],
    /// Descriptor length.
    pub descriptor_dim: u32,
    /// Descriptor encoding.
    pub encoding: Encoding,
    /// The projection the entries' BEV images were made with; `None` for BEV images whose
    /// projection was not stated at build time.
    pub projection: Option<BevParams>,
    /// Name of the map frame.
    pub frame: String,
    /// Optional tie of the map frame to WGS84.
    pub origin: Option<GeodeticOrigin>,
    /// The estimator's reference radius (m): the entries within it of the top match are its
    /// references (their neighbourhoods are computed once at load).
    pub reference_radius_m: f64,
    /// Mapping used for entries whose own fit failed.
    pub fallback_mapping: DistanceMapping,
    /// Free text: the tool and inputs that built the map.
    pub built_by: String,
}

/// One place of the map.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapEntry {
    /// Position in the map frame (m).
    pub x: f64,
    /// Position in the map frame (m).
    pub y: f64,
    /// Height, when known (m).
    pub z: Option<f64>,
    /// Heading, when known (rad).
    pub yaw: Option<f64>,
    /// This entry's feature-to-geometric distance mapping.
    pub mapping: DistanceMapping,
    /// True when `mapping` is the global fallback.
    pub fallback: bool,
}

/// The whole content of a map file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapBody {
    /// What the map was built with.
    pub header: MapHeader,
    /// Places.
    pub entries: Vec<MapEntry>,
    /// Their descriptors, in entry order.
    pub descriptors: EncodedDescriptors,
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

impl MapBody {
    /// The file bytes of this map.
    pub fn to_bytes(&self) -> Result<Vec<u8>, postcard::Error> {
        let body = postcard::to_allocvec(self)?;
        let mut out = Vec::with_capacity(PREFIX_LEN + body.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&Sha256::digest(&body));
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Parse and check file bytes (`name` is used in messages).
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, MapError> {
        let invalid = |reason: String| MapError::Invalid { path: name.to_string(), reason };
        if bytes.len() < PREFIX_LEN {
            return Err(invalid(format!("{} bytes, shorter than the {PREFIX_LEN}-byte header", bytes.len())));
        }
        if bytes[..8] != MAGIC {
            return Err(invalid("not a bevplace-edge map (bad magic number)".into()));
        }
        let version = u16::from_le_bytes([bytes[8], bytes[9]]);
        if version != FORMAT_VERSION {
            return Err(invalid(format!(
                "format version {version}, this build reads version {FORMAT_VERSION}: rebuild the map with `bevplace-edge map build` (docs/map.md)"
            )));
        }
        if bytes[10..12] != [0, 0] {
            return Err(invalid("reserved header bytes are not zero".into()));
        }
        let body_len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
        let body = &bytes[PREFIX_LEN..];
        if body_len != body.len() as u64 {
            return Err(invalid(format!("header says {body_len} body bytes, the file has {}", body.len())));
        }
        if Sha256::digest(body)[..] != bytes[20..52] {
            return Err(invalid("checksum mismatch: the file is corrupt".into()));
        }
        let map: MapBody = postcard::from_bytes(body).map_err(|e| invalid(format!("cannot decode body: {e}")))?;
        map.validate().map_err(invalid)?;
        Ok(map)
    }

    /// Read and check a map file.
    pub fn read(path: &Path) -> Result<Self, MapError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| MapError::Io { path: name.clone(), source })?;
        MapBody::from_bytes(&bytes, &name)
    }

    /// Write the map file, replacing `path` only once the whole file is on disk ([`PendingMap`]).
    pub fn write(&self, path: &Path) -> Result<(), MapError> {
        PendingMap::create(path)?.commit(self)
    }

    /// Check the content is self-consistent (sizes, finite values, valid mappings).
    pub fn validate(&self) -> Result<(), String> {
        let dim = self.header.descriptor_dim as usize;
        if dim == 0 {
            return Err("descriptor length is zero".into());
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
            let ok =
                o.lat_deg.abs() <= 90.0 && o.lon_deg.abs() <= 180.0 && o.alt_m.is_finite() && o.heading_deg.is_finite();
            if !ok {
                return Err("geodetic origin out of range".into());
            }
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
    pub fn create(path: &Path) -> Result<Self, MapError> {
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
    pub fn commit(mut self, body: &MapBody) -> Result<(), MapError> {
        let name = self.path.display().to_string();
        let bytes = body.to_bytes().map_err(|e| MapError::Invalid { path: name.clone(), reason: e.to_string() })?;
        let io = |source| MapError::Io { path: name.clone(), source };
        self.file.write_all(&bytes).and_then(|()| self.file.sync_all()).map_err(io)?;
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
