//! The point odometry on simulated drives: decoded packets of the simulator's sensors.

use super::*;
use crate::register::wrap_angle;
use crate::scan::{fill_from_sensor, PointCloud};
use crate::sensor::{AssemblerConfig, Calibration, Decoder, DecoderConfig, ScanAssembler, SensorModel};
use crate::sim::{SimConfig, Simulation};

/// The scans (points with their own time, scan time in s) and true planar poses of `frames`
/// revolutions of `model` in the simulated town of `seed`.
fn drive(model: SensorModel, seed: u64, frames: usize) -> (Vec<(PointCloud, f64)>, Vec<Pose2>) {
    drive_from(model, seed, 0, frames, false)
}

/// The same from revolution `start` of the drive.
/// `frames` revolutions of the drive from `start`; `sharp`: its U-turn (2.25 m radius) taken at
/// the cruising 8 m/s instead of the speed it allows, 20 degrees a revolution from one revolution
/// to the next (204 degrees/s, beyond a vehicle: the sharpest turn the odometry is tested on).
fn drive_from(
    model: SensorModel,
    seed: u64,
    start: usize,
    frames: usize,
    sharp: bool,
) -> (Vec<(PointCloud, f64)>, Vec<Pose2>) {
    let mut config = SimConfig::new(model, seed, "unused");
    config.frames = Some(frames);
    config.start_frame = start;
    if sharp {
        config.route.turn_lateral_accel_mps2 = 1e9;
    }
    let sim = Simulation::new(&config).expect("simulation");
    let decoder = Decoder::new(model, Calibration::builtin(model).unwrap(), DecoderConfig::default()).unwrap();
    let mut assembler = ScanAssembler::new(decoder, AssemblerConfig::for_model(model));
    let mut scans = Vec::new();
    for n in sim.first_packet()..sim.first_packet() + sim.packet_count() {
        let packet = sim.packet(n);
        if let Some(scan) = assembler.push(&packet.payload) {
            let mut cloud = PointCloud::with_capacity(scan.points.len());
            fill_from_sensor(scan.points, &mut cloud);
            scans.push((cloud, packet.time_us as f64 * 1e-6));
        }
    }
    let poses = sim.frame_poses().iter().map(|p| Pose2::new(p.x, p.y, p.yaw)).collect();
    (scans, poses)
}

#[test]
fn follows_a_simulated_drive_with_its_own_points() {
    let (scans, truth) = drive(SensorModel::Vlp16, 3, 80);
    assert!(scans.len() >= 78, "{} scans", scans.len());
    let max_points = scans.iter().map(|s| s.0.len()).max().unwrap();
    let mut odometry = PointOdometry::new(PointParams::default(), Sweep::kitti(), 0.5, max_points).unwrap();
    let mut last = None;
    for (k, (cloud, time_s)) in scans.iter().enumerate() {
        let o = odometry.track(cloud.points(), cloud.has_time(), *time_s).expect("usable scan");
        assert_eq!(o.segment, 0, "scan {k} broke the track: {:?}", o.lost);
        last = Some(o);
    }
    // Scans are cut where the simulated head starts: scan k is revolution k.
    let (first, end) = (truth[0], truth[scans.len() - 1]);
    let want = first.inverse().compose(&end);
    let o = last.unwrap();
    let err = (o.pose.x - want.x).hypot(o.pose.y - want.y);
    assert!(err < 0.02 * o.distance_m, "odometry {:?} vs {want:?}: {err:.3} m over {:.1} m", o.pose, o.distance_m);
    assert!(wrap_angle(o.pose.yaw - want.yaw).abs() < 0.5f64.to_radians(), "{:?} vs {want:?}", o.pose);
    assert_eq!(odometry.stats().map_refused, 0);
    assert!((odometry.stats().ground.expect("ground").height_m - 1.73).abs() < 0.1, "{:?}", odometry.stats());
}

#[test]
fn too_few_points_and_gaps_start_new_segments() {
    let (scans, _) = drive(SensorModel::Vlp16, 3, 6);
    let max_points = scans.iter().map(|s| s.0.len()).max().unwrap();
    let mut odometry = PointOdometry::new(PointParams::default(), Sweep::kitti(), 0.5, max_points).unwrap();
    let (cloud, t0) = &scans[0];
    assert_eq!(odometry.track(cloud.points(), true, *t0).unwrap().segment, 0);
    assert!(matches!(odometry.track(&cloud.points()[..10], true, t0 + 0.1), Err(TrackLost::Points(_))));
    let o = odometry.track(scans[1].0.points(), true, scans[1].1).unwrap();
    assert_eq!((o.segment, o.lost), (1, None), "after an unusable scan the next one starts afresh");
    let o = odometry.track(scans[2].0.points(), true, scans[2].1 + 5.0).unwrap();
    assert_eq!(o.segment, 2);
    assert!(matches!(o.lost, Some(TrackLost::Gap(_))));
}

/// The deskewing needs each point's time in its scan: the assembler counts it from the scan's
/// first packet (the decoder's offsets are from each point's own packet, under 1.4 ms).
#[test]
fn assembled_points_carry_their_time_in_the_scan() {
    let (scans, _) = drive(SensorModel::Vlp16, 3, 3);
    for (cloud, _) in &scans {
        let times = cloud.points().iter().map(|p| p.time);
        let (lo, hi) = times.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), t| (lo.min(t), hi.max(t)));
        assert!((0.0..0.002).contains(&lo), "first firing {lo} s after the first packet");
        assert!((hi - 0.1).abs() < 0.002, "last firing {hi} s: one 10 Hz revolution");
    }
}

