//! A replay's pacing through the binary (issue 27 item 3): the shipped demo capture with part of it
//! shifted by hours. A signal ends the replay wherever it waits; a gap over `source.max_gap_s` is
//! skipped, a backward jump played at once, each warned and counted in the summary.
//!
//! The bounds on wall time are generous (10 s for a signal that took hours): they tell a replay that
//! stops from one that does not, not how fast it stops (docs/live.md has the measured latency).

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common::root;
use crate::common::run::Run;

/// Three hours, the shift of the capture.
const HOURS_3: u32 = 3 * 3600;

/// How long a signalled run may take to end in these tests.
const SIGNAL_BOUND: Duration = Duration::from_secs(10);

/// The demo capture (classic little-endian pcap) with `shift(record index, records)` seconds added
/// to each record's time, written to a fresh file named `name`.
fn shifted_capture(name: &str, shift: impl Fn(usize, usize) -> i64) -> PathBuf {
    let mut pcap = std::fs::read(root().join("models/demo/sim-vlp16.pcap")).expect("the shipped demo capture");
    let mut offsets = Vec::new();
    let mut at = 24;
    while at + 16 <= pcap.len() {
        offsets.push(at);
        at += 16 + u32::from_le_bytes(pcap[at + 8..at + 12].try_into().unwrap()) as usize;
    }
    for (i, at) in offsets.iter().enumerate() {
        let secs = u32::from_le_bytes(pcap[*at..at + 4].try_into().unwrap());
        let shifted = u32::try_from(secs as i64 + shift(i, offsets.len())).expect("a pcap time");
        pcap[*at..at + 4].copy_from_slice(&shifted.to_le_bytes());
    }
    let dir = std::env::temp_dir().join(format!("replay-pacing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, pcap).unwrap();
    path
}

/// The capture: its second half 3 h later.
fn second_half_later(name: &str) -> PathBuf {
    shifted_capture(name, |i, n| if i >= n / 2 { HOURS_3 as i64 } else { 0 })
}

/// `run` of the replay demo on `capture` at the recorded pace, with `sets`.
fn replay(capture: &Path, sets: &[&str]) -> Run {
    let mut all = vec![format!("source.path=\"{}\"", capture.display())];
    all.extend(sets.iter().map(|s| s.to_string()));
    Run::start(&all)
}

/// The case: the +3 h capture, looping, ends at SIGTERM, and its summary reports the gap.
/// At the parent commit the replay slept through the gap and SIGTERM did not end it.
#[test]
fn sigterm_ends_a_replay_of_a_capture_with_a_three_hour_gap() {
    let capture = second_half_later("gap-3h-loop.pcap");
    let mut run = replay(&capture, &["source.loop=true"]);
    // Past the gap (more outputs than the first half has revolutions), or stuck in it.
    let heard = run.listen(Duration::from_secs(120), |n, quiet| n >= 30 || (n >= 10 && quiet > Duration::from_secs(2)));
    assert!(heard >= 10, "the replay gave {heard} outputs");
    run.terminate();
    let ended = run.wait(SIGNAL_BOUND);
    let (status, stdout, took) = ended.expect("the replay did not end within 10 s of SIGTERM");
    println!("ended {:.3} s after SIGTERM", took.as_secs_f64());
    assert!(status.success(), "{status}");
    assert!(stdout.contains("timestamp gap skipped") || stdout.contains("timestamp gaps skipped"), "{stdout}");
}

/// With `source.max_gap_s` above the gap the replay waits in it, and a signal still ends it.
#[test]
fn sigterm_ends_a_replay_waiting_in_a_gap() {
    let capture = second_half_later("gap-3h-wait.pcap");
    let mut run = replay(&capture, &["source.max_gap_s=86400.0"]);
    let waiting = run.wait_for_log("waiting", Duration::from_secs(120));
    assert!(waiting.is_some(), "the replay never said it waits in the gap");
    run.terminate();
    let (status, _, took) = run.wait(SIGNAL_BOUND).expect("the replay did not end within 10 s of SIGTERM");
    println!("ended {:.3} s after SIGTERM", took.as_secs_f64());
    assert!(status.success(), "{status}");
}

/// The second third of the capture 3 h later, the last third at the original time again: the gap is
/// skipped and the backward jump played at once, each with a warning and a count, and the replay
/// ends by itself. At the parent commit it slept for the 3 h.
#[test]
fn a_gap_and_a_backward_jump_are_skipped_warned_and_counted() {
    let capture =
        shifted_capture("gap-and-back.pcap", |i, n| if (n / 3..2 * n / 3).contains(&i) { HOURS_3 as i64 } else { 0 });
    let mut run = replay(&capture, &[]);
    let ended = run.wait(Duration::from_secs(90));
    let (status, stdout, _) = ended.expect("the replay did not end within 90 s (the capture holds 4 s)");
    assert!(status.success(), "{status}");
    let log: Vec<String> = run.log.iter().collect();
    assert!(
        log.iter().any(|l| l.contains("WARN") && l.contains("gap of 10800.0 s") && l.contains("skipped")),
        "{log:#?}"
    );
    assert!(log.iter().any(|l| l.contains("WARN") && l.contains("backward")), "{log:#?}");
    assert!(stdout.contains("1 timestamp gap skipped (10800.0 s)"), "{stdout}");
    assert!(stdout.contains("1 backward jump"), "{stdout}");
}
