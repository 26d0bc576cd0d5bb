//! The live localizer end to end: the shipped replay demo against the simulator's ground truth, and
//! a silent sensor producing no-fix messages, never a position.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use bevplace_edge::config::Config;
use bevplace_edge::dataset::{read_poses, read_positions};
use bevplace_edge::fix::{LiveFix, NoFixReason};
use bevplace_edge::live::{FixSink, Pipeline};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Collect {
    fixes: Arc<Mutex<Vec<LiveFix>>>,
    stop_after_silences: Option<(usize, Arc<AtomicBool>)>,
}

impl FixSink for Collect {
    fn name(&self) -> &str {
        "collect"
    }
    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        let mut all = self.fixes.lock().unwrap();
        all.push(fix.clone());
        if let Some((n, stop)) = &self.stop_after_silences {
            if all.iter().filter(|f| f.fix == Err(NoFixReason::SensorSilence)).count() >= *n {
                stop.store(true, Ordering::Relaxed);
            }
        }
        Ok(())
    }
}

fn demo_config(overrides: &[&str]) -> Config {
    std::env::set_current_dir(root()).unwrap();
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Config::load(&root().join("config/replay-demo.toml"), &overrides).unwrap()
}

#[test]
fn replay_demo_fixes_follow_the_ground_truth() {
    // The global path's own fixes, one per scan: at 1000x the tracker would see every scan before
    // the first global fix came back (tests/it/track_live.rs replays at the recorded pace with it).
    let overrides = ["source.speed=1000.0", "pipeline.queue_depth=64", "track.enabled=false"];
    let localizer = Pipeline::new(demo_config(&overrides)).unwrap();
    bevplace_edge::memory::steady();
    let fixes = Arc::new(Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn FixSink>> = vec![Box::new(Collect { fixes: fixes.clone(), stop_after_silences: None })];
    let report = localizer.run(&mut sinks, &Arc::default()).unwrap();
    let truth = read_positions(&root().join("models/demo/sim-vlp16_poses.txt")).unwrap();
    let poses = read_poses(&root().join("models/demo/sim-vlp16_poses.txt")).unwrap();
    let fixes = fixes.lock().unwrap();
    let mut yaw_errors: Vec<f64> = fixes
        .iter()
        .filter_map(|f| {
            let yaw = f.fix.as_ref().ok()?.yaw_rad?;
            let d = (yaw - poses[f.scan? as usize].yaw).rem_euclid(std::f64::consts::TAU);
            Some(d.min(std::f64::consts::TAU - d).to_degrees())
        })
        .collect();
    yaw_errors.sort_by(f64::total_cmp);
    let yaw_quantile = |q: f64| yaw_errors[((yaw_errors.len() - 1) as f64 * q).round() as usize];
    assert!(yaw_errors.len() * 2 >= truth.len(), "fewer than half the scans were registered: {report:?}");
    println!(
        "registered {} of {} scans: yaw error against the simulator's truth median {:.3} deg, p90 {:.3} deg",
        yaw_errors.len(),
        truth.len(),
        yaw_quantile(0.5),
        yaw_quantile(0.9)
    );
    assert!(yaw_quantile(0.5) < 1.0, "registered yaw error median {} deg", yaw_quantile(0.5));
    let mut errors: Vec<f64> = fixes
        .iter()
        .filter_map(|f| {
            let fix = f.fix.as_ref().ok()?;
            let t = truth[f.scan? as usize];
            Some(((fix.position[0] - t[0]).powi(2) + (fix.position[1] - t[1]).powi(2)).sqrt())
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    let median = errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN);
    println!(
        "{report:?}\n{} fixes of {} outputs; position error median {median:.2} m, max {:.2} m",
        errors.len(),
        fixes.len(),
        errors.last().copied().unwrap_or(f64::NAN)
    );
    assert_eq!(report.scans as usize, truth.len(), "one scan per simulated revolution");
    assert_eq!(report.dropped, [0, 0, 0], "a deep queue drops nothing");
    assert!(errors.len() * 2 >= truth.len(), "fewer than half the scans gave a fix");
    assert!(median < 5.0, "median error {median} m is beyond the positive radius");
}

#[test]
fn silent_sensor_gives_no_fix_and_never_a_position() {
    let config = demo_config(&["source={kind=\"udp\", bind=\"127.0.0.1:0\", silence_timeout_ms=50}"]);
    let localizer = Pipeline::new(config).unwrap();
    bevplace_edge::memory::steady();
    let stop = Arc::new(AtomicBool::new(false));
    let fixes = Arc::new(Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn FixSink>> =
        vec![Box::new(Collect { fixes: fixes.clone(), stop_after_silences: Some((3, stop.clone())) })];
    localizer.run(&mut sinks, &stop).unwrap();
    let fixes = fixes.lock().unwrap();
    assert!(fixes.len() >= 3);
    assert!(fixes.iter().all(|f| f.fix == Err(NoFixReason::SensorSilence)), "{fixes:?}");
}

/// The demo map was built with the kitti-published projection: `run` with the default projection is
/// refused, and the message names both.
#[test]
fn run_refuses_a_map_built_with_another_projection() {
    let err = Pipeline::new(demo_config(&["bev.preset=default"])).err().expect("projection mismatch must fail");
    let message = err.to_string();
    println!("{message}");
    assert!(message.contains("preset kitti-published"), "{message}");
    assert!(message.contains("preset above-ground"), "{message}");
    let with_params = demo_config(&["bev.params={cap=3}"]);
    let message = Pipeline::new(with_params).err().expect("explicit parameters differ too").to_string();
    assert!(message.contains("preset kitti-published") && message.contains("\"cap\":3"), "{message}");
}

/// `eval` on the demo capture with the default projection against the kitti-published demo map is
/// refused before any descriptor is computed.
#[test]
fn eval_refuses_a_map_built_with_another_projection() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_bevplace-edge"))
        .current_dir(root())
        .args(["eval", "--map", "models/demo/sim-vlp16.map", "--pcap", "models/demo/sim-vlp16.pcap"])
        .args(["--poses", "models/demo/sim-vlp16_poses.txt", "--cache-dir"])
        .arg(std::env::temp_dir().join(format!("bev-eval-cache-{}", std::process::id())))
        .output()
        .expect("run bevplace-edge");
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stderr}");
    assert!(!out.status.success());
    assert!(stderr.contains("preset kitti-published") && stderr.contains("preset above-ground"), "{stderr}");
}
