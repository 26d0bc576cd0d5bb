//! The process's memory policy with mimalloc, the binary's allocator (src/main.rs).
//!
//! tract allocates every intermediate of every scan. While the model and the map load, freed pages
//! go back to the system at once ([`loading`]), so that the million small blocks of parsing do not
//! stay resident; once loaded ([`steady`]) what was freed is handed back once, and from then on
//! mimalloc keeps its pages for reuse: a scan makes no system allocation calls (no mmap, munmap or
//! madvise), and the resident set stays at the largest scan's working set. Under another global
//! allocator (the tests' counting ones) these calls only touch mimalloc's own, unused heap.

/// `mi_option_purge_delay` of mimalloc.h (the same in mimalloc 2 and 3): milliseconds before freed
/// memory goes back to the system; 0 at once, -1 never.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Before loading: freed memory goes back to the system at once.
pub fn loading() {
    // SAFETY: mi_option_set takes any option id and value; an unknown id is ignored.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, 0) };
}

/// After loading: hand back what loading freed, then keep freed pages for reuse.
pub fn steady() {
    // SAFETY: plain calls into mimalloc's API, valid at any time on any thread.
    unsafe {
        libmimalloc_sys::mi_collect(true);
        libmimalloc_sys::mi_option_set(PURGE_DELAY, -1);
    }
}
