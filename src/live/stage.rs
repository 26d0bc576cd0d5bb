//! Which pipeline stage the current thread is running, for diagnostics and allocation accounting
//! (a counting allocator can attribute each allocation to a stage without allocating itself).

use std::cell::Cell;

/// A pipeline stage (or part of one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Stage {
    /// Not a pipeline thread.
    None = 0,
    /// Receiving packets and assembling revolutions.
    Receive = 1,
    /// Projecting points to the BEV image.
    Bev = 2,
    /// The inference stage outside the inference call.
    Model = 3,
    /// Inside the model's inference call.
    Inference = 4,
    /// Matching, estimating and writing the outputs.
    Estimate = 5,
}

thread_local! {
    static CURRENT: Cell<u8> = const { Cell::new(0) };
}

/// The stage of the calling thread.
pub fn current_stage() -> Stage {
    match CURRENT.try_with(Cell::get).unwrap_or(0) {
        1 => Stage::Receive,
        2 => Stage::Bev,
        3 => Stage::Model,
        4 => Stage::Inference,
        5 => Stage::Estimate,
        _ => Stage::None,
    }
}

/// Mark the calling thread as running `stage`; returns the previous mark.
pub(crate) fn enter(stage: Stage) -> Stage {
    let previous = current_stage();
    let _ = CURRENT.try_with(|c| c.set(stage as u8));
    previous
}
