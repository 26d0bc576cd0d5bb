//! Position from a descriptor: top-1 retrieval, distance recovery through the references' mappings,
//! trilateration. A fix always carries its quality.

mod accept;
mod estimate;
mod helper;
mod locator;
mod trilaterate;

pub(crate) use accept::AcceptRule;
pub use estimate::{estimate, locate, references, retrieve, EstimateParams, NoFix, Reference, Scratch};
pub(crate) use locator::{LocateTimes, Locator, LocatorError, PoseParams};
pub use trilaterate::SolveError;
