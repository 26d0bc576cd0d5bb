//! The live localizer seen from a test: a sink that keeps every output with its arrival time, the
//! demo capture's data payloads, and a reader that drains a pty.

use std::io::Read;
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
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

/// Chunks read from a pty master with their arrival times.
pub type TimedChunks = Vec<(Instant, Vec<u8>)>;

/// Reads a pty master until every slave descriptor is closed or `stop` is set (then closes it):
/// the chunks with their arrival times.
pub fn drain_timed(master: std::fs::File, stop: Arc<AtomicBool>) -> JoinHandle<TimedChunks> {
    drain_timed_shared(master, stop, Arc::default())
}

/// [`drain_timed`], each chunk also pushed to `seen` as it arrives (for a test to watch).
pub fn drain_timed_shared(
    master: std::fs::File,
    stop: Arc<AtomicBool>,
    seen: Arc<std::sync::Mutex<TimedChunks>>,
) -> JoinHandle<TimedChunks> {
    std::thread::spawn(move || {
        let mut master = master;
        let mut chunk = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            let mut poll = libc::pollfd { fd: master.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            // SAFETY: one valid pollfd for the duration of the call.
            if unsafe { libc::poll(&mut poll, 1, 20) } <= 0 || poll.revents & (libc::POLLIN | libc::POLLHUP) == 0 {
                continue;
            }
            match master.read(&mut chunk) {
                Ok(n) if n > 0 => seen.lock().unwrap().push((Instant::now(), chunk[..n].to_vec())),
                _ => break,
            }
        }
        std::mem::take(&mut *seen.lock().unwrap())
    })
}

/// The bytes of `chunks` up to the last whole MAVLink 2 frame, and each frame's message id and
/// the arrival time of its last byte; a byte that is not a frame start fails the test.
pub fn timed_frames(chunks: &[(Instant, Vec<u8>)]) -> (Vec<u8>, Vec<(u32, Instant)>) {
    let (mut bytes, mut ends) = (Vec::new(), Vec::new());
    for (t, c) in chunks {
        bytes.extend_from_slice(c);
        ends.push((bytes.len(), *t));
    }
    let (mut at, mut frames) = (0, Vec::new());
    while at + 12 <= bytes.len() {
        assert_eq!(bytes[at], 0xFD, "byte {at} is not a MAVLink 2 start");
        let id = u32::from_le_bytes([bytes[at + 7], bytes[at + 8], bytes[at + 9], 0]);
        let end = at + 12 + usize::from(bytes[at + 1]) + if bytes[at + 2] & 1 == 1 { 13 } else { 0 };
        let Some((_, t)) = ends.iter().find(|(e, _)| *e >= end) else { break };
        frames.push((id, *t));
        at = end;
    }
    bytes.truncate(at);
    (bytes, frames)
}

/// Held by each live run whose checks depend on timing (fix latency, message rates, health states):
/// two of them at once on a 2-core machine starve each other's pipelines.
pub fn timed_run_alone() -> std::sync::MutexGuard<'static, ()> {
    static TIMED: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TIMED.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
