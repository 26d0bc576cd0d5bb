//! The project's kernels (issue #28) against tract's own operators on real inputs: every 5x5
//! convolution and every group convolution of the fast graph on its input from a KITTI image, and
//! the whole descriptor with and
//! without the project's kernels over the 41 + 41 reference images (when ../shared is there; the
//! paper checkpoint's fast export, made into the ignored target/models/).

use std::path::{Path, PathBuf};

use bevplace_edge::bev::BevImage;
use bevplace_edge::model::kernels::conv5::Threads;
use bevplace_edge::model::kernels::group_swap::group_convolutions;
use bevplace_edge::model::kernels::swap::convolutions;
use bevplace_edge::model::kernels::Kernels;
use bevplace_edge::model::{Descriptor, DescriptorModel, ModelSpec};
use tract_onnx::prelude::*;

use crate::common;

/// The paper checkpoint's fast export (`export.py --fast`, cached in the ignored `target/models/`,
/// shared with the split model's test), or `None` after a skip line.
fn paper_fast(test: &str, shared: &Path) -> Option<PathBuf> {
    let ckpt = shared.join("checkpoints/bevplace_paper_kitti.pth.tar");
    let args: [&std::ffi::OsStr; 3] = ["--fast".as_ref(), "--checkpoint".as_ref(), ckpt.as_os_str()];
    common::export_model(test, "bevplace-paper-fast.onnx", &args)
}

fn plain(t: &TValue) -> Vec<f32> {
    t.try_as_plain_ram().unwrap().as_slice::<f32>().unwrap().to_vec()
}

/// Every 5x5 convolution of the paper checkpoint's fast graph, run by our kernel on the input tract
/// computes for it from KITTI 00 000000, against tract's output of the same node in the same run.
#[test]
fn every_convolution_equals_tracts_on_a_kitti_image() {
    let test = "every_convolution_equals_tracts_on_a_kitti_image";
    let Some(reference) = common::shared_path(test, "reference/manifest.json") else { return };
    let shared = reference.parent().and_then(Path::parent).expect("../shared").to_path_buf();
    let (images, _) = common::reference_set(&shared, "KITTI");
    let image = BevImage::read_png(&images[0]).unwrap();
    let Some(path) = paper_fast(test, &shared) else { return };
    let mut model = tract_onnx::onnx()
        .model_for_path(&path)
        .unwrap()
        .with_input_fact(0, f32::fact([1, 1, 151, 151]).into())
        .unwrap()
        .into_typed()
        .unwrap();
    let convs = convolutions(&model).unwrap();
    assert_eq!(convs.len(), 100, "the light CNN's 4 convolutions x 25 warps");
    // Each convolution's input and output as outputs of the graph.
    let outlets: Vec<OutletId> =
        convs.iter().flat_map(|(id, _)| [model.nodes[*id].inputs[0], OutletId::new(*id, 0)]).collect();
    model.select_output_outlets(&outlets).unwrap();
    let plan = bevplace_edge::model::optimize_with(model, Kernels::Tract)
        .unwrap()
        .into_runnable_with_options(&bevplace_edge::model::run_options())
        .unwrap();
    let pixels: Vec<f32> = image.pixels().iter().map(|&p| p as f32).collect();
    let input = Tensor::from_shape(&[1, 1, 151, 151], &pixels).unwrap();
    let values = plan.run(tvec![input.into()]).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (mut worst, mut worst_relative) = (0.0f32, 0.0f32);
    for (k, (_, conv)) in convs.iter().enumerate() {
        let (x, theirs) = (plain(&values[2 * k]), plain(&values[2 * k + 1]));
        let mut scale = vec![0.0; theirs.len()];
        let abs_x: Vec<f32> = x.iter().map(|v| v.abs()).collect();
        conv.magnitudes().run(&abs_x, &mut scale, Threads::One).unwrap();
        let scale = scale.iter().copied().fold(0.0f32, f32::max);
        for threads in [Threads::One, Threads::Pool(&pool)] {
            let mut ours = vec![f32::NAN; theirs.len()];
            conv.run(&x, &mut ours, threads).unwrap();
            let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, d| m.max(d));
            assert!(ours.iter().all(|v| v.is_finite()), "convolution {k} {:?}: a value is not finite", conv.shape());
            // Sums of up to 800 f32 terms in two orders: a few ulp of the terms' scale.
            assert!(diff <= 1e-5 * scale, "convolution {k} {:?}: max abs diff {diff}, scale {scale}", conv.shape());
            worst = worst.max(diff);
            worst_relative = worst_relative.max(diff / scale);
        }
    }
    println!(
        "{}: 100 convolutions on KITTI 00 {}: max abs diff {worst:.2e}, at most {worst_relative:.2e} of the largest sum of |w x|",
        path.display(),
        images[0].display()
    );
}

