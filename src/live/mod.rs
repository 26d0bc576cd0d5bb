//! The live localizer: configured stages in threads, bounded drop-oldest queues between them, fixes
//! handed to sinks.

mod detached;
mod emit;
mod outputs;
mod pipeline;
mod queue;
mod reopen;
mod setup;
mod sink;
mod stage;
mod watchdog;

pub use outputs::{configured_sinks, dronecan_sink};
pub use pipeline::{pipeline_from, Pipeline, RunError, RunReport};
pub use reopen::LinkCounts;
pub use sink::{FixSink, JsonLines};
pub(crate) use stage::enter;
pub use stage::{current_stage, Stage};
pub(crate) use watchdog::{feed_every, Notify, Watchdog};
