//! `map build` without `--poses`: the demo capture (40 revolutions, no loop within them) is mapped
//! from its own odometry; the report says so, the poses follow the simulator's truth, and the map
//! holds every frame.

use std::process::Command;

use bevplace_edge::dataset::read_poses;
use bevplace_edge::map::MapBody;
use bevplace_edge::register::Pose2;

use crate::common::root;

/// `map build` of the demo projection on 2 threads, its descriptor cache in `dir`; the inputs and
/// outputs are the caller's.
fn map_build(dir: &std::path::Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"));
    command.current_dir(root()).args(["map", "build", "--threads", "2", "--preset", "kitti-published", "--cache-dir"]);
    command.arg(dir.join("cache"));
    command
}

#[test]
fn a_drive_without_a_loop_is_mapped_from_its_odometry() {
    let dir = std::env::temp_dir().join(format!("bev-map-graph-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (map, poses, report) = (dir.join("town.map"), dir.join("poses.txt"), dir.join("report.json"));
    let out = map_build(&dir)
        .args(["--pcap", "models/demo/sim-vlp16.pcap", "-o"])
        .arg(&map)
        .arg("--write-poses")
        .arg(&poses)
        .arg("--graph-report")
        .arg(&report)
        .arg("--graph-plot")
        .arg(dir.join("graph.svg"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("no loop: the map is the odometry's alone"), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(report["odometry_only"], true);
    assert_eq!(report["loops_accepted"], 0);
    assert!(report["drift_bound_m"].as_f64().is_some_and(|d| d > 0.0), "{report}");

    let truth = read_poses(&root().join("models/demo/sim-vlp16_poses.txt")).unwrap();
    let built = read_poses(&poses).unwrap();
    assert_eq!(built.len(), truth.len(), "a pose per revolution");
    // The built frame is the first scan's: carry it onto the truth's first pose.
    let pose = |p: &bevplace_edge::dataset::Pose| Pose2::new(p.position[0], p.position[1], p.yaw);
    let start = pose(&truth[0]);
    let worst = truth
        .iter()
        .zip(&built)
        .map(|(t, b)| {
            let b = start.compose(&pose(b));
            (b.x - t.position[0]).hypot(b.y - t.position[1])
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.5, "the odometry's poses are {worst} m from the truth at worst");

    let body = MapBody::read(&map).unwrap();
    assert_eq!(body.entries.len(), truth.len());
    assert!(std::fs::read_to_string(dir.join("graph.svg")).unwrap().starts_with("<svg"));
    std::fs::remove_dir_all(dir).unwrap();
}

/// A second drive (`--pcap` again): the demo capture (the second lap, frames 600..640) after 55
/// revolutions of the first lap over the same road (frames 10..65), mapped together: the second
/// drive's track starts anew, its loops to the first place it, and every pose of both follows the
/// simulator's truth under one alignment.
#[test]
fn a_second_drive_is_added_through_the_same_graph() {
    let dir = std::env::temp_dir().join(format!("bev-map-drives-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bin = env!("CARGO_BIN_EXE_bevplace-edge");
    let (first, first_truth) = (dir.join("lap1.pcap"), dir.join("lap1_poses.txt"));
    let out = Command::new(bin)
        .current_dir(root())
        .args(["simulate", "--seed", "1", "--start-frame", "10", "--frames", "55", "-o"])
        .arg(&first)
        .arg("--poses")
        .arg(&first_truth)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (poses, report) = (dir.join("poses.txt"), dir.join("report.json"));
    let out = map_build(&dir)
        .arg("--pcap")
        .arg(&first)
        .args(["--pcap", "models/demo/sim-vlp16.pcap", "-o"])
        .arg(dir.join("both.map"))
        .arg("--write-poses")
        .arg(&poses)
        .arg("--graph-report")
        .arg(&report)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    println!(
        "drives {} segments {} loops accepted {} between drives {}",
        report["drives"], report["segments"], report["loops_accepted"], report["loops_between_drives"]
    );
    assert_eq!(report["drives"], 2);
    assert_eq!(report["segments"], 2, "the second drive starts a segment, nothing else breaks");
    assert!(report["loops_between_drives"].as_u64().is_some_and(|n| n >= 10), "{report}");

    let mut truth = read_poses(&first_truth).unwrap();
    truth.extend(read_poses(&root().join("models/demo/sim-vlp16_poses.txt")).unwrap());
    let built = read_poses(&poses).unwrap();
    assert_eq!(built.len(), 95, "a pose per revolution of both drives");
    // The built frame is the first scan's: carry it onto the truth's first pose.
    let pose = |p: &bevplace_edge::dataset::Pose| Pose2::new(p.position[0], p.position[1], p.yaw);
    let start = pose(&truth[0]);
    let errors: Vec<f64> = truth
        .iter()
        .zip(&built)
        .map(|(t, b)| {
            let b = start.compose(&pose(b));
            (b.x - t.position[0]).hypot(b.y - t.position[1])
        })
        .collect();
    let worst = errors.iter().fold(0.0f64, |a, &e| a.max(e));
    println!("worst error {worst:.3} m (second drive {:.3} m)", errors[55..].iter().fold(0.0f64, |a, &e| a.max(e)));
    assert!(worst < 0.5, "poses up to {worst} m from the truth");
    std::fs::remove_dir_all(dir).unwrap();
}

/// `--graph-cache` and `--reuse`: the graph step alone runs again from the cache and gives the same
/// poses; a cache tracked with other odometry settings (`--set track.*`) is refused, not reused.
#[test]
fn the_graph_step_runs_again_from_its_cache_and_only_for_the_same_odometry() {
    let dir = std::env::temp_dir().join(format!("bev-map-reuse-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let build = |poses: &str, extra: &[&str]| {
        map_build(&dir)
            .args(["--pcap", "models/demo/sim-vlp16.pcap", "-o"])
            .arg(dir.join("demo.map"))
            .arg("--write-poses")
            .arg(dir.join(poses))
            .arg("--graph-cache")
            .arg(dir.join("graph.json"))
            .args(extra)
            .output()
            .unwrap()
    };
    let first = build("first.txt", &[]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let again = build("again.txt", &["--reuse"]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{stderr}");
    assert!(stderr.contains("odometry and loop registrations from"), "{stderr}");
    let (a, b) = (read_poses(&dir.join("first.txt")).unwrap(), read_poses(&dir.join("again.txt")).unwrap());
    assert_eq!(a.len(), b.len());
    assert!(
        a.iter().zip(&b).all(|(a, b)| a.position == b.position && a.yaw == b.yaw),
        "the same graph, the same poses"
    );

    let other = build("other.txt", &["--reuse", "--set", "track.keyframe_distance_m=3"]);
    let stderr = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success(), "a cache of other odometry settings was reused");
    assert!(stderr.contains("build without --reuse") && stderr.contains("keyframe_distance_m: 6.0"), "{stderr}");
    let unknown = build("other.txt", &["--set", "sensor.cut_deg=10"]);
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("only model.*, map.* and track.* settings"));
    std::fs::remove_dir_all(dir).unwrap();
}
