//! Split models (`export.py --split`) in tract: the seeded split model reproduces the PyTorch fixtures
//! and the fast graph on 1 and 2 threads, the paper checkpoint's split model the authors' descriptors
//! (when ../shared and torch are there), and broken split models are clear load errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use bevplace_edge::bev::BevImage;
use bevplace_edge::model::{model_sha256, Descriptor, DescriptorModel, ModelSpec};
use bevplace_edge::npy;

use crate::common::{self, root};

/// `export.py --split LANES [ARGS]` into the ignored `target/models/NAME`; `None` (after a skip
/// line) without torch.
fn split_model(test: &str, name: &str, lanes: u32, args: &[&std::ffi::OsStr]) -> Option<PathBuf> {
    let lanes = std::ffi::OsString::from(lanes.to_string());
    let mut all: Vec<&std::ffi::OsStr> = vec!["--split".as_ref(), lanes.as_os_str()];
    all.extend_from_slice(args);
    common::export_model(test, name, &all)
}

fn fixture_images() -> Vec<PathBuf> {
    let fixtures = root().join("models/fixtures/bevplace-ref");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures.join("manifest.json")).unwrap()).unwrap();
    manifest["images"].as_array().unwrap().iter().map(|v| fixtures.join(v.as_str().unwrap())).collect()
}

