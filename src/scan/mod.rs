//! Point clouds and their files: a fixed-capacity cloud, KITTI velodyne `.bin` and PCD.

mod cloud;
pub mod kitti_bin;
pub mod pcd;

pub use cloud::{CloudFull, Point, PointCloud};

/// Errors reading or writing a point cloud file.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What failed.
        source: std::io::Error,
    },
    /// The file's contents are malformed (bad length, header, field or value).
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The file holds more points than the cloud's fixed capacity.
    #[error("{path}: {points} points, but the cloud holds at most {capacity}")]
    TooManyPoints {
        /// The file.
        path: String,
        /// Points in the file.
        points: usize,
        /// The cloud's capacity.
        capacity: usize,
    },
}

impl ScanError {
    fn format(path: &str, reason: impl Into<String>) -> Self {
        ScanError::Format { path: path.to_string(), reason: reason.into() }
    }
}
