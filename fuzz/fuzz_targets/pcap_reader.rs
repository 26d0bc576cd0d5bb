//! Fuzz the pcap/pcapng replay: arbitrary bytes as a capture file, read to the end.
#![no_main]

use libfuzzer_sys::fuzz_target;

use bevplace_edge::sensor::PcapReplay;

fuzz_target!(|data: &[u8]| {
    let Ok(mut replay) = PcapReplay::new(std::io::Cursor::new(data)) else { return };
    let mut n = 0;
    while let Some(item) = replay.next_datagram() {
        if item.is_err() {
            break;
        }
        n += 1;
        if n > 100_000 {
            break;
        }
    }
});
