//! The project's own kernels for the operations where tract's are the bottleneck (issue #28),
//! each checked against tract's operator on the same shapes.

pub mod conv5;
pub mod group;
pub mod group_graph;
pub mod group_swap;
pub mod swap;

/// Which kernels an optimised graph runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// tract's own everywhere.
    Tract,
    /// The project's where they measured faster than tract's at this many inference threads
    /// ([`swap::swap_convolutions`], [`group_swap::swap_group_convolutions`]), tract's elsewhere.
    Project {
        /// Threads of one inference call (the plan's executor).
        threads: usize,
    },
}
