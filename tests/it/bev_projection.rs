//! Our BEV projection against the independent reference (tools/bev/reference_projection.py: open3d's
//! `voxel_down_sample` and numpy) on synthetic clouds of our own (models/fixtures/bev, made by
//! tools/bev/generate_fixtures.py).
//!
//! Every pixel must be identical. Both sides compute the same f64 operations in the same order: open3d turns the
//! float32 points into f64, takes the voxel index as `floor((p - (min - 0.2)) / 0.4)` and sums each voxel's
//! points in input order before dividing by the count; our `VoxelDownsampler` sorts (voxel, point index) pairs
//! and sums in that same order, so the centroids are bit-identical and so are the cells. The final rounding is
//! half to even on both sides (OpenCV's `imwrite` of a float image; `round_ties_even` here). There are no float
//! ties left to excuse a mismatch.

use std::path::{Path, PathBuf};

use bevplace_edge::bev::{BevImage, BevParams, BevProjector};
use bevplace_edge::scan::{kitti_bin, PointCloud};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/fixtures/bev")
}

/// Share of identical pixels and the largest absolute difference.
fn compare(ours: &BevImage, reference: &BevImage) -> (f64, u8) {
    assert_eq!((ours.height(), ours.width()), (reference.height(), reference.width()));
    let same = ours.pixels().iter().zip(reference.pixels()).filter(|(a, b)| a == b).count();
    let worst = ours.pixels().iter().zip(reference.pixels()).map(|(a, b)| a.abs_diff(*b)).max().unwrap_or(0);
    (same as f64 / ours.pixels().len() as f64, worst)
}

fn check_variant(variant: &str, params: BevParams) {
    let mut cloud = PointCloud::with_capacity(10_000);
    let mut projector = BevProjector::new(params, cloud.capacity()).unwrap();
    let mut total = (0usize, 0usize);
    for i in 0..3 {
        let dir = fixtures();
        kitti_bin::read(&dir.join(format!("cloud_{i}.bin")), &mut cloud).unwrap();
        let reference = BevImage::read_png(&dir.join(format!("cloud_{i}.{variant}.png"))).unwrap();
        let stats = projector.project(cloud.points());
        let (share, worst) = compare(projector.image(), &reference);
        let nonzero = reference.pixels().iter().filter(|&&v| v != 0).count();
        println!(
            "{variant} cloud_{i}: {} points, {} cropped, {} ground, {} voxels, {nonzero} non-zero cells; \
             identical pixels {:.4}% (worst difference {worst})",
            stats.input,
            stats.cropped,
            stats.ground,
            stats.voxels,
            share * 100.0
        );
        assert!(nonzero > 500, "fixture too sparse to mean anything");
        total.0 += (share * reference.pixels().len() as f64).round() as usize;
        total.1 += reference.pixels().len();
    }
    let share = total.0 as f64 / total.1 as f64;
    println!("{variant}: identical pixels over all fixtures {:.4}%", share * 100.0);
    assert_eq!(total.0, total.1, "every pixel must match the reference (see the module comment)");
}

#[test]
fn default_params_match_open3d_reference() {
    check_variant("default", BevParams::default());
}

#[test]
fn kitti_published_variant_matches_numpy_reference() {
    check_variant("kitti_published", BevParams::kitti_published_images());
}

#[test]
fn params_deserialize_with_defaults() {
    let empty: BevParams = toml::from_str("").unwrap();
    assert_eq!(empty, BevParams::default());
    let text = "voxel_size = 0.3\nvoxel_origin = \"world\"\ncell_index = \"truncate\"\n\
                ground = { above_plane = { min_height_m = 0.53, sensor_height_m = 1.73, estimate = false } }\n";
    let published: BevParams = toml::from_str(text).unwrap();
    assert_eq!(published, BevParams::kitti_published_images());
    let cut = text.replace(
        "above_plane = { min_height_m = 0.53, sensor_height_m = 1.73, estimate = false }",
        "height_cut = { z_min = -1.2 }",
    );
    let cut: BevParams = toml::from_str(&cut).unwrap();
    assert_ne!(cut, published);
    let mut projector = BevProjector::new(cut, 10_000).unwrap();
    let mut cloud = PointCloud::with_capacity(10_000);
    kitti_bin::read(&fixtures().join("cloud_0.bin"), &mut cloud).unwrap();
    projector.project(cloud.points());
    let reference = BevImage::read_png(&fixtures().join("cloud_0.kitti_published.png")).unwrap();
    assert_eq!(compare(projector.image(), &reference), (1.0, 0), "z > -1.2 is the same cut");
    assert!(toml::from_str::<BevParams>("voxel_sise = 0.3").is_err(), "unknown keys are refused");
}
