//! tract reproduces PyTorch: the shipped reference model (both layouts) against its committed fixtures, and (when
//! ../shared and torch are available) the paper checkpoint against the authors' descriptors.

use std::path::{Path, PathBuf};

use bevplace_edge::bev::BevImage;
use bevplace_edge::model::{Descriptor, DescriptorModel, ModelSpec};
use bevplace_edge::npy;

use crate::common::{self, root};

/// (min cosine, max abs difference) of tract's descriptors against expected ones.
fn compare(model: &mut DescriptorModel, images: &[PathBuf], expected: &npy::NpyF32) -> (f64, f32, Vec<f64>) {
    let dim = model.spec().descriptor_dim;
    assert_eq!(expected.shape, vec![images.len(), dim], "expected descriptors shape");
    let mut cosines = Vec::new();
    let mut max_abs = 0f32;
    for (i, path) in images.iter().enumerate() {
        let got = model.describe(&BevImage::read_png(path).unwrap()).unwrap();
        let want = Descriptor::from_values(expected.data[i * dim..(i + 1) * dim].to_vec());
        for (a, b) in got.values().iter().zip(want.values()) {
            max_abs = max_abs.max((a - b).abs());
        }
        cosines.push(got.cosine(&want));
    }
    let min = cosines.iter().copied().fold(f64::INFINITY, f64::min);
    (min, max_abs, cosines)
}

#[test]
fn reference_model_reproduces_pytorch_fixtures() {
    let fixtures = root().join("models/fixtures/bevplace-ref");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures.join("manifest.json")).unwrap()).unwrap();
    let images: Vec<PathBuf> =
        manifest["images"].as_array().unwrap().iter().map(|v| fixtures.join(v.as_str().unwrap())).collect();
    let expected = npy::read_f32(&fixtures.join("expected.npy")).unwrap();
    for file in ["models/bevplace-ref.onnx", "models/bevplace-ref-fast.onnx"] {
        let mut model = DescriptorModel::load(&root().join(file), &ModelSpec::default()).unwrap();
        let (min_cos, max_abs, _) = compare(&mut model, &images, &expected);
        println!("{file} vs PyTorch fixtures: min cosine {min_cos:.9}, max abs diff {max_abs:.3e}");
        assert!(min_cos >= 0.999_999, "{file}: min cosine {min_cos}");
        assert!(max_abs <= 1e-4, "{file}: max abs difference {max_abs}");
    }
}

#[test]
fn model_rejects_wrong_configuration_and_image() {
    let path = root().join("models/bevplace-ref.onnx");
    let wrong_size = ModelSpec { input_height: 100, ..ModelSpec::default() };
    let err = DescriptorModel::load(&path, &wrong_size).err().expect("size mismatch must fail");
    assert!(err.to_string().contains("does not fit"), "{err}");
    let wrong_dim = ModelSpec { descriptor_dim: 4096, ..ModelSpec::default() };
    assert!(DescriptorModel::load(&path, &wrong_dim).is_err());
    let mut model = DescriptorModel::load(&path, &ModelSpec::default()).unwrap();
    assert!(model.describe(&BevImage::zeros(150, 151)).is_err());
}

#[test]
fn corrupt_model_file_is_a_clear_error() {
    let bytes = std::fs::read(root().join("models/bevplace-ref.onnx")).unwrap();
    let dir = std::env::temp_dir().join(format!("bev-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cut = dir.join("truncated.onnx");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let err = DescriptorModel::load(&cut, &ModelSpec::default()).err().expect("truncated model must fail");
    assert!(err.to_string().contains("cannot load model"), "{err}");
    let junk = dir.join("junk.onnx");
    std::fs::write(&junk, b"definitely not protobuf \xff\xff\xff").unwrap();
    assert!(DescriptorModel::load(&junk, &ModelSpec::default()).is_err());
    assert!(DescriptorModel::load(&dir.join("missing.onnx"), &ModelSpec::default()).is_err());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn paper_checkpoint_reproduces_authors_descriptors() {
    let test = "paper_checkpoint_reproduces_authors_descriptors";
    let Some(reference) = common::shared_path(test, "reference/manifest.json") else { return };
    let shared = reference.parent().and_then(Path::parent).expect("../shared").to_path_buf();
    let ckpt = shared.join("checkpoints/bevplace_paper_kitti.pth.tar");
    let Some(model_path) =
        common::export_model(test, "bevplace-paper.onnx", &["--checkpoint".as_ref(), ckpt.as_os_str()])
    else {
        return;
    };
    let mut model = DescriptorModel::load(&model_path, &ModelSpec::default()).unwrap();
    for set in ["KITTI", "KITTIRot"] {
        let (images, expected) = common::reference_set(&shared, set);
        let (min_cos, max_abs, mut cosines) = compare(&mut model, &images, &expected);
        cosines.sort_by(f64::total_cmp);
        let median = cosines[cosines.len() / 2];
        println!(
            "{set} 00, {} images: min cosine {min_cos:.9}, median {median:.9}, max abs diff {max_abs:.3e}",
            images.len()
        );
        assert!(min_cos >= 0.9999, "{set}: min cosine {min_cos}");
    }
}