/// Min cosine of `a`'s and `b`'s descriptors over `images`.
fn min_cosine(a: &mut DescriptorModel, b: &mut DescriptorModel, images: &[PathBuf]) -> f64 {
    images
        .iter()
        .map(|p| {
            let image = BevImage::read_png(p).unwrap();
            a.describe(&image).unwrap().cosine(&b.describe(&image).unwrap())
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn seeded_split_model_reproduces_fixtures_and_fast_graph() {
    let test = "seeded_split_model_reproduces_fixtures_and_fast_graph";
    let images = fixture_images();
    let expected = npy::read_f32(&root().join("models/fixtures/bevplace-ref/expected.npy")).unwrap();
    let mut fast = DescriptorModel::load(&root().join("models/bevplace-ref-fast.onnx"), &ModelSpec::default()).unwrap();
    // 4 lanes on 2 threads: two lanes a thread, one after the other.
    for (lanes, name, threads) in
        [(2, "bevplace-ref-split", 1), (2, "bevplace-ref-split", 2), (4, "bevplace-ref-split4", 2)]
    {
        let Some(split) = split_model(test, name, lanes, &[]) else { return };
        let spec = ModelSpec { threads, ..ModelSpec::default() };
        let mut model = DescriptorModel::load(&split, &spec).unwrap();
        let dim = spec.descriptor_dim;
        let mut worst = f64::INFINITY;
        for (i, path) in images.iter().enumerate() {
            let got = model.describe(&BevImage::read_png(path).unwrap()).unwrap();
            let want = Descriptor::from_values(expected.data[i * dim..(i + 1) * dim].to_vec());
            worst = worst.min(got.cosine(&want));
        }
        let to_fast = min_cosine(&mut model, &mut fast, &images);
        println!(
            "split, {lanes} lanes, {threads} threads: min cosine {worst:.9} to the fixtures, {to_fast:.9} to the fast graph"
        );
        assert!(worst >= 0.999_999, "{lanes} lanes, {threads} threads: min cosine to the fixtures {worst}");
        assert!(to_fast >= 0.999_99, "{lanes} lanes, {threads} threads: min cosine to the fast graph {to_fast}");
    }
}

#[test]
fn paper_split_model_agrees_with_fast_graph_and_authors() {
    let test = "paper_split_model_agrees_with_fast_graph_and_authors";
    let Some(reference) = common::shared_path(test, "reference/manifest.json") else { return };
    let shared = reference.parent().and_then(Path::parent).expect("../shared").to_path_buf();
    let ckpt = shared.join("checkpoints/bevplace_paper_kitti.pth.tar");
    let Some(split) = split_model(test, "bevplace-paper-split4", 4, &["--checkpoint".as_ref(), ckpt.as_os_str()])
    else {
        return;
    };
    let fast_args: [&std::ffi::OsStr; 3] = ["--fast".as_ref(), "--checkpoint".as_ref(), ckpt.as_os_str()];
    let Some(fast_path) = common::export_model(test, "bevplace-paper-fast.onnx", &fast_args) else { return };
    let spec = ModelSpec { threads: 2, ..ModelSpec::default() };
    let mut model = DescriptorModel::load(&split, &spec).unwrap();
    let mut fast = DescriptorModel::load(&fast_path, &spec).unwrap();
    for set in ["KITTI", "KITTIRot"] {
        let (images, expected) = common::reference_set(&shared, set);
        let dim = spec.descriptor_dim;
        let mut to_authors = f64::INFINITY;
        for (i, path) in images.iter().enumerate() {
            let got = model.describe(&BevImage::read_png(path).unwrap()).unwrap();
            to_authors =
                to_authors.min(got.cosine(&Descriptor::from_values(expected.data[i * dim..(i + 1) * dim].to_vec())));
        }
        let to_fast = min_cosine(&mut model, &mut fast, &images);
        println!(
            "{set} 00, {} images: split min cosine {to_fast:.10} to the fast graph, {to_authors:.10} to the authors",
            images.len()
        );
        assert!(to_fast >= 0.999_99, "{set}: min cosine to the fast graph {to_fast}");
        assert!(to_authors >= 0.999_9, "{set}: min cosine to the authors {to_authors}");
    }
}

/// A folder with `split.json` holding `manifest`, and `extract0.onnx` holding `part`.
fn broken(name: &str, manifest: &str, part: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bev-split-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("split.json"), manifest).unwrap();
    std::fs::write(dir.join("extract0.onnx"), part).unwrap();
    dir
}

fn manifest_with(extract_file: &str, sha256: &str) -> String {
    let part = |f: &str| format!(r#"{{"file": "{f}", "sha256": "{sha256}"}}"#);
    format!(
        r#"{{"format": "bevplace-split", "version": 1, "lanes": 1, "keypoints_per_lane": 841,
            "extract": [{}], "sample": [{}], "group": {}, "head": {}}}"#,
        part(extract_file),
        part("sample0.onnx"),
        part("group.onnx"),
        part("head.onnx")
    )
}

#[test]
fn broken_split_models_are_clear_errors() {
    let junk = b"not protobuf \xff\xff";
    let junk_sha = "8f0d2f2e6f5c5e7e1b7f1e8d2c0a0b1c2d3e4f5061728394a5b6c7d8e9f00112";
    let cases = [
        ("format", r#"{"format": "other", "version": 1}"#.to_string(), "not a split manifest"),
        ("version", manifest_with("extract0.onnx", junk_sha).replace("\"version\": 1", "\"version\": 9"), "version 9"),
        ("lanes", manifest_with("extract0.onnx", junk_sha).replace("\"lanes\": 1", "\"lanes\": 2"), "lanes 2"),
        ("escape", manifest_with("../extract0.onnx", junk_sha), "plain file name"),
        ("sha", manifest_with("extract0.onnx", junk_sha), "the manifest says"),
        ("missing", manifest_with("absent.onnx", junk_sha), "cannot read"),
        ("json", "{ not json".to_string(), "not a split manifest"),
    ];
    for (name, manifest, want) in cases {
        let dir = broken(name, &manifest, junk);
        let err =
            DescriptorModel::load(&dir, &ModelSpec::default()).err().unwrap_or_else(|| panic!("{name} must fail"));
        let text = err.to_string();
        assert!(text.contains("cannot load model") && text.contains(want), "{name}: {text}");
        std::fs::remove_dir_all(dir).unwrap();
    }
    let dir = broken("empty", "", junk);
    std::fs::remove_file(dir.join("split.json")).unwrap();
    assert!(DescriptorModel::load(&dir, &ModelSpec::default()).is_err());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn split_model_identity_is_its_manifest() {
    let dir = broken("identity", &manifest_with("extract0.onnx", "00"), b"x");
    let manifest = std::fs::read(dir.join("split.json")).unwrap();
    let want: [u8; 32] = sha2_of(&manifest);
    assert_eq!(model_sha256(&dir).unwrap(), want);
    assert_eq!(model_sha256(&dir.join("split.json")).unwrap(), want);
    assert_ne!(model_sha256(&dir.join("extract0.onnx")).unwrap(), want);
    std::fs::remove_dir_all(dir).unwrap();
}

fn sha2_of(bytes: &[u8]) -> [u8; 32] {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).into()
}

/// `eval` names a model as `map build` and `run` do: a split model folder is its manifest's hash
/// (the maps and caches record that), and a map built with it evaluates with it.
#[test]
fn eval_takes_a_split_model_folder_as_map_build_does() {
    let test = "eval_takes_a_split_model_folder_as_map_build_does";
    let Some(split) = split_model(test, "bevplace-ref-split4", 4, &[]) else { return };
    let dir = std::env::temp_dir().join(format!("bev-eval-split-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (map, cache) = (dir.join("split.map"), dir.join("cache"));
    let demo = root().join("models/demo");
    let input = |command: &mut Command| {
        command
            .arg("--model")
            .arg(&split)
            .arg("--pcap")
            .arg(demo.join("sim-vlp16.pcap"))
            .args(["--sensor", "VLP-16", "--preset", "kitti-published", "--poses"])
            .arg(demo.join("sim-vlp16_poses.txt"))
            .arg("--cache-dir")
            .arg(&cache);
    };
    let mut build = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"));
    build.args(["map", "build", "--step", "4", "-o"]).arg(&map);
    input(&mut build);
    let built = build.output().unwrap();
    assert!(built.status.success(), "map build: {}", String::from_utf8_lossy(&built.stderr));
    let mut eval = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"));
    eval.args(["eval", "--json", "--map"]).arg(&map);
    input(&mut eval);
    let evaluated = eval.output().unwrap();
    assert!(evaluated.status.success(), "eval: {}", String::from_utf8_lossy(&evaluated.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&evaluated.stdout).unwrap();
    assert_eq!(summary["queries"], 40, "{summary}");
    let mut other = Command::new(env!("CARGO_BIN_EXE_bevplace-edge"));
    other.args(["eval", "--json", "--map"]).arg(demo.join("sim-vlp16.map"));
    input(&mut other);
    let other = other.output().unwrap();
    let error = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && error.contains("model"), "a map of another model is refused: {error}");
    std::fs::remove_dir_all(&dir).unwrap();
}
