//! The binary's allocator (bevplace_edge::memory) as this test's global allocator: blocks keep their
//! contents across moves between its large-block range and the system allocator, zeroed blocks are
//! zero even where reused, and freed large blocks are reused instead of growing the range.

use bevplace_edge::memory;

#[global_allocator]
static GLOBAL: memory::Allocator = memory::ALLOCATOR;

fn pattern(len: usize) -> Vec<u8> {
    (0..len).map(|i| (i * 7 + i / 4099) as u8).collect()
}

#[test]
fn blocks_keep_contents_are_zeroed_and_reused() {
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
}
