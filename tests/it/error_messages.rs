//! Failed commands say what failed once: every cause of an error line appears once, a truncated model
//! is reported as a model that does not decode, and a failed capture write is called a write.

use std::path::PathBuf;
use std::process::Command;

use crate::common::root;

fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bev-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The `error: ` line of a command run through `sh -c` (`$0` is the binary) that must fail.
fn error_line(script: &str, args: &[&str]) -> String {
    let out = Command::new("sh")
        .current_dir(root())
        .args(["-c", script, env!("CARGO_BIN_EXE_bevplace-edge")])
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{script} succeeded: {stderr}");
    let line = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("no error line: {stderr}"));
    println!("{line}");
    line.to_string()
}

/// No `: `-separated part of `line` appears twice.
fn assert_each_cause_once(line: &str) {
    let parts: Vec<&str> = line.split(": ").collect();
    for (i, part) in parts.iter().enumerate() {
        assert!(!parts[i + 1..].contains(part), "'{part}' is printed twice in: {line}");
    }
}

#[test]
fn each_cause_is_printed_once() {
    let dir = scratch("error-once");
    let missing = dir.join("missing");
    let missing = missing.to_str().unwrap();
    let demo = "--pcap models/demo/sim-vlp16.pcap --poses models/demo/sim-vlp16_poses.txt";
    for (script, arg) in [
        (format!("exec \"$0\" map build {demo} -o \"$1/town.map\""), missing),
        ("exec \"$0\" run --config \"$1/run.toml\"".to_string(), missing),
        ("exec \"$0\" describe \"$1/bev.png\"".to_string(), missing),
        ("exec \"$0\" map info \"$1/town.map\"".to_string(), missing),
    ] {
        let line = error_line(&script, &[arg]);
        assert!(line.contains(missing), "{line}");
        assert_each_cause_once(&line);
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn run_with_a_truncated_model_says_the_model_does_not_decode() {
    let dir = scratch("error-model");
    let bytes = std::fs::read(root().join("models/bevplace-ref-fast.onnx")).unwrap();
    let model = dir.join("cut.onnx");
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let set = format!("model.path={:?}", model.display().to_string());
    let line = error_line("exec \"$0\" run --config config/replay-demo.toml --set \"$1\"", &[&set]);
    assert!(line.contains("cannot load model") && line.contains("failed to decode"), "{line}");
    assert!(!line.contains("sha256"), "{line}");
    assert_each_cause_once(&line);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_failed_capture_write_is_a_write_error() {
    let dir = scratch("error-write");
    let pcap = dir.join("sim.pcap");
    let poses = dir.join("sim_poses.txt");
    let script = "ulimit -f 16; exec \"$0\" simulate --frames 5 --output \"$1\" --poses \"$2\"";
    let line = error_line(script, &[pcap.to_str().unwrap(), poses.to_str().unwrap()]);
    assert!(line.contains(&format!("cannot write {}", pcap.display())), "{line}");
    assert!(!line.contains("reading"), "{line}");
    assert_each_cause_once(&line);
    std::fs::remove_dir_all(dir).unwrap();
}
