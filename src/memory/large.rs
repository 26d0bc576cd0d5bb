//! Large blocks (at least [`MIN_BLOCK`]) in an address range of their own, placed lowest address
//! first.
//!
//! tract allocates every intermediate of a scan afresh (about 14,000 blocks, 840 MiB a scan). In
//! glibc's one arena the large ones interleave with the small blocks of every thread, so that a
//! freed large block often cannot take the next one and the arena grows instead. Here the large
//! blocks alone share one reserved range (one `mmap`; a page takes memory only once written),
//! carved first-fit from the lowest free address, freed neighbours merged: the pages in use stay
//! close to the largest working set. Once loaded ([`keep_freed`]) freed pages are kept for reuse, so
//! a scan makes no system call for them.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Smallest block served here. Measured on `run` with a 3000-entry map (docs/model.md, "Memory"):
/// 32 KiB left the lowest resident set; 128 KiB (glibc's default for mapping a block) 3 MB more,
/// 512 KiB 13 MB more, 8 and 16 KiB no lower.
pub(crate) const MIN_BLOCK: usize = 32 << 10;
/// Blocks are whole pages.
const PAGE: usize = 4096;
/// Address range reserved for large blocks (no memory is committed until a page is written). Where
/// it cannot be reserved (a `ulimit -v`, strict overcommit) or is full, blocks come from glibc.
const RESERVE: usize = 4 << 30;
/// Most free ranges tracked at once (a scan has a few hundred large blocks live at most).
const MAX_FREE: usize = 4096;

/// A free range, `[start, start + len)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Range {
    start: usize,
    len: usize,
}

impl Range {
    const EMPTY: Range = Range { start: 0, len: 0 };

    fn end(self) -> usize {
        self.start + self.len
    }

    /// The smallest range holding both.
    fn hull(self, other: Range) -> Range {
        match (self.len, other.len) {
            (0, _) => other,
            (_, 0) => self,
            _ => {
                let start = self.start.min(other.start);
                Range { start, len: self.end().max(other.end()) - start }
            }
        }
    }

    /// The part of `self` inside `other`.
    fn within(self, other: Range) -> Range {
        let (start, end) = (self.start.max(other.start), self.end().min(other.end()));
        if start < end {
            Range { start, len: end - start }
        } else {
            Range::EMPTY
        }
    }
}

/// The free ranges of an address range: sorted by address, none adjacent to another.
struct FreeList<const N: usize> {
    free: heapless::Vec<Range, N>,
    /// End of the highest range ever taken: every address above it is untouched.
    high: usize,
}

impl<const N: usize> FreeList<N> {
    const fn new() -> Self {
        FreeList { free: heapless::Vec::new(), high: 0 }
    }

    fn init(&mut self, start: usize, len: usize) {
        self.free.clear();
        let _ = self.free.push(Range { start, len });
        self.high = start;
    }

    /// The lowest free range of `len` bytes, or None.
    fn take(&mut self, len: usize) -> Option<usize> {
        let i = self.free.iter().position(|r| r.len >= len)?;
        let range = self.free[i];
        if range.len == len {
            self.free.remove(i);
        } else {
            self.free[i] = Range { start: range.start + len, len: range.len - len };
        }
        self.high = self.high.max(range.start + len);
        Some(range.start)
    }

    /// Give back `[start, start + len)`; false where it could not be tracked (no room for another
    /// separate range): it is then lost for reuse.
    fn give(&mut self, start: usize, len: usize) -> bool {
        let free = &mut self.free;
        let i = free.partition_point(|r| r.start < start);
        let joins_prev = i > 0 && free[i - 1].start + free[i - 1].len == start;
        let joins_next = i < free.len() && start + len == free[i].start;
        match (joins_prev, joins_next) {
            (true, true) => {
                free[i - 1].len += len + free[i].len;
                free.remove(i);
            }
            (true, false) => free[i - 1].len += len,
            (false, true) => free[i] = Range { start, len: len + free[i].len },
            (false, false) => return free.insert(i, Range { start, len }).is_ok(),
        }
        true
    }

    /// The free ranges below [`FreeList::high`] (the ones whose pages may be resident).
    fn touched_free(&self) -> impl Iterator<Item = Range> + '_ {
        self.free.iter().filter(|r| r.start < self.high).map(|r| Range { len: r.len.min(self.high - r.start), ..*r })
    }
}

