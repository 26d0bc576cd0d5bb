//! Tracking a scan and applying a late global fix allocate nothing once the tracker exists.

use bevplace_edge::bev::BevImage;
use bevplace_edge::config::TrackConfig;
use bevplace_edge::register::{Geometry, Pose2};
use bevplace_edge::track::{GlobalFix, Tracker};

use crate::{allocations, alone};

/// A street seen from `offset_cells` further along it: two walls with posts (a shift of whole cells).
fn street(offset_cells: usize) -> BevImage {
    let mut img = BevImage::zeros(151, 151);
    let px = img.pixels_mut();
    for i in 10..141 {
        px[i * 151 + 60] = 200;
        px[i * 151 + 92] = 150;
    }
    for k in 0..12 {
        let r = (k * 11 + 150 - offset_cells % 11) % 141 + 5;
        px[r * 151 + 70] = 255;
        px[r * 151 + 84] = 220;
    }
    img
}

#[test]
fn tracking_and_corrections_do_not_allocate() {
    let _alone = alone();
    let track = TrackConfig::default();
    let mut tracker = Tracker::new(Geometry::kitti_published(), track.odometry(), track.fuse()).unwrap();
    let scans: Vec<BevImage> = (0..40).map(street).collect();
    let fix = |scan: u64| GlobalFix {
        scan,
        pose: Pose2::new(scan as f64 * 0.4, 0.0, 0.0),
        covariance: [[0.01, 0.0], [0.0, 0.01]],
        yaw_variance: 1e-4,
    };
    // Warm-up fills the history to its capacity once.
    for (k, image) in scans.iter().enumerate().take(5) {
        tracker.scan(k as u64, k as f64 * 0.1, image);
    }
    tracker.global(&fix(2));
    let empty = BevImage::zeros(151, 151);
    let before = allocations();
    for (k, image) in scans.iter().enumerate().skip(5) {
        let tracked = tracker.scan(k as u64, k as f64 * 0.1, image);
        assert!(tracked.odom.is_some());
        if k % 4 == 0 {
            tracker.global(&fix(k as u64 - 3));
        }
    }
    // An empty scan and a gap break the track without allocating either.
    tracker.scan(100, 10.0, &empty);
    tracker.scan(101, 20.0, &scans[0]);
    assert_eq!(allocations() - before, 0, "the steady state allocated");
}
