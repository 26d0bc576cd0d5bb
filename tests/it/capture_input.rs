//! Captures that end early, are damaged or hold nothing usable, through the binary: a torn last
//! record (what a killed tcpdump leaves) is used with a warning; a corrupt capture, a capture with no
//! records, one of an unsupported link type and a file that is no capture fail `points` and `run`
//! with the reason (and `run --json` puts it in the summary).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::root;

fn demo_capture() -> Vec<u8> {
    std::fs::read(root().join("models/demo/sim-vlp16.pcap")).expect("the shipped demo capture")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("capture-input-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Byte offsets of the records of a little-endian classic pcap.
fn record_offsets(pcap: &[u8]) -> Vec<usize> {
    let mut offsets = Vec::new();
    let mut at = 24;
    while at + 16 <= pcap.len() {
        offsets.push(at);
        let len = u32::from_le_bytes(pcap[at + 8..at + 12].try_into().unwrap()) as usize;
        at += 16 + len;
    }
    offsets
}

/// The demo capture's frames as a pcapng file: a section header, one Ethernet interface, one
/// enhanced packet block per frame.
fn pcapng_of(pcap: &[u8]) -> Vec<u8> {
    fn block(out: &mut Vec<u8>, kind: u32, body: &[u8]) {
        let len = (12 + body.len().div_ceil(4) * 4) as u32;
        out.extend_from_slice(&kind.to_le_bytes());
        out.extend_from_slice(&len.to_le_bytes());
        out.extend_from_slice(body);
        out.resize(out.len() + (4 - body.len() % 4) % 4, 0);
        out.extend_from_slice(&len.to_le_bytes());
    }
    let mut out = Vec::new();
    let mut shb = 0x1A2B3C4Du32.to_le_bytes().to_vec();
    shb.extend_from_slice(&[1, 0, 0, 0]);
    shb.extend_from_slice(&(-1i64).to_le_bytes());
    block(&mut out, 0x0A0D0D0A, &shb);
    let mut idb = vec![1, 0, 0, 0];
    idb.extend_from_slice(&65535u32.to_le_bytes());
    block(&mut out, 1, &idb);
    for at in record_offsets(pcap) {
        let word = |o: usize| u32::from_le_bytes(pcap[at + o..at + o + 4].try_into().unwrap());
        let (secs, micros, len) = (word(0) as u64, word(4) as u64, word(8) as usize);
        let ts = secs * 1_000_000 + micros;
        let mut epb = vec![0, 0, 0, 0];
        epb.extend_from_slice(&((ts >> 32) as u32).to_le_bytes());
        epb.extend_from_slice(&(ts as u32).to_le_bytes());
        epb.extend_from_slice(&(len as u32).to_le_bytes());
        epb.extend_from_slice(&(len as u32).to_le_bytes());
        epb.extend_from_slice(&pcap[at + 16..at + 16 + len]);
        block(&mut out, 6, &epb);
    }
    out
}

fn bevplace(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"))
        .current_dir(root())
        .env("RUST_LOG", "warn")
        .args(args)
        .output()
        .expect("run bevplace-edge");
    println!("$ bevplace-edge {}\n{}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    out
}

fn points(capture: &Path, dir: &Path) -> Output {
    bevplace(&["points", capture.to_str().unwrap(), "-o", dir.join("points").to_str().unwrap()])
}

/// `run` of the replay demo on `capture`, as fast as it goes, with a JSON summary.
fn run(capture: &Path) -> (Output, serde_json::Value) {
    let source = format!("source.path=\"{}\"", capture.display());
    let out = bevplace(&[
        "run",
        "--config",
        "config/replay-demo.toml",
        "--set",
        &source,
        "--set",
        "source.speed=1000.0",
        "--json",
    ]);
    let summary = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or("").to_string();
    let json = serde_json::from_str(&summary).unwrap_or(serde_json::Value::Null);
    (out, json)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn written_revolutions(out: &Output) -> usize {
    String::from_utf8_lossy(&out.stdout).lines().filter(|l| l.starts_with("scan_")).count()
}

#[test]
fn a_torn_last_record_is_used_with_a_warning() {
    let dir = temp_dir("torn");
    let whole = demo_capture();
    let full = dir.join("full.pcap");
    std::fs::write(&full, &whole).unwrap();
    let torn = dir.join("torn.pcap");
    std::fs::write(&torn, &whole[..whole.len() - 7]).unwrap();
    let reference = points(&full, &dir);
    assert!(reference.status.success());
    let out = points(&torn, &dir);
    assert!(out.status.success(), "a torn tail must not fail the command: {}", stderr(&out));
    assert_eq!(written_revolutions(&out), written_revolutions(&reference), "every complete record is used");
    let err = stderr(&out);
    assert!(err.contains("torn") && err.contains("7 bytes short"), "the torn tail is reported: {err}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// The damaged captures of the issue, each refused by `points` and failing `run` with its reason.
#[test]
fn a_capture_that_cannot_be_read_fails_points_and_run() {
    let dir = temp_dir("corrupt");
    let whole = demo_capture();
    let offsets = record_offsets(&whole);
    let mut cases: Vec<(&str, Vec<u8>, &str)> = Vec::new();

    // A record length no capture writes, after a few revolutions.
    let mut bad_length = whole.clone();
    let at = offsets[400];
    bad_length[at + 8..at + 12].copy_from_slice(&0xFFFF_FF00u32.to_le_bytes());
    cases.push(("bad-record-length.pcap", bad_length, "corrupt capture: record 401 at byte"));

    // 2000 flipped bits, spread over the file by a fixed LCG.
    let mut flipped = whole.clone();
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    for _ in 0..2000 {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let bit = (state >> 11) as usize % ((flipped.len() - 24) * 8);
        flipped[24 + bit / 8] ^= 1 << (bit % 8);
    }
    cases.push(("flipped.pcap", flipped, "corrupt capture"));

    // A pcapng block whose length is not a multiple of 4.
    let mut ng = pcapng_of(&whole);
    let second_epb = 28 + 20 + 1280;
    assert_eq!(u32::from_le_bytes(ng[second_epb..second_epb + 4].try_into().unwrap()), 6);
    ng[second_epb + 4] ^= 0x02;
    cases.push(("bad-block.pcapng", ng, "corrupt capture: record 3 at byte 1328"));

    // The first 5000 bytes: three records and a torn fourth, no revolution.
    cases.push(("head-5000.pcap", whole[..5000].to_vec(), "no revolution"));

    for (name, bytes, reason) in cases {
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let out = points(&path, &dir);
        assert!(!out.status.success(), "points must fail on {name}");
        assert!(stderr(&out).contains(reason), "points on {name}: expected '{reason}' in {}", stderr(&out));
        let (out, summary) = run(&path);
        assert!(!out.status.success(), "run must fail on {name}");
        let error = summary["input_error"].as_str().unwrap_or_else(|| panic!("no input_error in {summary}"));
        assert!(error.contains(reason), "run on {name}: expected '{reason}' in '{error}'");
        assert!(error.contains(name), "the error names the capture: '{error}'");
    }
    // The undamaged pcapng works.
    let good = dir.join("good.pcapng");
    std::fs::write(&good, pcapng_of(&whole)).unwrap();
    let out = points(&good, &dir);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(written_revolutions(&out) > 30);
    std::fs::remove_dir_all(dir).unwrap();
}

/// Captures with nothing usable say why, and fail.
#[test]
fn a_capture_with_nothing_usable_says_why() {
    let dir = temp_dir("empty");
    let whole = demo_capture();
    let mut other_link = whole.clone();
    other_link[20..24].copy_from_slice(&147u32.to_le_bytes());
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("header-only.pcap", whole[..24].to_vec(), "no packet records"),
        ("user-link.pcap", other_link, "link type 147 is not supported"),
        ("notes.pcap", b"measurements of 14 May\n".repeat(200), "not a pcap or pcapng file"),
        ("short.bin", b"not a capture\n".to_vec(), "shorter than one 1206-byte payload"),
    ];
    for (name, bytes, reason) in cases {
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let out = points(&path, &dir);
        assert!(!out.status.success(), "points must fail on {name}");
        assert!(stderr(&out).contains(reason), "points on {name}: expected '{reason}' in {}", stderr(&out));
        let (out, summary) = run(&path);
        assert!(!out.status.success(), "run must fail on {name}");
        let message = format!("{summary} {}", stderr(&out));
        assert!(message.contains(reason), "run on {name}: expected '{reason}' in {message}");
        assert!(message.contains(name), "the error names the capture: {message}");
    }
    let missing = dir.join("missing.pcap");
    let out = points(&missing, &dir);
    assert!(!out.status.success());
    assert!(stderr(&out).contains(&format!("cannot open capture {}", missing.display())), "{}", stderr(&out));
    std::fs::remove_dir_all(dir).unwrap();
}
