//! The project's own kernels for the operations where tract's are the bottleneck (issue #28),
//! each checked against tract's operator on the same shapes.

pub mod conv5;
pub mod group;
pub mod group_graph;
pub mod group_swap;
pub mod swap;

/// Multiply-adds below which a kernel's run stays on the calling thread: handing work to the pool
/// and waiting for it costs about 0.02 ms (`examples/conv_bench`), the time of about 2 M
/// multiply-adds.
const MIN_SPLIT: usize = 1 << 22;

/// Whether this CPU has AVX-512F (false off x86-64).
fn avx512f_here() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
fn avx2_fma_here() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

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