/// Every group convolution of the paper checkpoint's fast graph (4 with their block's shortcut and
/// residual sum), run by our kernel on the rows tract computes for it from KITTI 00 000000, against
/// tract's output of the same node in the same run.
#[test]
fn every_group_convolution_equals_tracts_on_a_kitti_image() {
    let test = "every_group_convolution_equals_tracts_on_a_kitti_image";
    let Some(reference) = common::shared_path(test, "reference/manifest.json") else { return };
    let shared = reference.parent().and_then(Path::parent).expect("../shared").to_path_buf();
    let (images, _) = common::reference_set(&shared, "KITTI");
    let image = BevImage::read_png(&images[0]).unwrap();
    let Some(path) = paper_fast(test, &shared) else { return };
    let mut model = tract_onnx::onnx()
        .model_for_path(&path)
        .unwrap()
        .with_input_fact(0, f32::fact([1, 1, 151, 151]).into())
        .unwrap()
        .into_typed()
        .unwrap()
        .into_decluttered()
        .unwrap();
    let convs = group_convolutions(&model).unwrap();
    assert_eq!(convs.len(), 12, "3 blocks x 2 convolutions x 2 branches");
    let outlets: Vec<OutletId> = convs.iter().flat_map(|c| c.inputs.iter().copied().chain([c.output])).collect();
    model.select_output_outlets(&outlets).unwrap();
    let plan = bevplace_edge::model::optimize_with(model, Kernels::Tract)
        .unwrap()
        .into_runnable_with_options(&bevplace_edge::model::run_options())
        .unwrap();
    let pixels: Vec<f32> = image.pixels().iter().map(|&p| p as f32).collect();
    let input = Tensor::from_shape(&[1, 1, 151, 151], &pixels).unwrap();
    let values = plan.run(tvec![input.into()]).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (mut worst, mut worst_relative) = (0.0f32, 0.0f32);
    let mut values = values.iter();
    for (k, found) in convs.iter().enumerate() {
        let conv = &found.conv;
        let mut next = || plain(values.next().unwrap());
        let (x, shortcut) = (next(), (found.inputs.len() == 2).then(&mut next));
        let theirs = next();
        let abs = |v: &[f32]| v.iter().map(|v| v.abs()).collect::<Vec<f32>>();
        let abs_shortcut = shortcut.as_deref().map(abs);
        let mut scale = vec![0.0; theirs.len()];
        conv.magnitudes().run(&abs(&x), abs_shortcut.as_deref(), &mut scale, Threads::One).unwrap();
        let scale = scale.iter().copied().fold(0.0f32, f32::max);
        for threads in [Threads::One, Threads::Pool(&pool)] {
            let mut ours = vec![f32::NAN; theirs.len()];
            conv.run(&x, shortcut.as_deref(), &mut ours, threads).unwrap();
            let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, d| m.max(d));
            assert!(ours.iter().all(|v| v.is_finite()), "group convolution {k} {conv:?}: a value is not finite");
            // Sums of up to 577 f32 terms in two orders: a few ulp of the terms' scale.
            assert!(diff <= 1e-5 * scale, "group convolution {k} {conv:?}: max abs diff {diff}, scale {scale}");
            worst = worst.max(diff);
            worst_relative = worst_relative.max(diff / scale);
        }
    }
    println!(
        "{}: 12 group convolutions on KITTI 00 {}: max abs diff {worst:.2e}, at most {worst_relative:.2e} of the largest sum of |w x| + |b|",
        path.display(),
        images[0].display()
    );
}

/// The paper checkpoint's fast graph with the project's kernels against tract's own kernels and
/// against the authors' descriptors, on the 41 + 41 reference images, 2 threads.
#[test]
fn paper_descriptors_with_project_kernels_equal_tracts() {
    let test = "paper_descriptors_with_project_kernels_equal_tracts";
    let Some(reference) = common::shared_path(test, "reference/manifest.json") else { return };
    let shared = reference.parent().and_then(Path::parent).expect("../shared").to_path_buf();
    let Some(path) = paper_fast(test, &shared) else { return };
    let spec = ModelSpec { threads: 2, ..ModelSpec::default() };
    let mut ours = DescriptorModel::load(&path, &spec).unwrap();
    let mut tract = DescriptorModel::load(&path, &ModelSpec { project_kernels: false, ..spec.clone() }).unwrap();
    for set in ["KITTI", "KITTIRot"] {
        let (images, expected) = common::reference_set(&shared, set);
        let dim = spec.descriptor_dim;
        let (mut to_tract, mut to_authors, mut diff) = (f64::INFINITY, f64::INFINITY, 0.0f32);
        for (i, p) in images.iter().enumerate() {
            let image = BevImage::read_png(p).unwrap();
            let (a, b) = (ours.describe(&image).unwrap(), tract.describe(&image).unwrap());
            to_tract = to_tract.min(a.cosine(&b));
            diff = a.values().iter().zip(b.values()).map(|(x, y)| (x - y).abs()).fold(diff, f32::max);
            let authors = Descriptor::from_values(expected.data[i * dim..(i + 1) * dim].to_vec());
            to_authors = to_authors.min(a.cosine(&authors));
        }
        println!(
            "{set} 00, {} images: project's kernels vs tract's min cosine {to_tract:.10} (max abs diff {diff:.1e}), vs the authors {to_authors:.10}",
            images.len()
        );
        assert!(to_tract >= 0.999_99, "{set}: min cosine to tract's kernels {to_tract}");
        assert!(to_authors >= 0.999_99, "{set}: min cosine to the authors {to_authors}");
    }
}
