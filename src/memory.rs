//! The process's allocator and memory policy (src/main.rs installs [`ALLOCATOR`]).
//!
//! tract allocates every intermediate of every scan (about 14,000 blocks, 420 of them of 1 to 8 MiB).
//! The policy: while the model and the map load, freed memory goes back to the system ([`loading`]);
//! once loaded ([`steady`]), what loading freed is handed back once, and from then on freed memory is
//! kept for reuse, so that a scan makes no system calls for memory (no mmap, munmap, madvise or brk)
//! and the resident set stays at the largest scan's working set plus the allocator's fragmentation.
//!
//! - 64-bit glibc targets: glibc's allocator, one arena for all threads, blocks up to 32 MiB from the
//!   arena instead of their own mappings, and no trimming after loading. Measured against mimalloc
//!   (docs/model.md, "Memory"), it keeps the resident set of `run` about 80 MB lower.
//! - elsewhere (musl, whose allocator maps every large block; 32-bit glibc, which maps every block of
//!   more than 512 KiB): mimalloc, with purging at once while loading and never afterwards.
//!
//! Where `MALLOC_ARENA_MAX`, `MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_` (glibc) or
//! `MIMALLOC_PURGE_DELAY` (mimalloc) is set in the environment, the allocator's own reading stands.

#[cfg(all(target_env = "gnu", target_pointer_width = "64"))]
mod policy {
    use std::os::raw::c_int;

    /// The binary's allocator: glibc's.
    pub type Allocator = std::alloc::System;
    /// The binary's allocator.
    pub const ALLOCATOR: Allocator = std::alloc::System;

    /// Largest block served from the arena (glibc's upper limit on 64-bit).
    const MMAP_THRESHOLD: c_int = 32 << 20;

    fn set(param: c_int, env: &str, value: c_int) {
        if std::env::var_os(env).is_none() {
            // SAFETY: mallopt takes any parameter and value and reports a refusal by returning 0.
            if unsafe { libc::mallopt(param, value) } == 0 {
                log::warn!("glibc refused mallopt({param}, {value})");
            }
        }
    }

    pub fn loading() {
        set(libc::M_ARENA_MAX, "MALLOC_ARENA_MAX", 1);
    }

    pub fn steady() {
        // SAFETY: malloc_trim only returns free memory to the system; valid at any time.
        unsafe { libc::malloc_trim(0) };
        set(libc::M_MMAP_THRESHOLD, "MALLOC_MMAP_THRESHOLD_", MMAP_THRESHOLD);
        set(libc::M_TRIM_THRESHOLD, "MALLOC_TRIM_THRESHOLD_", c_int::MAX);
    }
}

#[cfg(not(all(target_env = "gnu", target_pointer_width = "64")))]
mod policy {
    /// The binary's allocator: mimalloc.
    pub type Allocator = mimalloc::MiMalloc;
    /// The binary's allocator.
    pub const ALLOCATOR: Allocator = mimalloc::MiMalloc;

    /// `mi_option_purge_delay` of mimalloc.h (the same in mimalloc 2 and 3): milliseconds before freed
    /// memory goes back to the system; 0 at once, -1 never.
    const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

    fn set_purge_delay(ms: std::os::raw::c_long) {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            // SAFETY: mi_option_set takes any option id and value; an unknown id is ignored.
            unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, ms) };
        }
    }

    pub fn loading() {
        set_purge_delay(0);
    }

    pub fn steady() {
        // SAFETY: a plain call into mimalloc's API, valid at any time on any thread.
        unsafe { libmimalloc_sys::mi_collect(true) };
        set_purge_delay(-1);
    }
}

pub use policy::{Allocator, ALLOCATOR};

/// Before loading (at start, before any thread): freed memory goes back to the system.
pub fn loading() {
    policy::loading();
}

/// After loading: hand back what loading freed, then keep freed memory for reuse.
pub fn steady() {
    policy::steady();
}
