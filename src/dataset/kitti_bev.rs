//! A sequence folder as the BEVPlace authors lay it out: `imgs/NNNNNN.png` and `pose.txt`
//! (N x 12, a 3x4 pose per frame; the planar position is columns 3 and 7).

use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Errors opening a sequence folder.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The content is not what the layout promises.
    #[error("{path}: {reason}")]
    Format {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// An end-exclusive frame range `A..B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRange {
    /// First frame.
    pub(crate) start: usize,
    /// One past the last frame.
    pub(crate) end: usize,
}

impl FrameRange {
    /// The frame indices.
    pub(crate) fn iter(&self) -> std::ops::Range<usize> {
        self.start..self.end
    }

    /// Number of frames.
    pub(crate) fn len(&self) -> usize {
        self.end.saturating_sub(self.start)
    }

    /// True when the range holds no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl FromStr for FrameRange {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (a, b) = s.split_once("..").ok_or_else(|| format!("frame range '{s}' is not of the form A..B"))?;
        let start = a.trim().parse().map_err(|_| format!("bad range start '{a}'"))?;
        let end = b.trim().parse().map_err(|_| format!("bad range end '{b}'"))?;
        if end <= start {
            return Err(format!("frame range '{s}' is empty"));
        }
        Ok(FrameRange { start, end })
    }
}

/// A BEV image sequence: image paths in frame order and planar positions (metres).
#[derive(Debug, Clone)]
pub struct BevSequence {
    dir: PathBuf,
    images: Vec<PathBuf>,
    positions: Vec<[f64; 2]>,
}

impl BevSequence {
    /// Open `dir` (containing `imgs/` and `pose.txt`); the image and pose counts must agree.
    pub(crate) fn open(dir: &Path) -> Result<Self, DatasetError> {
        let img_dir = dir.join("imgs");
        let entries =
            std::fs::read_dir(&img_dir).map_err(|source| DatasetError::Io { path: img_dir.clone(), source })?;
        let mut images = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|source| DatasetError::Io { path: img_dir.clone(), source })?;
            let path = entry.path();
            if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                images.push(path);
            }
        }
        images.sort();
        let positions = read_positions(&dir.join("pose.txt"))?;
        if images.len() != positions.len() {
            return Err(DatasetError::Format {
                path: dir.to_path_buf(),
                reason: format!("{} images but {} poses", images.len(), positions.len()),
            });
        }
        Ok(BevSequence { dir: dir.to_path_buf(), images, positions })
    }

    /// The folder.
    pub(crate) fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of frames.
    pub(crate) fn len(&self) -> usize {
        self.images.len()
    }

    /// True when the sequence has no frame.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// Image file of a frame.
    pub(crate) fn image(&self, frame: usize) -> &Path {
        &self.images[frame]
    }

    /// Planar position (x, y) of a frame.
    pub(crate) fn position(&self, frame: usize) -> [f64; 2] {
        self.positions[frame]
    }

    /// Check that a range lies inside the sequence.
    pub(crate) fn check_range(&self, range: FrameRange) -> Result<(), DatasetError> {
        if range.end > self.len() {
            return Err(DatasetError::Format {
                path: self.dir.clone(),
                reason: format!("frames {}..{} requested, the sequence has {}", range.start, range.end, self.len()),
            });
        }
        Ok(())
    }
}

/// A pose from a KITTI-layout pose file: position and heading about the vertical axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Planar position (m): columns 3 and 7.
    pub position: [f64; 2],
    /// Height (m): column 11.
    pub(crate) z: f64,
    /// Heading (rad, counter-clockwise from the x axis): atan2 of the rotation's first column.
    pub yaw: f64,
}

/// Planar positions from a KITTI-layout pose file (12 numbers a line; columns 3 and 7).
pub fn read_positions(path: &Path) -> Result<Vec<[f64; 2]>, DatasetError> {
    Ok(read_poses(path)?.into_iter().map(|p| p.position).collect())
}

/// Poses from a KITTI-layout pose file (12 numbers a line: a row-major 3x4 [R | t]).
pub fn read_poses(path: &Path) -> Result<Vec<Pose>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let values: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let bad = |reason: String| DatasetError::Format {
            path: path.to_path_buf(),
            reason: format!("line {}: {reason}", n + 1),
        };
        let values = values.map_err(|e| bad(e.to_string()))?;
        if values.len() != 12 {
            return Err(bad(format!("{} values, expected 12", values.len())));
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(bad("non-finite value".into()));
        }
        out.push(Pose { position: [values[3], values[7]], z: values[11], yaw: values[4].atan2(values[0]) });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ranges() {
        assert_eq!("0..3000".parse::<FrameRange>().unwrap(), FrameRange { start: 0, end: 3000 });
        assert!("5..5".parse::<FrameRange>().is_err());
        assert!("a..3".parse::<FrameRange>().is_err());
        assert!("7".parse::<FrameRange>().is_err());
    }

    #[test]
    fn reads_pose_columns_and_rejects_bad_lines() {
        let dir = std::env::temp_dir().join(format!("poses-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("pose.txt");
        std::fs::write(&path, "1 0 0 2.5 0 1 0 0 0 0 1 -3.5\n1 0 0 1 0 1 0 7 0 0 1 0\n").unwrap();
        assert_eq!(read_positions(&path).unwrap(), vec![[2.5, 0.0], [1.0, 7.0]]);
        std::fs::write(&path, "0 -1 0 2.5 1 0 0 0 0 0 1 -3.5\n").unwrap();
        let pose = read_poses(&path).unwrap()[0];
        assert_eq!((pose.z, pose.yaw), (-3.5, std::f64::consts::FRAC_PI_2));
        std::fs::write(&path, "1 0 0 2.5\n").unwrap();
        assert!(read_positions(&path).is_err());
        std::fs::write(&path, "1 0 0 nan 0 1 0 0 0 0 1 0\n").unwrap();
        assert!(read_positions(&path).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
