//! The live localizer on a UDP socket on 127.0.0.1 fed by this test: random datagrams (0..9000 bytes,
//! 800 a second) and position packets only are silence, so the outputs hear no-fix at the silence
//! rate and never a position; the shipped capture's data payloads then give fixes; junk again gives
//! no-fix again; resident memory stays flat over the phases.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevplace_edge::config::Config;
use bevplace_edge::fix::NoFixReason;
use bevplace_edge::live::{FixSink, Pipeline};

use crate::alone;
use crate::common::live::{demo_payloads, Collect, Heard};
use crate::common::root;

/// The localizer's silence timeout in this test (ms).
const SILENCE_MS: u64 = 400;

fn vm_rss_kb() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// (no-fix for silence, other no-fix, fixes) heard in `from..to`.
fn heard_between(heard: &Heard, from: Instant, to: Instant) -> (usize, usize, usize) {
    let heard = heard.lock().unwrap();
    let window = heard.iter().filter(|(t, _)| *t >= from && *t < to).map(|(_, f)| f);
    window.fold((0, 0, 0), |(s, o, f), fix| match &fix.fix {
        Ok(_) => (s, o, f + 1),
        Err(NoFixReason::SensorSilence) => (s + 1, o, f),
        Err(_) => (s, o + 1, f),
    })
}

fn fixes(heard: &Heard) -> usize {
    heard.lock().unwrap().iter().filter(|(_, f)| f.is_fix()).count()
}

/// Random datagrams of 0..9000 bytes, 800 a second, for `duration`.
fn send_junk(socket: &UdpSocket, to: &str, duration: Duration, seed: &mut u64) {
    let mut buf = vec![0u8; 9000];
    let start = Instant::now();
    let mut sent = 0u32;
    while start.elapsed() < duration {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let len = (*seed >> 33) as usize % 9000;
        for b in buf[..len].iter_mut() {
            *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *b = (*seed >> 56) as u8;
        }
        let _ = socket.send_to(&buf[..len], to);
        sent += 1;
        let due = Duration::from_micros(1250) * sent;
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

/// One 512-byte position packet every 0.3 s for `duration`.
fn send_position_packets(socket: &UdpSocket, to: &str, duration: Duration) {
    let mut packet = vec![0u8; 512];
    let sentence = b"$GPRMC,120000,A,4807.038,N,01131.000,E,0.0,0.0,140526,,*00\r\n";
    packet[206..206 + sentence.len()].copy_from_slice(sentence);
    let start = Instant::now();
    while start.elapsed() < duration {
        let _ = socket.send_to(&packet, to);
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// The demo's data payloads at about twice the recorded rate (the assembler goes by the packets'
/// own timestamps).
fn send_payloads(socket: &UdpSocket, to: &str, payloads: &[Vec<u8>]) {
    for chunk in payloads.chunks(16) {
        for p in chunk {
            let _ = socket.send_to(p, to);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Sets the stop flag when dropped, so that a failed assertion ends the localizer's run too.
struct StopOnDrop<'a>(&'a AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Wait (generously) until `done` holds.
fn wait_until(limit: Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    done()
}

#[test]
fn junk_datagrams_are_silence_and_real_payloads_give_fixes() {
    let _alone = alone();
    std::env::set_current_dir(root()).unwrap();
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let to = format!("127.0.0.1:{port}");
    let source = format!("source={{kind=\"udp\", bind=\"{to}\", silence_timeout_ms={SILENCE_MS}}}");
    // The global path's own fixes: each phase sends only 2 s of data, and with tracking the first
    // fix of a phase would wait for a global fix that may come after its last scan on a slow machine
    // (tests/it/track_live.rs covers silence with tracking).
    let config =
        Config::load(&root().join("config/replay-demo.toml"), &[source, "track.enabled=false".into()]).unwrap();
    let localizer = Pipeline::new(config).unwrap();
    bevplace_edge::memory::steady();
    let payloads = demo_payloads();
    let heard: Heard = Arc::new(Mutex::new(Vec::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    let phase = Duration::from_millis(2000);
    let expected = (phase.as_millis() as u64 / SILENCE_MS) as usize;

    std::thread::scope(|scope| {
        let run = scope.spawn(|| {
            let mut sinks: Vec<Box<dyn FixSink>> = vec![Box::new(Collect(heard.clone()))];
            localizer.run(&mut sinks, &stop)
        });
        let _stop = StopOnDrop(&stop);
        // The socket is bound once the silence of a quiet start is heard.
        assert!(wait_until(Duration::from_secs(30), || !heard.lock().unwrap().is_empty()), "no output at start");

        let t0 = Instant::now();
        send_junk(&sender, &to, phase, &mut seed);
        let t1 = Instant::now();
        let junk = heard_between(&heard, t0, t1);
        send_position_packets(&sender, &to, phase);
        let t2 = Instant::now();
        let position = heard_between(&heard, t1, t2);
        println!(
            "silence no-fix (other no-fix, fixes) in {:.1} s at a {SILENCE_MS} ms timeout (about {expected} \
             expected): junk {} ({}, {}), position packets {} ({}, {})",
            phase.as_secs_f64(),
            junk.0,
            junk.1,
            junk.2,
            position.0,
            position.1,
            position.2
        );
        assert_eq!((junk.1, junk.2), (0, 0), "junk gives silence only");
        assert_eq!((position.1, position.2), (0, 0), "position packets give silence only");
        assert!(junk.0 * 2 >= expected, "junk must be heard as silence at its rate: {junk:?}");
        assert!(position.0 * 2 >= expected, "position packets alone are silence: {position:?}");

        send_payloads(&sender, &to, &payloads);
        assert!(wait_until(Duration::from_secs(60), || fixes(&heard) >= 1), "the real payloads give a fix");
        let rss_warm = vm_rss_kb();

        let t3 = Instant::now();
        send_junk(&sender, &to, phase, &mut seed);
        let t4 = Instant::now();
        let again = heard_between(&heard, t3 + Duration::from_millis(SILENCE_MS), t4);
        let rss_junk = vm_rss_kb();
        println!("junk after the fixes: {} silence no-fix ({}, {})", again.0, again.1, again.2);
        assert!(again.0 >= 1, "junk after real data is silence again: {again:?}");

        let before = fixes(&heard);
        send_payloads(&sender, &to, &payloads);
        assert!(wait_until(Duration::from_secs(60), || fixes(&heard) > before), "fixes resume after junk");
        let rss_end = vm_rss_kb();
        stop.store(true, Ordering::Relaxed);
        let report = run.join().unwrap().unwrap();
        println!("VmRSS: {rss_warm} kB after the first fixes, {rss_junk} kB after junk, {rss_end} kB at the end");
        println!("{report:?}");
        assert!(rss_end.saturating_sub(rss_warm) < 32 * 1024, "memory grew from {rss_warm} kB to {rss_end} kB");
    });
}
