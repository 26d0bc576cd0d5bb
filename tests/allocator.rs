//! The binary's allocator (bevplace_edge::memory) as this test's global allocator: blocks keep their
//! contents across moves between its large-block range and the system allocator, zeroed blocks are
//! zero even where reused, and freed large blocks are reused instead of growing the range.

use std::sync::{Mutex, MutexGuard};

use bevplace_edge::config::TrackConfig;
use bevplace_edge::memory;
use bevplace_edge::register::Geometry;
use bevplace_edge::track::Tracker;

#[global_allocator]
static GLOBAL: memory::Allocator = memory::ALLOCATOR;

fn pattern(len: usize) -> Vec<u8> {
    (0..len).map(|i| (i * 7 + i / 4099) as u8).collect()
}

/// One test at a time: each sets the allocator's mode and reads the whole range.
fn alone() -> MutexGuard<'static, ()> {
    static ALONE: Mutex<()> = Mutex::new(());
    ALONE.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[test]
fn blocks_keep_contents_are_zeroed_and_reused() {
    let _alone = alone();
    memory::loading();
    memory::steady();

    // Small to large, large to larger, large to small: contents survive every move.
    let mut v = pattern(1000);
    v.extend_from_slice(&pattern(3 << 20)[1000..]);
    assert_eq!(v, pattern(3 << 20));
    v.extend_from_slice(&pattern(5 << 20)[3 << 20..]);
    assert_eq!(v, pattern(5 << 20));
    v.truncate(20_000);
    v.shrink_to_fit();
    assert_eq!(v, pattern(20_000));
    drop(v);

    // A reused block handed out zeroed reads as zeros.
    let dirty = vec![0xffu8; 2 << 20];
    drop(dirty);
    let zeroed = vec![0u8; 2 << 20];
    assert!(zeroed.iter().all(|&b| b == 0));
    drop(zeroed);

    // Freed blocks are taken again: 200 scans' worth of 1-8 MiB blocks do not grow the range.
    let Some(start) = memory::large_range() else {
        println!("SKIP allocator reuse: this build has no large-block range (mimalloc)");
        return;
    };
    for round in 0..200 {
        let blocks: Vec<Vec<u8>> = (1..=8).map(|mib| vec![round as u8; mib << 20]).collect();
        assert!(blocks.iter().all(|b| b[b.len() / 2] == round as u8));
    }
    let end = memory::large_range().unwrap();
    assert_eq!(end.lost, 0);
    assert_eq!(end.live, start.live);
    assert!(end.peak >= 36 << 20);
    assert!(
        end.extent <= start.extent.max(5 << 20) + (36 << 20) + (1 << 20),
        "range grew to {} bytes for 36 MiB live at most",
        end.extent
    );

    // A zeroed block is written only where the range handed out memory before: the rest of its
    // pages stay out of the resident set until used (a tracker's arena of 14 MB costs nothing idle).
    let mut seen = vec![0u8; (256 << 20) / 4096];
    let fresh = vec![0u8; 256 << 20];
    let resident = resident_bytes(&fresh, &mut seen);
    assert!(
        resident <= end.extent + (4 << 20),
        "{resident} bytes of a fresh 256 MiB zeroed block resident; at most the {} handed out before may be",
        end.extent
    );
    assert!(fresh.iter().step_by(4096).all(|&b| b == 0));
}

/// Bytes of `block`'s pages in memory (`seen`: one byte a page, filled by mincore).
fn resident_bytes(block: &[u8], seen: &mut [u8]) -> usize {
    let page = 4096;
    assert_eq!(block.as_ptr() as usize % page, 0, "large blocks start on a page");
    assert!(seen.len() * page >= block.len());
    // SAFETY: `block` is a live mapping of block.len() bytes and `seen` has a byte for each page.
    let rc = unsafe { libc::mincore(block.as_ptr() as *mut libc::c_void, block.len(), seen.as_mut_ptr()) };
    assert_eq!(rc, 0, "mincore failed");
    seen.iter().filter(|&&b| b & 1 == 1).count() * page
}

/// Resident bytes of the process (`/proc/self/statm`).
fn resident_now() -> usize {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: usize = statm.split_whitespace().nth(1).and_then(|f| f.parse().ok()).expect("statm's resident field");
    pages * 4096
}

#[test]
fn a_point_tracker_keeps_its_voxel_arena_out_of_memory_until_used() {
    let _alone = alone();
    memory::loading();
    memory::steady();
    let track = TrackConfig::default();
    let points = track.point_odometry().expect("the default tracks points");
    let before = resident_now();
    let tracker = Tracker::new(Geometry::kitti_published(), track.odometry(), Some((points, 57_600)), track.fuse());
    let grown = resident_now().saturating_sub(before);
    assert!(tracker.is_ok());
    // The default arena (60,000 voxels of 20 points) is 14.4 MB; the rest of a tracker about 6 MB.
    println!("a point tracker made {grown} bytes resident");
    assert!(grown < 10 << 20, "{grown} bytes resident after building a point tracker");
}
