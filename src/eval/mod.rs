//! Evaluation: place-recognition recall and the descriptor cache that makes re-runs instant.

mod cache;

mod retrieval;

pub use cache::{content_key, CacheError, DescriptorCache};
pub use retrieval::{recall, RecallReport};
