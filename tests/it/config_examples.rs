//! Every shipped configuration parses and validates (devices and files are not opened).

use bevplace_edge::config::Config;

#[test]
fn shipped_configs_are_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Config::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 3, "expected the three example configurations, found {n}");
}

/// Settings that aborted the process (a million-scan queue) or flooded or failed every output
/// (no silence timeout, a UDP output to port 0) are refused by `run` with a config error, exit 1.
#[test]
fn run_refuses_out_of_range_settings_with_a_config_error() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (set, says) in [
        ("pipeline.queue_depth=1000000", "pipeline.queue_depth is 1000000, must be 1 to 64"),
        ("source={kind=\"udp\", bind=\"127.0.0.1:0\", silence_timeout_ms=0}", "source.silence_timeout_ms is 0"),
        ("outputs.udp.address=127.0.0.1:0", "port 0 is not a destination"),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_bevplace-edge"))
            .current_dir(root)
            .args(["run", "--config", "config/replay-demo.toml", "--set", set])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        println!("{set}: {:?} {}", out.status.code(), stderr.trim());
        assert_eq!(out.status.code(), Some(1), "{set}: {stderr}");
        assert!(stderr.contains("error: config: ") && stderr.contains(says), "{set}: {stderr}");
    }
}
