//! The live UDP source through the binary (issue 27 item 8): a VLP-16 stream whose first five data
//! packets are zero-filled is localised, not refused; datagrams from an address other than
//! `source.sensor_ip` are counted and named in the summary.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use crate::common::live::demo_payloads;
use crate::common::run::Run;

/// Datagrams the test sends from another address.
const FOREIGN: usize = 5;

/// `payloads` to `to`, one every 0.7 ms (about twice the recorded rate; the assembler goes by the
/// packets' own timestamps).
fn send_paced(socket: &UdpSocket, to: &str, payloads: &[Vec<u8>]) {
    let start = Instant::now();
    for (i, p) in payloads.iter().enumerate() {
        socket.send_to(p, to).unwrap();
        if let Some(wait) = (Duration::from_micros(700) * i as u32).checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

#[test]
fn a_disturbed_start_is_localised_and_foreign_datagrams_are_reported() {
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let to = format!("127.0.0.1:{port}");
    let mut run = Run::start(&[format!("source={{kind=\"udp\", bind=\"{to}\", sensor_ip=\"127.0.0.1\"}}")]);
    // The first silence says the socket is bound.
    assert!(run.wait_for_log("sensor silent", Duration::from_secs(60)).is_some(), "the run never listened");
    let other = UdpSocket::bind("127.0.0.2:0").unwrap();
    for _ in 0..FOREIGN {
        other.send_to(&[0u8; 1206], &to).unwrap();
    }
    let mut payloads = demo_payloads();
    for p in payloads.iter_mut().take(10).step_by(2) {
        p.fill(0);
    }
    send_paced(&UdpSocket::bind("127.0.0.1:0").unwrap(), &to, &payloads);
    std::thread::sleep(Duration::from_secs(1));
    run.terminate();
    let (status, stdout, _) = run.wait(Duration::from_secs(10)).expect("the run did not end within 10 s of SIGTERM");
    let log: Vec<String> = run.log.iter().collect();
    let errors: Vec<&String> = log.iter().filter(|l| l.contains("ERROR")).collect();
    assert!(status.success(), "{status}: {stdout} {errors:#?}");
    let scans: u64 = stdout.split(' ').next().and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(scans >= 30, "{stdout}");
    let says = format!("{FOREIGN} datagrams from other addresses dropped, e.g. 127.0.0.2");
    assert!(stdout.contains(&says), "{stdout}");
    assert!(log.iter().any(|l| l.contains("WARN") && l.contains("127.0.0.2")), "{log:#?}");
}