struct Region {
    list: FreeList<MAX_FREE>,
    /// Set when the range could not be reserved: every block then goes to the system allocator.
    unavailable: bool,
    /// Whether freed pages go back to the system at once (while loading).
    release_on_free: bool,
    /// A range holding every page that was freed without going back to the system: the only pages
    /// a new block can find written (the others were never used or read as zeros again).
    written: Range,
}

static REGION: Mutex<Region> =
    Mutex::new(Region { list: FreeList::new(), unavailable: false, release_on_free: true, written: Range::EMPTY });
/// The reserved range, `[BASE, BASE + RESERVE)`; 0 until reserved.
static BASE: AtomicUsize = AtomicUsize::new(0);
/// Bytes freed that could not be tracked: lost for reuse.
static LOST: AtomicUsize = AtomicUsize::new(0);
/// Bytes in blocks now, and the most at any time since [`keep_freed`].
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn region() -> std::sync::MutexGuard<'static, Region> {
    REGION.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn pages(size: usize) -> usize {
    size.div_ceil(PAGE) * PAGE
}

/// Whether `ptr` was allocated here.
pub(crate) fn owns(ptr: *mut u8) -> bool {
    let base = BASE.load(Ordering::Relaxed);
    base != 0 && (ptr as usize).wrapping_sub(base) < RESERVE
}

/// A block of `size` bytes (at least [`MIN_BLOCK`]) aligned to `align`, or None where the caller
/// must ask the system allocator (smaller block, alignment above a page, range full or unavailable).
pub(crate) fn alloc(size: usize, align: usize) -> Option<*mut u8> {
    take(size, align).map(|(ptr, _)| ptr)
}

/// [`alloc`] for a block that must read as zeros. Only the part that can hold old contents is
/// zeroed, so that the pages of a fresh block stay out of the resident set until used.
pub(crate) fn alloc_zeroed(size: usize, align: usize) -> Option<*mut u8> {
    let (ptr, written) = take(size, align)?;
    // SAFETY: `written` lies within the block, which is writable and ours.
    unsafe { (written.start as *mut u8).write_bytes(0, written.len) };
    Some(ptr)
}

/// A block, and the part of it whose pages may have been written before.
fn take(size: usize, align: usize) -> Option<(*mut u8, Range)> {
    if size < MIN_BLOCK || align > PAGE {
        return None;
    }
    let mut region = region();
    if region.unavailable {
        return None;
    }
    if BASE.load(Ordering::Relaxed) == 0 {
        let Some(base) = reserve() else {
            region.unavailable = true;
            return None;
        };
        region.list.init(base, RESERVE);
        BASE.store(base, Ordering::Relaxed);
    }
    let start = region.list.take(pages(size))?;
    let written = Range { start, len: size }.within(region.written);
    let live = LIVE.fetch_add(pages(size), Ordering::Relaxed) + pages(size);
    PEAK.fetch_max(live, Ordering::Relaxed);
    Some((start as *mut u8, written))
}

/// Return a block of `size` bytes that [`alloc`] gave.
pub(crate) fn dealloc(ptr: *mut u8, size: usize) {
    let (start, len) = (ptr as usize, pages(size));
    LIVE.fetch_sub(len, Ordering::Relaxed);
    let mut region = region();
    if region.release_on_free {
        release(Range { start, len });
    } else {
        region.written = region.written.hull(Range { start, len });
    }
    if !region.list.give(start, len) {
        LOST.fetch_add(len, Ordering::Relaxed);
    }
}

/// Whether a block of `old` bytes from here can stay where it is at `new` bytes.
pub(crate) fn fits_in_place(old: usize, new: usize) -> bool {
    new >= MIN_BLOCK && pages(new) == pages(old)
}

/// From now on freed pages go back to the system at once (the state at start); those kept so far go
/// back now.
pub(crate) fn release_freed() {
    let mut region = region();
    region.list.touched_free().for_each(release);
    region.written = Range::EMPTY;
    region.release_on_free = true;
}

