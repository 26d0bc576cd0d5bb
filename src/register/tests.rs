//! Synthetic scenes seen from known poses; the registration must give back their relative pose.

use super::scene::{render, town};
use super::*;
use crate::rng::Rng;

fn engine() -> Registrar {
    Registrar::new(Geometry::kitti_published(), RegisterConfig::default()).unwrap()
}

/// Register the view from `query` against the view from `reference`; return (result, truth).
fn pair(seed: u64, reference: Pose2, query: Pose2, window: &SearchWindow) -> (Registration, Pose2) {
    let g = Geometry::kitti_published();
    let world = town(seed);
    let (q, r) = (render(&world, query, &g), render(&world, reference, &g));
    let got = engine().register_images(&q, &r, window).unwrap();
    (got, reference.inverse().compose(&query))
}

fn errors(got: &Pose2, truth: &Pose2) -> (f64, f64) {
    ((got.x - truth.x).hypot(got.y - truth.y), wrap_angle(got.yaw - truth.yaw).abs().to_degrees())
}

#[test]
fn pose_algebra() {
    let a = Pose2::new(1.0, 2.0, 0.7);
    let b = Pose2::new(-3.0, 0.5, -2.0);
    let id = a.compose(&a.inverse());
    assert!(id.x.abs() < 1e-12 && id.y.abs() < 1e-12 && id.yaw.abs() < 1e-12);
    let back = a.inverse().compose(&a.compose(&b));
    assert!((back.x - b.x).abs() < 1e-12 && (back.y - b.y).abs() < 1e-12 && (back.yaw - b.yaw).abs() < 1e-12);
    assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12 && (wrap_angle(-0.5) + 0.5).abs() < 1e-12);
}

#[test]
fn wide_search_recovers_known_transforms() {
    let cases = [
        (1, Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.3, -0.7, 37f64.to_radians())),
        (2, Pose2::new(5.0, -3.0, 1.0), Pose2::new(8.2, -1.1, 1.0 + PI - 0.05)),
        (3, Pose2::new(-2.0, 4.0, -2.5), Pose2::new(-6.1, 6.3, 0.4)),
        (4, Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.13, 0.27, -0.6f64.to_radians())),
    ];
    for (seed, reference, query) in cases {
        let (got, truth) = pair(seed, reference, query, &SearchWindow::wide(6.0));
        let (et, ey) = errors(&got.pose, &truth);
        assert!(et < 0.12 && ey < 0.3, "seed {seed}: got {:?}, truth {truth:?} ({et} m, {ey} deg)", got.pose);
        assert!(got.score > 0.5 && got.score <= 1.0, "score {}", got.score);
        let c = got.covariance;
        assert!(c[0][0] > 0.0 && c[1][1] > 0.0 && c[2][2] > 0.0 && c[0][0] < 0.05 && c[2][2] < 1e-3, "{c:?}");
    }
}

#[test]
fn narrow_search_stays_near_the_prior() {
    let truth_ref = Pose2::new(0.0, 0.0, 0.0);
    let query = Pose2::new(0.8, 0.35, 3f64.to_radians());
    let window = SearchWindow::around(Pose2::new(0.5, 0.0, 0.0), 1.0, 5f64.to_radians());
    let (got, truth) = pair(7, truth_ref, query, &window);
    let (et, ey) = errors(&got.pose, &truth);
    assert!(et < 0.1 && ey < 0.3, "got {:?} truth {truth:?}", got.pose);
}

#[test]
fn rotated_copy_gives_minus_the_angle() {
    let g = Geometry::kitti_published();
    let img = render(&town(11), Pose2::default(), &g);
    let mut rotated = BevImage::zeros(1, 1);
    for deg in [23.0f64, 145.0, -100.0] {
        rotate_image(&img, &g, deg.to_radians(), &mut rotated);
        let got = engine().register_images(&rotated, &img, &SearchWindow::wide(5.0)).unwrap();
        let (et, ey) = errors(&got.pose, &Pose2::new(0.0, 0.0, -deg.to_radians()));
        assert!(et < 0.08 && ey < 0.2, "{deg}: {:?}", got.pose);
    }
}