/// The simulated drive's U-turn (seed 1, revolutions 840..895, the turn from 872): 8 m/s around a
/// 2.25 m radius, 20 degrees a revolution and within each sweep. Registered from the
/// constant-velocity guess alone the track converged into the wrong place (half the points without
/// a partner) and went on 180 degrees wrong without a word. Now a step with few partners is tried
/// again from headings around the guess, and one that still fits badly breaks the track: no
/// segment goes on with a wrong heading. (The first steps of a segment begun inside the turn, with
/// no velocity yet to deskew with, can still fall short by up to 1.5 m: docs/track.md.)
#[test]
fn a_turn_sharper_than_the_prediction_is_followed_or_breaks_the_track() {
    let (scans, truth) = drive_from(SensorModel::Vlp16, 1, 840, 55, true);
    let max_points = scans.iter().map(|s| s.0.len()).max().unwrap();
    let mut odometry = PointOdometry::new(PointParams::default(), Sweep::kitti(), 0.5, max_points).unwrap();
    let mut start = 0;
    let mut most_work: f64 = 0.0;
    for (k, (cloud, time_s)) in scans.iter().enumerate() {
        let o = odometry.track(cloud.points(), true, *time_s).expect("usable scan");
        most_work = most_work.max(odometry.stats().iterations);
        if o.lost.is_some() {
            start = k;
        }
        let want = truth[start].inverse().compose(&truth[k]);
        assert!(wrap_angle(o.pose.yaw - want.yaw).abs() < 2f64.to_radians(), "scan {k}: {:?} vs {want:?}", o.pose);
        if start == 0 {
            let err = (o.pose.x - want.x).hypot(o.pose.y - want.y);
            assert!(err < 0.3, "scan {k}, first segment: {:?} vs {want:?}", o.pose);
        }
    }
    let turned = truth[0].inverse().compose(&truth[scans.len() - 1]);
    assert!(wrap_angle(turned.yaw).abs() > 170f64.to_radians(), "the stretch holds the U-turn: {turned:?}");
    // A live scan has about 100 ms: the turn's registrations stay within a bounded work.
    let bound = 2.5 * PointParams::default().max_iterations as f64;
    assert!(most_work <= bound, "the costliest scan took {most_work:.0} iterations over its points (at most {bound})");
}

/// Under load a live run drops scans: the same U-turn with every other revolution, 40 degrees a
/// step, is followed through the turn with the right heading. (Two steps break on the share of
/// partners, not on the heading: a VLP-16's rings move 1.6 m on the ground between the scans kept,
/// and a third of the points land where the local map has none.)
#[test]
fn the_turn_with_every_other_scan_dropped_keeps_its_heading() {
    let (scans, truth) = drive_from(SensorModel::Vlp16, 1, 840, 55, true);
    let max_points = scans.iter().map(|s| s.0.len()).max().unwrap();
    let mut odometry = PointOdometry::new(PointParams::default(), Sweep::kitti(), 0.5, max_points).unwrap();
    let (mut start, mut breaks) = (0, 0);
    for (k, (cloud, time_s)) in scans.iter().enumerate().step_by(2) {
        let o = odometry.track(cloud.points(), true, *time_s).expect("usable scan");
        if o.lost.is_some() {
            (start, breaks) = (k, breaks + 1);
        }
        let want = truth[start].inverse().compose(&truth[k]);
        assert!(wrap_angle(o.pose.yaw - want.yaw).abs() < 2f64.to_radians(), "scan {k}: {:?} vs {want:?}", o.pose);
    }
    assert!(breaks <= 2, "{breaks} breaks");
}

/// The second thread changes where the sums are made, not what they are: the same drive tracked
/// on one thread and on two gives the same poses (to the summation order's rounding).
#[test]
fn two_threads_track_a_drive_as_one() {
    let (scans, _) = drive(SensorModel::Vlp32c, 3, 20);
    let max_points = scans.iter().map(|s| s.0.len()).max().unwrap();
    let mut one =
        PointOdometry::new(PointParams { threads: 1, ..PointParams::default() }, Sweep::kitti(), 0.5, max_points)
            .unwrap();
    let mut two = PointOdometry::new(PointParams::default(), Sweep::kitti(), 0.5, max_points).unwrap();
    assert!(one.helper.is_none() && two.helper.is_some());
    for (k, (cloud, time_s)) in scans.iter().enumerate() {
        let a = one.track(cloud.points(), true, *time_s).expect("usable scan");
        let b = two.track(cloud.points(), true, *time_s).expect("usable scan");
        let registered = two.source_points.len();
        assert!(k == 0 || registered >= Helper::MIN_POINTS, "scan {k}: {registered} points, on one thread");
        assert_eq!((a.segment, b.segment), (0, 0));
        let d = a.pose.inverse().compose(&b.pose);
        assert!(d.x.hypot(d.y) < 1e-6 && d.yaw.abs() < 1e-8, "{:?} vs {:?}", a.pose, b.pose);
    }
}
