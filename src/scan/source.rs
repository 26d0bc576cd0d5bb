//! Sources of whole scans behind one trait: revolutions assembled from any payload source (live UDP
//! or a replayed capture), or a folder of KITTI .bin files.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::{fill_from_sensor, kitti_bin, PointCloud, ScanError};
use crate::sensor::{PayloadSource, ScanAssembler, SourceError, StreamRefusal};

/// What a source says about the scan it delivered.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanInfo {
    /// Sequence number of the scan within the source.
    pub index: u64,
    /// Capture or receive time of the scan's last payload (zero for files).
    pub timestamp: Duration,
    /// Points that did not fit the cloud and were dropped.
    pub dropped_points: usize,
}

/// Errors of a scan source.
#[derive(Debug, thiserror::Error)]
pub enum ScanSourceError {
    /// The payload source failed (including silence of a live sensor).
    #[error(transparent)]
    Payload(#[from] SourceError),
    /// A scan file failed to load.
    #[error(transparent)]
    File(#[from] ScanError),
    /// The stream's sensor model contradicts the configuration, or cannot be told.
    #[error("sensor: {0}")]
    Refused(#[from] StreamRefusal),
}

/// A source of scans.
pub trait ScanSource {
    /// Fill `cloud` with the next scan; `Ok(None)` at the end.
    fn next_scan(&mut self, cloud: &mut PointCloud) -> Result<Option<ScanInfo>, ScanSourceError>;
}

/// Revolutions assembled from a payload source.
pub struct PacketScans<S: PayloadSource> {
    source: S,
    assembler: ScanAssembler,
    index: u64,
    finished: bool,
}

impl<S: PayloadSource> PacketScans<S> {
    /// Assemble revolutions of `source` with `assembler`.
    pub fn new(source: S, assembler: ScanAssembler) -> Self {
        PacketScans { source, assembler, index: 0, finished: false }
    }

    /// The assembler (for its statistics).
    pub fn assembler(&self) -> &ScanAssembler {
        &self.assembler
    }

    /// The payload source.
    pub fn source(&self) -> &S {
        &self.source
    }
}

impl<S: PayloadSource> ScanSource for PacketScans<S> {
    fn next_scan(&mut self, cloud: &mut PointCloud) -> Result<Option<ScanInfo>, ScanSourceError> {
        if self.finished {
            return Ok(None);
        }
        loop {
            if let Some(refusal) = self.assembler.refusal() {
                self.finished = true;
                return Err(refusal.clone().into());
            }
            let Some(received) = self.source.next_payload()? else {
                self.finished = true;
                let flushed = self.assembler.flush().map(|scan| fill_from_sensor(scan.points, cloud));
                if let Some(refusal) = self.assembler.refusal() {
                    return Err(refusal.clone().into());
                }
                let Some(dropped_points) = flushed else { return Ok(None) };
                self.index += 1;
                return Ok(Some(ScanInfo { index: self.index - 1, timestamp: Duration::ZERO, dropped_points }));
            };
            let timestamp = received.timestamp;
            if let Some(scan) = self.assembler.push(received.payload) {
                let dropped_points = fill_from_sensor(scan.points, cloud);
                self.index += 1;
                return Ok(Some(ScanInfo { index: self.index - 1, timestamp, dropped_points }));
            }
        }
    }
}

/// The .bin files of a folder, in name order.
pub struct KittiBinFolder {
    files: Vec<PathBuf>,
    next: usize,
}

impl KittiBinFolder {
    /// List `dir`'s .bin files.
    pub fn open(dir: &Path) -> Result<Self, ScanError> {
        let entries =
            std::fs::read_dir(dir).map_err(|source| ScanError::Io { path: dir.display().to_string(), source })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("bin")))
            .collect();
        files.sort();
        Ok(KittiBinFolder { files, next: 0 })
    }

    /// Number of files.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// True when the folder has no .bin file.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl ScanSource for KittiBinFolder {
    fn next_scan(&mut self, cloud: &mut PointCloud) -> Result<Option<ScanInfo>, ScanSourceError> {
        let Some(path) = self.files.get(self.next) else { return Ok(None) };
        self.next += 1;
        kitti_bin::read(path, cloud)?;
        Ok(Some(ScanInfo { index: self.next as u64 - 1, timestamp: Duration::ZERO, dropped_points: 0 }))
    }
}
