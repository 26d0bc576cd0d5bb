//! The live localizer seen from a test: a sink that keeps every output with its arrival time, the
//! demo capture's data payloads, and a reader that drains a pty.

use std::io::Read;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use bevplace_edge::fix::LiveFix;
use bevplace_edge::live::FixSink;
use bevplace_edge::sensor::pcap::{PcapReplay, DATA_PORT};

/// Every output heard, with when it arrived.
pub type Heard = Arc<Mutex<Vec<(Instant, LiveFix)>>>;

/// A sink that records into a [`Heard`].
pub struct Collect(pub Heard);

impl FixSink for Collect {
    fn name(&self) -> &str {
        "collect"
    }
    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        self.0.lock().unwrap().push((Instant::now(), fix.clone()));
        Ok(())
    }
}

/// The data payloads of the shipped demo capture.
pub fn demo_payloads() -> Vec<Vec<u8>> {
    let mut replay = PcapReplay::open(&super::root().join("models/demo/sim-vlp16.pcap")).expect("the demo capture");
    let mut payloads = Vec::new();
    while let Some(d) = replay.next_datagram() {
        let d = d.expect("the demo capture reads");
        if d.dst_port == DATA_PORT {
            payloads.push(d.payload.to_vec());
        }
    }
    payloads
}

/// Reads everything written to a pty master until every slave descriptor is closed.
pub fn drain(mut master: std::fs::File) -> JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        let mut chunk = [0u8; 4096];
        while let Ok(n) = master.read(&mut chunk) {
            if n == 0 {
                break;
            }
            bytes.extend_from_slice(&chunk[..n]);
        }
        bytes
    })
}