#[test]
fn corridor_is_uncertain_along_its_axis() {
    let g = Geometry::kitti_published();
    let mut world = Vec::new();
    for i in -500..=500 {
        let x = i as f64 * 0.1;
        world.push([x, 3.0, 1.0]);
        world.push([x, -3.5, 1.0]);
    }
    let (q, r) = (render(&world, Pose2::new(0.6, 0.15, 0.0), &g), render(&world, Pose2::default(), &g));
    let window = SearchWindow::around(Pose2::default(), 1.0, 5f64.to_radians());
    let got = engine().register_images(&q, &r, &window).unwrap();
    let c = got.covariance;
    assert!(c[0][0] > 100.0 * c[1][1], "along {} across {}", c[0][0], c[1][1]);
    assert!((got.pose.y - 0.15).abs() < 0.05 && got.pose.yaw.abs() < 0.5f64.to_radians(), "{:?}", got.pose);
}

#[test]
fn empty_and_mismatched_inputs_say_no() {
    let g = Geometry::kitti_published();
    let img = render(&town(5), Pose2::default(), &g);
    let empty = BevImage::zeros(151, 151);
    let mut e = engine();
    let w = SearchWindow::wide(5.0);
    assert_eq!(e.register_images(&empty, &img, &w), Err(NoRegistration::EmptyQuery));
    assert_eq!(e.register_images(&img, &empty, &w), Err(NoRegistration::EmptyReference));
    assert_eq!(e.register_images(&BevImage::zeros(10, 10), &img, &w), Err(NoRegistration::SizeMismatch));
    assert_eq!(e.register_images(&img, &img, &SearchWindow::wide(f64::NAN)), Err(NoRegistration::BadWindow));
    assert_eq!(e.register_images(&img, &img, &SearchWindow::wide(50.0)), Err(NoRegistration::BadWindow));
    let unprepared = e.prepared();
    assert_eq!(e.register(&unprepared, &unprepared, &w), Err(NoRegistration::NotPrepared));
}

#[test]
fn unrelated_or_noisy_images_give_finite_low_scores() {
    let g = Geometry::kitti_published();
    let a = render(&town(21), Pose2::default(), &g);
    let b = render(&town(22), Pose2::default(), &g);
    let mut rng = Rng::new(9);
    let noise = (0..151 * 151).map(|_| if rng.chance(0.05) { rng.range(1.0, 255.0) as u8 } else { 0 }).collect();
    let noise = BevImage::from_pixels(151, 151, noise).unwrap();
    let mut e = engine();
    for (q, r) in [(&a, &b), (&noise, &a), (&a, &noise)] {
        match e.register_images(q, r, &SearchWindow::wide(5.0)) {
            Ok(got) => {
                assert!(got.score.is_finite() && got.score < 0.5, "{got:?}");
                assert!(got.covariance.iter().flatten().all(|v| v.is_finite()));
            }
            Err(err) => assert_eq!(err, NoRegistration::NoOverlap),
        }
    }
}

#[test]
fn deterministic() {
    let g = Geometry::kitti_published();
    let world = town(3);
    let q = render(&world, Pose2::new(2.0, 1.0, 2.0), &g);
    let r = render(&world, Pose2::default(), &g);
    let w = SearchWindow::wide(5.0);
    let a = engine().register_images(&q, &r, &w).unwrap();
    let mut e = engine();
    e.register_images(&r, &q, &w).unwrap();
    assert_eq!(e.register_images(&q, &r, &w).unwrap(), a);
}

#[test]
fn unusable_settings_are_refused() {
    let g = Geometry::kitti_published();
    let bad = [
        RegisterConfig { max_translation_m: f64::NAN, ..RegisterConfig::default() },
        RegisterConfig { fine_sigma: -1.0, ..RegisterConfig::default() },
        RegisterConfig { yaw_steps: 2, ..RegisterConfig::default() },
        RegisterConfig { refine_candidates: 0, ..RegisterConfig::default() },
        RegisterConfig { covariance_scale: 0.0, ..RegisterConfig::default() },
    ];
    for config in bad {
        assert!(Registrar::new(g, config).is_err(), "{config:?}");
    }
    assert!(Registrar::new(Geometry { cell_size: 0.0, ..g }, RegisterConfig::default()).is_err());
}
