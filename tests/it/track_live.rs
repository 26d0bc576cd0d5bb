//! Tracking in the live localizer (`[track] enabled`, the default):
//! - the replay demo gives one fix per scan once localised, and ODOMETRY over a pty, decoded by
//!   pymavlink, carries each fix's body velocity, yaw and reset counter;
//! - a fault run on UDP (the demo's payloads, 3 s of silence, the payloads again: the capture looped,
//!   a jump back to its start) gives no-fix during the silence and re-localises after, every fix
//!   within 1 m of the simulator's truth.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevplace_edge::config::Config;
use bevplace_edge::dataset::read_poses;
use bevplace_edge::fix::FixQuality;
use bevplace_edge::fix::{LiveFix, NoFixReason};
use bevplace_edge::live::{configured_sinks, FixSink, Pipeline};
use bevplace_edge::output::geodetic::MapFrame;
use serde_json::Value;

use crate::autopilot_intake::ardupilot_timing;
use crate::common::live::{demo_payloads, drain, Collect, Heard};
use crate::common::{open_pty, python_has, root, run_serial_peer, Pty};

/// MAVLink 2 frames in a byte stream, by their framing.
fn frames(bytes: &[u8]) -> usize {
    let (mut at, mut n) = (0, 0);
    while at + 2 < bytes.len() && bytes[at] == 0xFD {
        at += 12 + bytes[at + 1] as usize + if bytes[at + 2] & 1 == 1 { 13 } else { 0 };
        n += 1;
    }
    n
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn every_scan_gets_a_fix_once_localised_and_odometry_carries_velocity() {
    let _alone = crate::common::live::timed_run_alone();
    if !python_has("track_live odometry", "pymavlink.dialects.v20.common") {
        return;
    }
    std::env::set_current_dir(root()).unwrap();
    let pty = open_pty().unwrap();
    let reader = drain(pty.master.try_clone().unwrap());
    // Half the recorded pace: the first global fix (one inference, about 0.4-1 s) comes back well
    // before the last scan even on a slow machine; the tracker goes by the capture's own clock. A
    // global query each half second of that clock: the 4 s capture has room for seven after the first,
    // so two corrections are applied however the first query's return falls between scans.
    let overrides = vec![
        format!("outputs.mavlink={{device=\"{}\", baud=921600, messages=[\"odometry\"], rate_hz=1e6}}", pty.path),
        "source.speed=0.5".into(),
        "track.global_interval_s=0.5".into(),
    ];
    let config = Config::load(&root().join("config/replay-demo.toml"), &overrides).unwrap();
    let localizer = Pipeline::new(config.clone()).unwrap();
    bevplace_edge::memory::steady();
    let mut sinks = configured_sinks(&config, localizer.map().header().origin).unwrap();
    let heard: Heard = Arc::new(Mutex::new(Vec::new()));
    sinks.push(Box::new(Collect(heard.clone())));
    let report = localizer.run(&mut sinks, &Arc::default()).unwrap();
    drop(sinks);
    let Pty { slave, master, .. } = pty;
    drop((slave, master));
    let bytes = reader.join().unwrap();
    let fixes: Vec<LiveFix> = heard.lock().unwrap().iter().map(|(_, f)| f.clone()).collect();
    println!("{report:?}");

    // One output per scan; from the first fix on, every scan is a tracked fix.
    assert_eq!(fixes.len() as u64, report.scans, "one output per scan");
    let first = fixes.iter().position(|f| f.is_fix()).expect("the demo localises");
    assert!(first < fixes.len() / 2, "localised only at scan {first}");
    for f in &fixes[first..] {
        assert_eq!(f.quality(), Some(FixQuality::Tracked), "scan {:?}: {:?}", f.scan, f.fix);
    }
    for f in &fixes[..first] {
        assert_eq!(f.fix, Err(NoFixReason::NotLocalised));
    }
    assert!(report.global.initialised == 1 && report.global.applied >= 2, "{:?}", report.global);

    let axes = MapFrame::new(localizer.map().header().origin).unwrap().axes;
    let expected: Vec<_> = fixes.iter().filter(|f| f.is_fix()).collect();
    let lines = run_serial_peer("mavlink_peer.py", &bytes, frames(&bytes));
    let (summary, messages) = lines.split_last().unwrap();
    assert_eq!(summary["errors"].as_i64(), Some(0), "{summary}");
    let odometry: Vec<&Value> = messages.iter().filter(|m| m["_msgid"] == 331).collect();
    assert_eq!(odometry.len(), expected.len(), "one ODOMETRY per fix");
    for (m, want) in odometry.iter().zip(&expected) {
        let fix = want.fix.as_ref().unwrap();
        let motion = fix.track.expect("a tracked fix has motion");
        // Body FRD: forward, right; yaw rate clockwise.
        assert!((num(&m["vx"]) - motion.velocity_body[0]).abs() < 1e-4, "{m} vs {motion:?}");
        assert!((num(&m["vy"]) + motion.velocity_body[1]).abs() < 1e-4, "{m} vs {motion:?}");
        assert!((num(&m["yawspeed"]) + motion.yaw_rate).abs() < 1e-5, "{m} vs {motion:?}");
        assert!(num(&m["velocity_covariance"][0]) > 0.0);
        let q: Vec<f64> = m["q"].as_array().unwrap().iter().map(num).collect();
        let yaw = 2.0 * q[3].atan2(q[0]);
        let d = (yaw - axes.yaw_map_to_ned(fix.yaw_rad.unwrap())).rem_euclid(std::f64::consts::TAU);
        assert!(d.min(std::f64::consts::TAU - d) < 1e-5, "yaw {yaw} vs {:?}", fix.yaw_rad);
        assert_eq!(m["reset_counter"].as_u64(), Some(want.reset_counter as u64));
    }
    // The demo drives at about 8 m/s straight ahead: the tracked velocity says so.
    let speeds: Vec<f64> = expected.iter().map(|f| f.fix.as_ref().unwrap().track.unwrap().velocity_body[0]).collect();
    let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
    assert!((mean - 8.0).abs() < 1.0, "mean forward speed {mean}");
    // Localised once, never reset: the counter stays at its first value.
    assert!(expected.iter().all(|f| f.reset_counter == expected[0].reset_counter));
    // What ArduPilot and PX4 make of each message: finite errors near the fix's own.
    let tracked: Vec<_> = expected.iter().map(|f| f.fix.as_ref().unwrap()).collect();
    let (checked, low, high) = crate::autopilot_intake::check_stream(&bytes, &tracked);
    let (dropped, unhealthy) = ardupilot_timing(&crate::autopilot_intake::odometry_messages(&bytes));
    assert_eq!((dropped, unhealthy), (0, 0), "ArduPilot drops {dropped} samples, {unhealthy} gaps over 300 ms");
    println!("ArduPilot/PX4 intake: {checked} ODOMETRY (tracked), posErr/sigma {low:.2}..{high:.2}, none dropped");
}

/// The payloads at half the recorded rate (3016 packets in 8 s: scans 0.2 s apart by the receive
/// clock, so a slow machine's first global fix still finds most of a pass to correct).
fn send_payloads(socket: &UdpSocket, to: &str, payloads: &[Vec<u8>]) {
    let start = Instant::now();
    for (i, chunk) in payloads.chunks(16).enumerate() {
        for p in chunk {
            let _ = socket.send_to(p, to);
        }
        let due = Duration::from_secs_f64(8.0 * (i + 1) as f64 * 16.0 / payloads.len() as f64);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

#[test]
fn silence_and_a_jump_give_no_fix_then_relocalise_without_inventing() {
    let _alone = crate::common::live::timed_run_alone();
    std::env::set_current_dir(root()).unwrap();
    let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let to = format!("127.0.0.1:{port}");
    let source = format!("source={{kind=\"udp\", bind=\"{to}\", silence_timeout_ms=500}}");
    let config = Config::load(&root().join("config/replay-demo.toml"), &[source]).unwrap();
    let localizer = Pipeline::new(config).unwrap();
    bevplace_edge::memory::steady();
    let truth = read_poses(&root().join("models/demo/sim-vlp16_poses.txt")).unwrap();
    let payloads = demo_payloads();
    let heard: Heard = Arc::new(Mutex::new(Vec::new()));
    let stop = Arc::new(AtomicBool::new(false));
    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    let (report, gap) = std::thread::scope(|scope| {
        let run = scope.spawn(|| {
            let mut sinks: Vec<Box<dyn FixSink>> = vec![Box::new(Collect(heard.clone()))];
            localizer.run(&mut sinks, &stop)
        });
        std::thread::sleep(Duration::from_millis(300));
        send_payloads(&sender, &to, &payloads);
        let gap_start = Instant::now();
        std::thread::sleep(Duration::from_secs(3));
        let gap_end = Instant::now();
        send_payloads(&sender, &to, &payloads);
        std::thread::sleep(Duration::from_secs(2));
        stop.store(true, Ordering::Relaxed);
        (run.join().unwrap().unwrap(), (gap_start, gap_end))
    });
    let heard = heard.lock().unwrap().clone();
    println!("{report:?}");
    // The silence: after the last scan of the first pass has gone out (1 s margin), only no-fix.
    let in_gap: Vec<&LiveFix> =
        heard.iter().filter(|(t, _)| *t > gap.0 + Duration::from_secs(1) && *t < gap.1).map(|(_, f)| f).collect();
    assert!(in_gap.len() >= 2, "the outputs hear the silence: {}", in_gap.len());
    assert!(in_gap.iter().all(|f| f.fix == Err(NoFixReason::SensorSilence)), "{in_gap:?}");
    // Both passes localise; the second after a re-localisation (a new track, a new correction).
    let before: Vec<&LiveFix> = heard.iter().filter(|(t, f)| *t < gap.0 && f.is_fix()).map(|(_, f)| f).collect();
    let after: Vec<&LiveFix> = heard.iter().filter(|(t, f)| *t > gap.1 && f.is_fix()).map(|(_, f)| f).collect();
    assert!(before.len() >= 10 && after.len() >= 10, "fixes before {} and after {}", before.len(), after.len());
    assert!(report.relocalisations >= 1, "{report:?}");
    assert!(after.iter().all(|f| f.fix.as_ref().unwrap().track.unwrap().resets >= 1));
    // Nothing invented: every fix lies within 1 m of the simulator's truth for its scan. The first
    // pass's scan k is truth frame k; the second pass numbers on from the first, where the assembler
    // closed the looped capture's revolution, so its offset (n - 1, n or n + 1 for n truth frames) is
    // the one that fits its fixes best; its errors must then meet the same bound.
    let n = truth.len() as u64;
    let error = |f: &LiveFix, offset: u64| {
        let fix = f.fix.as_ref().unwrap();
        let t = truth[((f.scan.unwrap() + n - offset) % n) as usize].position;
        (fix.position[0] - t[0]).hypot(fix.position[1] - t[1])
    };
    let median = |offset: u64| {
        let mut e: Vec<f64> = after.iter().map(|f| error(f, offset)).collect();
        e.sort_by(f64::total_cmp);
        e[e.len() / 2]
    };
    let offset = [n - 1, n, n + 1].into_iter().min_by(|a, b| median(*a).total_cmp(&median(*b))).unwrap() % n;
    let mut worst = 0f64;
    for (f, offset) in before.iter().map(|f| (f, 0)).chain(after.iter().map(|f| (f, offset))) {
        let err = error(f, offset);
        worst = worst.max(err);
        assert!(err < 1.0, "scan {:?}: fix {:?} is {err:.2} m from the truth", f.scan, f.fix);
    }
    println!("{} fixes before the gap, {} after, worst error {worst:.3} m", before.len(), after.len());
}
