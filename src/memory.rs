//! The process's allocator and memory policy (src/main.rs installs [`ALLOCATOR`]).
//!
//! tract allocates every intermediate of every scan (about 14,000 blocks, 420 of them of 1 to 8 MiB).
//! The policy: while the model and the map load, freed memory goes back to the system ([`loading`]);
//! once loaded ([`steady`]), what loading freed is handed back once, and from then on freed memory is
//! kept for reuse, so that a scan makes no system calls for memory (no mmap, munmap, madvise or brk)
//! and the resident set stays at the largest scan's working set plus the allocator's fragmentation.
//!
//! - 64-bit glibc targets: blocks of 32 KiB or more in an address range of their own, lowest address
//!   first (`large.rs`); the others from glibc's allocator, one arena for all threads, no mappings of
//!   their own and no trimming after loading. Measured (docs/model.md, "Memory"): the range keeps the
//!   resident set of `run` about 40 MB below glibc's allocator alone, which was 80 MB below mimalloc.
//! - elsewhere (musl, whose allocator maps every large block; 32-bit glibc, which maps every block of
//!   more than 512 KiB): mimalloc, with purging at once while loading and never afterwards.
//!
//! At [`steady`] the binary's own code and read-only data are also handed back (`MADV_PAGEOUT` on its
//! read-only file mappings, Linux): most of those pages belong to the parsers and optimisers that only
//! loading runs; the code a scan runs is read back on its first use and stays.
//!
//! Where `MALLOC_ARENA_MAX`, `MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_` (glibc) or
//! `MIMALLOC_PURGE_DELAY` (mimalloc) is set in the environment, the allocator's own reading stands.

#[cfg(all(target_env = "gnu", target_pointer_width = "64"))]
mod large;

#[cfg(all(target_env = "gnu", target_pointer_width = "64"))]
mod policy {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::os::raw::c_int;

    use super::large;

    /// The binary's allocator: blocks of [`large::MIN_BLOCK`] or more from the large-block range
    /// (`large.rs`), the others from glibc.
    pub struct Allocator;
    /// The binary's allocator.
    pub const ALLOCATOR: Allocator = Allocator;

    // SAFETY: every block comes from `large` or from System and goes back to the one it came from
    // (`large::owns`); both return blocks of the layout's size and alignment.
    unsafe impl GlobalAlloc for Allocator {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            match large::alloc(layout.size(), layout.align()) {
                Some(ptr) => ptr,
                // SAFETY: the caller's layout, passed on.
                None => unsafe { System.alloc(layout) },
            }
        }

        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            match large::alloc_zeroed(layout.size(), layout.align()) {
                Some(ptr) => ptr,
                // SAFETY: the caller's layout, passed on.
                None => unsafe { System.alloc_zeroed(layout) },
            }
        }

        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            if large::owns(ptr) {
                large::dealloc(ptr, layout.size());
            } else {
                // SAFETY: a block System gave for this layout.
                unsafe { System.dealloc(ptr, layout) }
            }
        }

        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let ours = large::owns(ptr);
            if !ours && new_size < large::MIN_BLOCK {
                // SAFETY: a block System gave for this layout, resized by System.
                return unsafe { System.realloc(ptr, layout, new_size) };
            }
            if ours && large::fits_in_place(layout.size(), new_size) {
                return ptr;
            }
            // SAFETY: the caller guarantees new_size > 0 and a valid size for this alignment.
            let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            // SAFETY: a fresh block of new_layout; the old block is valid for layout.size() bytes and
            // does not overlap it.
            unsafe {
                let new = self.alloc(new_layout);
                if !new.is_null() {
                    std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                    self.dealloc(ptr, layout);
                }
                new
            }
        }
    }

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

    pub(crate) fn loading() {
        large::release_freed();
        set(libc::M_ARENA_MAX, "MALLOC_ARENA_MAX", 1);
    }

    pub(crate) fn large_range() -> Option<super::LargeRange> {
        Some(large::usage())
    }

    pub(crate) fn steady() {
        large::keep_freed();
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

    pub(crate) fn loading() {
        set_purge_delay(0);
    }

    pub(crate) fn large_range() -> Option<super::LargeRange> {
        None
    }

    pub(crate) fn steady() {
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

/// After loading: hand back what loading freed and the code only loading ran, then keep freed memory
/// for reuse.
pub fn steady() {
    policy::steady();
    #[cfg(target_os = "linux")]
    release_code();
}

/// `MADV_PAGEOUT` on the read-only mappings of the running executable (kernels before 5.4 refuse it:
/// then the pages stay, as before). Returns the bytes advised.
#[cfg(target_os = "linux")]
fn release_code() -> usize {
    let (Ok(exe), Ok(maps)) = (std::fs::read_link("/proc/self/exe"), std::fs::read_to_string("/proc/self/maps")) else {
        return 0;
    };
    let mut advised = 0;
    for (start, end) in read_only_mappings(&maps, &exe.to_string_lossy()) {
        // SAFETY: a whole mapping of this process's executable file, never written (no write
        // permission): paging it out only makes its next read fault the page back in from the file.
        if unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_PAGEOUT) } == 0 {
            advised += end - start;
        }
    }
    log::debug!("handed back {} KiB of the executable's pages after loading", advised >> 10);
    advised
}

