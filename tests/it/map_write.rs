//! `map build` replaces its output only with a whole map: a write cut short (a file-size limit)
//! leaves the previous map as it was and no partial file, and an output that cannot be written is
//! refused before any descriptor is computed.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bevplace_edge::map::MapBody;

use crate::common::root;

fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bev-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `map build` of the demo capture with the shipped model, through `sh -c` with `limit` prepended
/// (e.g. `ulimit -f 32;`).
fn build_demo(limit: &str, cache: &Path, output: &Path) -> Output {
    let script = format!(
        "{limit} exec \"$0\" map build --threads 2 --preset kitti-published --pcap models/demo/sim-vlp16.pcap \
         --poses models/demo/sim-vlp16_poses.txt --cache-dir \"$1\" -o \"$2\""
    );
    Command::new("sh")
        .current_dir(root())
        .args(["-c", &script, env!("CARGO_BIN_EXE_bevplace-edge")])
        .args([cache, output])
        .output()
        .unwrap()
}

fn folder_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

#[test]
fn a_write_cut_short_keeps_the_previous_map() {
    let dir = scratch("map-write-cut");
    let (cache, maps) = (dir.join("cache"), dir.join("maps"));
    std::fs::create_dir_all(&maps).unwrap();
    let map = maps.join("town.map");
    // A first build fills the descriptor cache, so the limited build below writes only the map.
    let first = build_demo("", &cache, &map);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let good = std::fs::read(&map).unwrap();
    assert!(good.len() > 64 * 1024, "the map is larger than the limit below");
    let cut = build_demo("ulimit -f 32;", &cache, &map);
    let stderr = String::from_utf8_lossy(&cut.stderr);
    println!("limited build: {:?}: {}", cut.status, stderr.trim());
    assert!(!cut.status.success(), "a build past the file-size limit succeeded");
    assert!(stderr.contains(&map.display().to_string()), "the error names the map: {stderr}");
    assert_eq!(std::fs::read(&map).unwrap(), good, "the previous map was changed");
    MapBody::read(&map).unwrap();
    assert_eq!(folder_names(&maps), ["town.map"], "a partial file was left beside the map");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn an_unwritable_output_is_refused_before_describing() {
    let dir = scratch("map-write-unwritable");
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let mut outputs = vec![dir.join("missing/town.map"), file.join("town.map"), dir.clone()];
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        let read_only = dir.join("read-only");
        std::fs::create_dir(&read_only).unwrap();
        std::fs::set_permissions(&read_only, std::os::unix::fs::PermissionsExt::from_mode(0o555)).unwrap();
        outputs.push(read_only.join("town.map"));
    }
    for output in outputs {
        let cache = dir.join("cache");
        let out = build_demo("", &cache, &output);
        let stderr = String::from_utf8_lossy(&out.stderr);
        println!("{}: {}", output.display(), stderr.trim());
        assert!(!out.status.success(), "{}: accepted", output.display());
        assert!(stderr.contains(&output.display().to_string()), "the error names the output: {stderr}");
        assert!(!cache.exists(), "{}: descriptors were computed before the output was refused", output.display());
    }
    std::fs::remove_dir_all(dir).unwrap();
}