/// From now on keep freed pages for reuse; first hand back those freed so far (what loading used).
pub(crate) fn keep_freed() {
    let mut region = region();
    region.release_on_free = false;
    PEAK.store(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
    region.list.touched_free().for_each(release);
    region.written = Range::EMPTY;
}

/// What the range holds now.
pub(crate) fn usage() -> super::LargeRange {
    let high = region().list.high;
    super::LargeRange {
        live: LIVE.load(Ordering::Relaxed),
        peak: PEAK.load(Ordering::Relaxed),
        extent: high.saturating_sub(BASE.load(Ordering::Relaxed)),
        lost: LOST.load(Ordering::Relaxed),
    }
}

fn reserve() -> Option<usize> {
    // SAFETY: a fresh private anonymous mapping at an address of the kernel's choosing; nothing else
    // refers to it.
    let ptr = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            RESERVE,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_NORESERVE,
            -1,
            0,
        )
    };
    (ptr != libc::MAP_FAILED).then_some(ptr as usize)
}

fn release(range: Range) {
    // SAFETY: the pages lie in the reserved range and belong to no block; after MADV_DONTNEED they
    // read as zeros when next used.
    unsafe { libc::madvise(range.start as *mut libc::c_void, range.len, libc::MADV_DONTNEED) };
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ranges<const N: usize>(list: &FreeList<N>) -> Vec<(usize, usize)> {
        list.free.iter().map(|r| (r.start, r.len)).collect()
    }

    #[test]
    fn takes_the_lowest_range_that_fits_and_merges_what_comes_back() {
        let mut list = FreeList::<8>::new();
        list.init(1000, 100);
        let a = list.take(10).unwrap();
        let b = list.take(20).unwrap();
        let c = list.take(10).unwrap();
        assert_eq!((a, b, c), (1000, 1010, 1030));
        assert_eq!(list.high, 1040);
        assert!(list.give(b, 20));
        assert_eq!(ranges(&list), [(1010, 20), (1040, 60)]);
        // A smaller block goes into the lower hole, a larger one above it.
        assert_eq!(list.take(5), Some(1010));
        assert_eq!(list.take(30), Some(1040));
        assert_eq!(ranges(&list), [(1015, 15), (1070, 30)]);
        // Freed neighbours on both sides merge into one range.
        assert!(list.give(a, 10));
        assert!(list.give(1010, 5));
        assert_eq!(ranges(&list), [(1000, 30), (1070, 30)]);
        assert!(list.give(c, 10));
        assert!(list.give(1040, 30));
        assert_eq!(ranges(&list), [(1000, 100)]);
        assert_eq!(list.high, 1070);
        assert_eq!(list.take(101), None);
        assert_eq!(list.take(100), Some(1000));
        assert!(list.free.is_empty());
    }

    #[test]
    fn a_range_with_no_room_to_be_tracked_is_reported_lost() {
        let mut list = FreeList::<2>::new();
        list.init(0, 100);
        let blocks: Vec<usize> = (0..5).map(|_| list.take(10).unwrap()).collect();
        assert!(list.give(blocks[0], 10));
        assert!(!list.give(blocks[2], 10), "a third separate range does not fit a list of two");
        assert!(list.give(blocks[1], 10), "merging with a tracked neighbour needs no room");
        assert_eq!(ranges(&list), [(0, 20), (50, 50)]);
    }

    #[test]
    fn ranges_join_into_their_hull_and_cut_to_their_overlap() {
        let (a, b) = (Range { start: 100, len: 50 }, Range { start: 300, len: 10 });
        assert_eq!(a.hull(b), Range { start: 100, len: 210 });
        assert_eq!(Range::EMPTY.hull(b), b);
        assert_eq!(a.hull(Range::EMPTY), a);
        assert_eq!(Range { start: 120, len: 100 }.within(a), Range { start: 120, len: 30 });
        assert_eq!(Range { start: 0, len: 120 }.within(a), Range { start: 100, len: 20 });
        assert_eq!(b.within(a), Range::EMPTY);
        assert_eq!(a.within(Range::EMPTY), Range::EMPTY);
    }

    #[test]
    fn only_free_ranges_below_the_highest_block_count_as_touched() {
        let mut list = FreeList::<8>::new();
        list.init(0, 1000);
        let a = list.take(100).unwrap();
        let _b = list.take(100).unwrap();
        assert!(list.give(a, 100));
        let touched: Vec<Range> = list.touched_free().collect();
        assert_eq!(touched, [Range { start: 0, len: 100 }]);
    }
}
