//! A model whose output is not a finite unit-norm descriptor (NaN, all zeros) is a model error at
//! every command: `describe` fails, `map build` writes no map, `run` gives no-fix counted as model
//! errors. The models are tiny ONNX graphs this test writes with the Python `onnx` package.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};

use bevplace_edge::bev::BevImage;
use bevplace_edge::config::Config;
use bevplace_edge::fix::{LiveFix, NoFixReason};
use bevplace_edge::live::{FixSink, Pipeline};
use bevplace_edge::map::MapBody;
use bevplace_edge::model::{DescriptorModel, ModelError, ModelSpec};
use sha2::{Digest, Sha256};

use crate::common::{python_has, root};

/// image [1, 1, 151, 151] -> the first `dim` pixels times `factor`, plus `first` on the first
/// value -> [1, dim].
const MAKE_MODEL: &str = r#"
import sys
import onnx
from onnx import TensorProto, helper
out, dim, factor, first = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
const = lambda name, values: helper.make_tensor(name, TensorProto.INT64, [len(values)], values)
graph = helper.make_graph(
    [
        helper.make_node("Flatten", ["image"], ["flat"], axis=1),
        helper.make_node("Slice", ["flat", "starts", "ends", "axes"], ["part"]),
        helper.make_node("Mul", ["part", "factor"], ["scaled"]),
        helper.make_node("Add", ["scaled", "offset"], ["descriptor"]),
    ],
    "bad_descriptor",
    [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, 151, 151])],
    [helper.make_tensor_value_info("descriptor", TensorProto.FLOAT, [1, dim])],
    [const("starts", [0]), const("ends", [dim]), const("axes", [1]),
     helper.make_tensor("factor", TensorProto.FLOAT, [], [factor]),
     helper.make_tensor("offset", TensorProto.FLOAT, [1, dim], [first] + [0.0] * (dim - 1))],
)
model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
model.ir_version = 8
onnx.checker.check_model(model)
onnx.save(model, out)
"#;

fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bev-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Write the model giving `factor` times the first `dim` pixels, plus `first` on the first value, to
/// `dir/name.onnx`.
fn write_model(dir: &Path, name: &str, dim: usize, factor: &str, first: &str) -> PathBuf {
    let path = dir.join(format!("{name}.onnx"));
    let status = Command::new("python3")
        .args(["-c", MAKE_MODEL])
        .arg(&path)
        .args([dim.to_string(), factor.to_string(), first.to_string()])
        .status()
        .expect("run python3");
    assert!(status.success(), "writing {name}.onnx failed");
    path
}

/// The binary, run in the checkout with `args` then `paths`.
fn bevplace(args: &[&str], paths: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevplace-edge")).current_dir(root()).args(args).args(paths).output().unwrap()
}