/// The (start, end) of the mappings of `path` in /proc/self/maps text that are not writable.
#[cfg(any(target_os = "linux", test))]
fn read_only_mappings(maps: &str, path: &str) -> Vec<(usize, usize)> {
    maps.lines()
        .filter_map(|line| {
            let mut fields = line.split_ascii_whitespace();
            let range = fields.next()?;
            let perms = fields.next()?;
            let name = fields.nth(3)?;
            if name != path || perms.as_bytes().get(1) != Some(&b'-') {
                return None;
            }
            let (start, end) = range.split_once('-')?;
            let (start, end) = (usize::from_str_radix(start, 16).ok()?, usize::from_str_radix(end, 16).ok()?);
            (start < end).then_some((start, end))
        })
        .collect()
}

/// What the large-block range (`large.rs`) holds, in bytes.
#[derive(Clone, Copy, Debug)]
pub struct LargeRange {
    /// In blocks now.
    pub live: usize,
    /// In blocks at most since loaded ([`steady`]).
    pub peak: usize,
    /// Below the highest block ever: the most of the range that can be resident.
    pub extent: usize,
    /// Freed but lost for reuse (more separate free ranges than could be tracked).
    pub lost: usize,
}

/// What the large-block range holds; None where the binary has none (mimalloc builds).
pub fn large_range() -> Option<LargeRange> {
    policy::large_range()
}

#[cfg(test)]
mod tests {
    use super::read_only_mappings;

    #[test]
    fn only_the_executables_unwritable_mappings_are_chosen() {
        let maps = "\
55d0a000-55d0b000 r--p 00000000 fe:01 123 /opt/bevplace-edge
55d0b000-55e0b000 r-xp 00001000 fe:01 123 /opt/bevplace-edge
55e0b000-55e1b000 rw-p 00101000 fe:01 123 /opt/bevplace-edge
55e1b000-55e2b000 r-xp 00000000 fe:01 124 /opt/bevplace-edge-old
7f00000-7f10000 rw-p 00000000 00:00 0
7f10000-7f20000 r-xp 00000000 fe:01 9 /usr/lib/libc.so.6
bad line
ffff-1000 r-xp 0 0 0 /opt/bevplace-edge
";
        assert_eq!(
            read_only_mappings(maps, "/opt/bevplace-edge"),
            vec![(0x55d0a000, 0x55d0b000), (0x55d0b000, 0x55e0b000)]
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_running_test_binary_has_code_to_hand_back() {
        let exe = std::fs::read_link("/proc/self/exe").unwrap();
        let maps = std::fs::read_to_string("/proc/self/maps").unwrap();
        let mappings = read_only_mappings(&maps, &exe.to_string_lossy());
        assert!(mappings.iter().any(|&(start, end)| {
            let here = the_running_test_binary_has_code_to_hand_back as *const () as usize;
            (start..end).contains(&here)
        }));
        // Kernels before 5.4 refuse MADV_PAGEOUT for every mapping; others take all of them.
        let total: usize = mappings.iter().map(|(start, end)| end - start).sum();
        assert!([0, total].contains(&super::release_code()));
    }
}
