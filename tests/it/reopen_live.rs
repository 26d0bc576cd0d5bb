//! A lost serial device comes back: the MAVLink output of a looping replay writes to a symlink to a
//! pty; mid-run the symlink is removed and that pty closed (writes fail, as when a USB adapter
//! goes), then the symlink points at a new pty (the adapter re-enumerated under its udev name). Messages, decoded by
//! pymavlink, must resume on the new pty within 2 s, with one error logged, not one per message,
//! and the run summary must count the loss and the reopening.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevplace_edge::config::Config;
use bevplace_edge::live::{configured_sinks, Pipeline};

use crate::common::live::{drain_timed, drain_timed_shared, timed_frames};
use crate::common::{open_pty, python_has, root, run_serial_peer, Pty};

/// Points `link` at `target`, atomically (a new symlink renamed over the old one).
fn point(link: &std::path::Path, target: &str) {
    let fresh = link.with_extension("new");
    let _ = std::fs::remove_file(&fresh);
    std::os::unix::fs::symlink(target, &fresh).unwrap();
    std::fs::rename(&fresh, link).unwrap();
}

#[test]
fn mavlink_resumes_on_a_recreated_pty_within_2_s() {
    let _alone = crate::common::live::timed_run_alone();
    if !python_has("reopen_live", "pymavlink.dialects.v20.common") {
        return;
    }
    std::env::set_current_dir(root()).unwrap();
    let dir = std::env::temp_dir().join(format!("bev-reopen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("mavlink");
    let first = open_pty().unwrap();
    point(&link, &first.path);
    let overrides = vec![
        "source.loop=true".to_string(),
        format!("outputs.mavlink={{device=\"{}\", baud=921600, messages=[\"odometry\"], rate_hz=10}}", link.display()),
    ];
    let config = Config::load(&root().join("config/replay-demo.toml"), &overrides).unwrap();
    let localizer = Pipeline::new(config.clone()).unwrap();
    bevplace_edge::memory::steady();
    let mut sinks = configured_sinks(&config, localizer.map().header().origin).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (stop_first, stop_second) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
    let Pty { master, slave, .. } = first;
    let seen = Arc::new(Mutex::new(Vec::new()));
    let first_reader = drain_timed_shared(master, stop_first.clone(), seen.clone());
    let (report, second_reader, switched) = std::thread::scope(|scope| {
        let run = scope.spawn(|| localizer.run(&mut sinks, &stop));
        // The first pty carries ODOMETRY before it goes (how soon depends on the machine's load:
        // the model loads and the first global fix is computed first), then a second more.
        let started = Instant::now();
        let odometry_seen = || timed_frames(&seen.lock().unwrap()).1.iter().any(|(id, _)| *id == 331);
        while !odometry_seen() && started.elapsed() < Duration::from_secs(60) {
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs(1));
        // The device goes: its name disappears (as udev removes it), its master closes, the sink's
        // writes fail.
        std::fs::remove_file(&link).unwrap();
        drop(slave);
        stop_first.store(true, Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(500));
        // It comes back under the same name.
        let second = open_pty().unwrap();
        let Pty { master, slave, path } = second;
        let reader = drain_timed(master, stop_second.clone());
        point(&link, &path);
        let switched = Instant::now();
        std::thread::sleep(Duration::from_secs(4));
        stop.store(true, Ordering::Relaxed);
        let report = run.join().unwrap().unwrap();
        drop(slave);
        (report, reader, switched)
    });
    drop(sinks);
    stop_second.store(true, Ordering::Relaxed);
    let before = timed_frames(&first_reader.join().unwrap()).1;
    let (bytes, after) = timed_frames(&second_reader.join().unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
    println!("{report:?}");

    assert!(before.iter().any(|(id, _)| *id == 331), "ODOMETRY on the first pty");
    let resumed = after.first().map(|(_, t)| t.duration_since(switched));
    assert!(resumed.is_some_and(|d| d < Duration::from_secs(2)), "messages on the new pty after {resumed:?}");
    let odometry = after.iter().filter(|(id, _)| *id == 331).count();
    assert!(odometry >= 10, "{odometry} ODOMETRY on the new pty in 4 s");
    let lines = run_serial_peer("mavlink_peer.py", &bytes, after.len());
    let (summary, messages) = lines.split_last().unwrap();
    assert_eq!(summary["messages"].as_u64(), Some(after.len() as u64), "{summary}");
    assert_eq!(summary["errors"].as_i64(), Some(0), "{summary}");
    assert_eq!(messages.iter().filter(|m| m["_msgid"] == 331).count(), odometry, "pymavlink decodes them");
    assert!(messages.iter().any(|m| m["_msgid"] == 0), "HEARTBEAT on the new pty");

    assert_eq!(report.sink_errors, 1, "one error for the loss, not one per message: {report:?}");
    let (_, link) = report.outputs.iter().find(|(name, _)| name == "mavlink").expect("the MAVLink output's counts");
    assert_eq!((link.failures, link.reopened), (1, 1), "{link:?}");
    assert!(link.reopen_attempts >= 1 && link.lost >= 1, "{link:?}");
    println!(
        "resumed {:.0} ms after the switch; {odometry} ODOMETRY on the new pty; {link:?}",
        resumed.unwrap().as_secs_f64() * 1e3
    );
}
