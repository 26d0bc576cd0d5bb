//! Evaluation: place-recognition recall, batch description and the descriptor cache that makes
//! re-runs instant.

#[cfg(feature = "onnx")]
mod batch;
mod cache;
mod drive;
mod localization;
#[cfg(feature = "lab")]
mod plots;
mod retrieval;

#[cfg(feature = "onnx")]
pub(crate) use batch::{describe_images, describe_paths, Described};
pub(crate) use cache::DescriptorCache;
pub(crate) use drive::{quantile, relative_drift};
pub(crate) use localization::{
    error_stats, evaluate_queries, precision_recall, within_3_sigma, PrPoint, QueryOutcome, SigmaShare, Within3Sigma,
};
#[cfg(feature = "lab")]
pub(crate) use plots::{write_plots, write_trajectory};
pub(crate) use retrieval::recall;

/// The paper's evaluation radius (m): a map entry within it of a query is a true match.
pub(crate) const POSITIVE_M: f64 = 5.0;

/// A registered pose is a success within these errors (m, degrees), a wrong pose beyond them.
pub(crate) const POSE_SUCCESS: (f64, f64) = (2.0, 5.0);

/// Where the evaluation commands and `map build` keep their descriptor caches by default.
pub(crate) const DEFAULT_CACHE_DIR: &str = "target/descriptor-cache";