#[test]
fn describe_refuses_nan_and_zero_descriptors() {
    if !python_has("describe_refuses_nan_and_zero_descriptors", "onnx") {
        return;
    }
    let dir = scratch("describe-check");
    let image_path = root().join("models/fixtures/bevplace-ref/scene_a.png");
    let image = BevImage::read_png(&image_path).unwrap();
    for (name, factor, says) in [("nan", "nan", "not finite"), ("zeros", "0", "norm 0.000000")] {
        let model_path = write_model(&dir, name, 64, factor, "0");
        let spec = ModelSpec { descriptor_dim: 64, ..ModelSpec::default() };
        let mut model = DescriptorModel::load(&model_path, &spec).unwrap();
        let err = model.describe(&image).err().unwrap_or_else(|| panic!("{name}: a descriptor"));
        assert!(matches!(err, ModelError::Descriptor { .. }), "{name}: {err}");
        let out = bevplace(&["describe", "--descriptor-dim", "64", "--model"], &[&model_path, &image_path]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        println!("{name}: {}", stderr.trim());
        assert!(!out.status.success(), "{name}: describe exited 0");
        assert!(stderr.contains("gave no valid descriptor") && stderr.contains(says), "{name}: {stderr}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

/// `map build` of the demo capture with a 64-d `model` into `map`, its cache in `dir`: the output
/// and its stderr (printed).
fn map_build_on_the_demo(dir: &Path, model: &Path, map: &Path) -> (std::process::Output, String) {
    let demo = ["--pcap", "models/demo/sim-vlp16.pcap", "--poses", "models/demo/sim-vlp16_poses.txt", "--cache-dir"];
    let args: Vec<&str> =
        ["map", "build", "--descriptor-dim", "64", "--threads", "1"].into_iter().chain(demo).collect();
    let out = bevplace(&args, &[&dir.join("cache"), Path::new("-o"), map, Path::new("--model"), model]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    println!("{}", stderr.trim());
    (out, stderr)
}

#[test]
fn map_build_writes_no_map_from_nan_descriptors() {
    if !python_has("map_build_writes_no_map_from_nan_descriptors", "onnx") {
        return;
    }
    let dir = scratch("build-check");
    let model = write_model(&dir, "nan", 64, "nan", "0");
    let map = dir.join("nan.map");
    let (out, stderr) = map_build_on_the_demo(&dir, &model, &map);
    assert!(!out.status.success(), "map build exited 0");
    assert!(stderr.contains("gave no valid descriptor"), "{stderr}");
    assert!(!map.exists(), "a map was written");
    std::fs::remove_dir_all(dir).unwrap();
}

/// A model that gives one unit descriptor for every scan (the first axis) builds no map: its
/// descriptors do not spread, and every query would match the first entry.
#[test]
fn map_build_refuses_a_model_whose_descriptors_do_not_spread() {
    if !python_has("map_build_refuses_a_model_whose_descriptors_do_not_spread", "onnx") {
        return;
    }
    let dir = scratch("spread-check");
    let model = write_model(&dir, "constant", 64, "0", "1");
    let map = dir.join("constant.map");
    let (out, stderr) = map_build_on_the_demo(&dir, &model, &map);
    assert!(!out.status.success(), "map build exited 0: {}", String::from_utf8_lossy(&out.stdout));
    let says = "the descriptors do not spread: the median feature distance between map entries is 0.0000";
    assert!(stderr.contains(says) && stderr.contains("at least 0.1 is needed"), "{stderr}");
    assert!(!map.exists(), "a map was written");
    std::fs::remove_dir_all(dir).unwrap();
}

struct Collect(Arc<Mutex<Vec<LiveFix>>>);

impl FixSink for Collect {
    fn name(&self) -> &str {
        "collect"
    }
    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        self.0.lock().unwrap().push(fix.clone());
        Ok(())
    }
}

/// The demo replay with a NaN model and the demo map stamped with that model's hash (what a map
/// built by an older release with the model would be): every scan is a model-error no-fix.
#[test]
fn run_gives_model_error_no_fix_for_a_nan_model() {
    if !python_has("run_gives_model_error_no_fix_for_a_nan_model", "onnx") {
        return;
    }
    let dir = scratch("run-check");
    let model = write_model(&dir, "nan", 8192, "nan", "0");
    let mut body = MapBody::read(&root().join("models/demo/sim-vlp16.map")).unwrap();
    body.header.model_sha256 = Sha256::digest(std::fs::read(&model).unwrap()).into();
    let map = dir.join("stamped.map");
    body.write(&map).unwrap();
    std::env::set_current_dir(root()).unwrap();
    let overrides = vec![
        format!("model.path={:?}", model.display().to_string()),
        format!("map.path={:?}", map.display().to_string()),
        "source.speed=1000.0".into(),
        "pipeline.queue_depth=64".into(),
    ];
    // With tracking (the default) no scan is ever localised: every output is NotLocalised and the
    // global path counts a model error for each scan it described.
    let config = Config::load(&root().join("config/replay-demo.toml"), &overrides).unwrap();
    let localizer = Pipeline::new(config).unwrap();
    bevplace_edge::memory::steady();
    let fixes = Arc::new(Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn FixSink>> = vec![Box::new(Collect(fixes.clone()))];
    let report = localizer.run(&mut sinks, &Arc::default()).unwrap();
    assert_eq!((report.fixes_tracked, report.no_fix_reasons.not_localised), (0, report.scans), "{report:?}");
    assert_eq!(report.global_failures.model_error, report.scans, "{report:?}");
    assert!(fixes.lock().unwrap().iter().all(|f| f.fix == Err(NoFixReason::NotLocalised)));
    // Without tracking every output is the model error itself.
    let overrides = [overrides, vec!["track.enabled=false".into()]].concat();
    let config = Config::load(&root().join("config/replay-demo.toml"), &overrides).unwrap();
    let localizer = Pipeline::new(config).unwrap();
    bevplace_edge::memory::steady();
    let fixes = Arc::new(Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn FixSink>> = vec![Box::new(Collect(fixes.clone()))];
    let report = localizer.run(&mut sinks, &Arc::default()).unwrap();
    println!("{report:?}");
    let fixes = fixes.lock().unwrap();
    assert_eq!(report.scans, 40);
    assert_eq!(report.fixes_registered + report.fixes_estimated + report.fixes_match_only, 0, "{report:?}");
    assert_eq!(report.no_fixes, report.scans);
    assert_eq!(report.no_fix_reasons.model_error, report.scans, "{report:?}");
    assert_eq!(fixes.len() as u64, report.scans);
    for fix in fixes.iter() {
        match &fix.fix {
            Err(NoFixReason::Model(why)) => assert!(why.contains("gave no valid descriptor"), "{why}"),
            other => panic!("scan {:?}: {other:?}", fix.scan),
        }
    }
    let sets: Vec<String> = overrides.iter().flat_map(|o| ["--set".to_string(), o.clone()]).collect();
    let args: Vec<&str> =
        ["run", "--config", "config/replay-demo.toml"].into_iter().chain(sets.iter().map(|s| s.as_str())).collect();
    let out = bevplace(&args, &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{}", stdout.trim());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("0 match-only, 40 no-fix (40 model errors)"), "{stdout}");
    assert!(stdout.contains("latency: no fixes") && !stdout.contains("NaN"), "{stdout}");
    std::fs::remove_dir_all(dir).unwrap();
}
