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
pub use batch::{describe_images, describe_paths, BatchError, Described};
pub use cache::{content_key, CacheError, DescriptorCache};
pub use drive::{quantile, relative_drift, DRIFT_LENGTHS_M};
pub use localization::{
    error_stats, evaluate_queries, precision_recall, within_3_sigma, PrPoint, QueryOutcome, SigmaShare, Within3Sigma,
};
#[cfg(feature = "lab")]
pub use plots::{write_plots, write_trajectory, PlotError};
pub use retrieval::{recall, RecallReport};
