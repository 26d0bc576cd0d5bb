//! Preparing and registering BEV images allocates nothing once the engine and its buffers exist.

use bevplace_edge::bev::BevImage;
use bevplace_edge::register::{rotate_image, Geometry, Pose2, RegisterConfig, Registrar, SearchWindow};

use crate::{allocations, alone};

/// A street-like test image: two walls, a cross street and a few posts.
fn scene() -> BevImage {
    let mut img = BevImage::zeros(151, 151);
    let px = img.pixels_mut();
    for i in 15..136 {
        px[i * 151 + 60] = 200;
        px[i * 151 + 92] = 150;
        if i % 3 == 0 {
            px[40 * 151 + i] = 120;
        }
    }
    for (r, c) in [(30, 70), (100, 80), (120, 50), (55, 110), (80, 20)] {
        px[r * 151 + c] = 255;
        px[r * 151 + c + 1] = 180;
    }
    img
}

#[test]
fn prepare_and_register_do_not_allocate() {
    let _alone = alone();
    let geometry = Geometry::kitti_published();
    let mut engine = Registrar::new(geometry, RegisterConfig::default()).unwrap();
    let reference = scene();
    let mut query = BevImage::zeros(151, 151);
    rotate_image(&reference, &geometry, 0.7, &mut query);
    let (mut q, mut r) = (engine.prepared(), engine.prepared());
    let empty = BevImage::zeros(151, 151);
    let mut full = BevImage::zeros(151, 151);
    full.pixels_mut().fill(200);
    let wide = SearchWindow::wide(6.0);
    let narrow = SearchWindow::around(Pose2::new(0.0, 0.0, -0.7), 1.0, 0.1);
    // Buffers from `prepared()` have their full size from the start: preparing the densest image
    // possible into them allocates nothing, with no warm-up.
    let before = allocations();
    engine.prepare(&full, &mut q).unwrap();
    engine.prepare(&full, &mut r).unwrap();
    assert_eq!(allocations() - before, 0, "preparing into fresh buffers allocated");
    // Warm-up: every path once.
    engine.prepare(&query, &mut q).unwrap();
    engine.prepare(&reference, &mut r).unwrap();
    engine.register(&q, &r, &wide).unwrap();
    engine.register_images(&query, &reference, &narrow).unwrap();

    let before = allocations();
    let mut yaw = 0.0;
    for _ in 0..5 {
        engine.prepare(&query, &mut q).unwrap();
        engine.prepare(&reference, &mut r).unwrap();
        yaw += engine.register(&q, &r, &wide).unwrap().pose.yaw;
        yaw += engine.register(&q, &r, &narrow).unwrap().pose.yaw;
        yaw += engine.register_images(&query, &reference, &wide).unwrap().pose.yaw;
        rotate_image(&reference, &geometry, 0.7, &mut query);
        assert!(engine.register_images(&empty, &reference, &wide).is_err());
    }
    let allocated = allocations() - before;
    assert!((yaw / 15.0 + 0.7).abs() < 0.01, "registrations found yaw {}", yaw / 15.0);
    assert_eq!(allocated, 0, "allocations in steady state");
}
