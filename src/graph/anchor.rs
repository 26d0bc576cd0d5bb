//! GNSS positions as priors of the pose graph (`map build --gnss`): the log's samples on a tangent
//! plane (x east, y north), matched to the scans by time, the graph turned onto them before it is
//! solved with them, and the map's origin at the first scan afterwards. docs/map.md, "GNSS anchoring".

use nalgebra::Matrix2;

use super::gnss_log::{Clock, GnssLog};
use super::Prior;
use crate::map::GeodeticOrigin;
use crate::output::geodetic::{Geodetic, GeodeticError, LocalTangentPlane, MapAxes};
use crate::register::{wrap_angle, Pose2};

/// How the samples are matched to the scans.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AnchorParams {
    /// A scan takes a position only between two samples each at most this far from it in time (s).
    pub(crate) max_gap_s: f64,
    /// The antenna's position in the scan's frame (x forward, y left; m).
    pub(crate) lever_m: [f64; 2],
}

/// The samples matched to the scans.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Matched {
    /// The plane the priors are on: at the samples' mean position, x east, y north.
    pub(crate) plane: LocalTangentPlane,
    /// A prior for each matched scan (its index into the scans).
    pub(crate) priors: Vec<Prior>,
    /// Scans without one (no sample within the gap on either side).
    pub(crate) unmatched: usize,
    /// The share of a sample each prior carries: the scans' interval over the samples' (at most 1),
    /// so that a slower log does not count each sample once per scan.
    pub(crate) share: f64,
}

/// Why the log cannot anchor the drive.
#[derive(Debug, PartialEq, thiserror::Error)]
pub(crate) enum AnchorError {
    #[error(
        "GNSS: no scan lies between two samples within {max_gap_s} s of it: the log's times {log:.2?} s, the scans' \
         {scans:.2?} s on the log's clock ({clock:?}); a CSV log's times must be on the scans' clock"
    )]
    NoOverlap { max_gap_s: f64, log: (f64, f64), scans: (f64, f64), clock: Clock },
    #[error(
        "GNSS: the positions matched to scans spread {spread_m:.1} m (rms about their mean), under {} times their \
         sigma ({sigma_m:.1} m): too little to orient the map",
        MIN_SPREAD_SIGMAS
    )]
    TooSmall { spread_m: f64, sigma_m: f64 },
    #[error("GNSS: {0}")]
    Origin(#[from] GeodeticError),
}

/// The spread of the matched positions needed to orient the map, in their median sigma.
const MIN_SPREAD_SIGMAS: f64 = 10.0;
/// Seconds of a day; the half of it decides which day an NMEA time is on.
const DAY_S: f64 = 86_400.0;

/// The scans' times (s, on the scans' clock) on the log's: for NMEA, less the UTC midnight
/// before the first scan, and a day either way when the log starts more than half a day off.
fn on_log_clock(log: &GnssLog, scan_times_s: &[f64]) -> Vec<f64> {
    let (Clock::UtcTimeOfDay, Some(&first), Some(log_first)) =
        (log.clock, scan_times_s.first(), log.samples.first().map(|s| s.time_s))
    else {
        return scan_times_s.to_vec();
    };
    let mut offset = -(first / DAY_S).floor() * DAY_S;
    if log_first - (first + offset) > DAY_S / 2.0 {
        offset += DAY_S;
    } else if (first + offset) - log_first > DAY_S / 2.0 {
        offset -= DAY_S;
    }
    scan_times_s.iter().map(|t| t + offset).collect()
}

fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied()
}

/// The log's samples as priors of the scans at `scan_times_s`: each scan between two samples
/// within the gap takes the position interpolated between them, with the larger of their sigmas.
pub(crate) fn match_scans(log: &GnssLog, scan_times_s: &[f64], params: &AnchorParams) -> Result<Matched, AnchorError> {
    let samples = &log.samples;
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Err(AnchorError::NoOverlap {
            max_gap_s: params.max_gap_s,
            log: (f64::NAN, f64::NAN),
            scans: (f64::NAN, f64::NAN),
            clock: log.clock,
        });
    };
    let count = samples.len() as f64;
    let alts: Vec<f64> = samples.iter().filter_map(|s| s.alt_m).collect();
    let origin = Geodetic {
        lat_deg: samples.iter().map(|s| s.lat_deg).sum::<f64>() / count,
        lon_deg: samples.iter().map(|s| s.lon_deg).sum::<f64>() / count,
        alt_m: if alts.is_empty() { 0.0 } else { alts.iter().sum::<f64>() / alts.len() as f64 },
        geoid_separation_m: 0.0,
    };
    let plane = LocalTangentPlane::new(origin, MapAxes::default())?;
    let local: Vec<[f64; 2]> = samples
        .iter()
        .map(|s| {
            let p = plane.to_local(&Geodetic { lat_deg: s.lat_deg, lon_deg: s.lon_deg, ..origin });
            [p[0], p[1]]
        })
        .collect();
    let times = on_log_clock(log, scan_times_s);
    let interval = |t: &mut dyn Iterator<Item = f64>| {
        let t: Vec<f64> = t.collect();
        median(t.windows(2).map(|w| w[1] - w[0]).collect())
    };
    let share = match (interval(&mut times.iter().copied()), interval(&mut samples.iter().map(|s| s.time_s))) {
        (Some(scans), Some(log)) if log > 0.0 => (scans / log).min(1.0),
        _ => 1.0,
    };
    let mut priors = Vec::new();
    for (node, &t) in times.iter().enumerate() {
        let after = samples.partition_point(|s| s.time_s <= t);
        let Some(i) = after.checked_sub(1) else { continue };
        let j = if samples[i].time_s == t { i } else { after };
        let Some(b) = samples.get(j) else { continue };
        let a = &samples[i];
        if t - a.time_s > params.max_gap_s || b.time_s - t > params.max_gap_s {
            continue;
        }
        let f = if j == i { 0.0 } else { (t - a.time_s) / (b.time_s - a.time_s) };
        let position = [0, 1].map(|k| local[i][k] + f * (local[j][k] - local[i][k]));
        let sigma = [0, 1].map(|k| a.sigma_en_m[k].max(b.sigma_en_m[k]));
        let information = Matrix2::new(share / (sigma[0] * sigma[0]), 0.0, 0.0, share / (sigma[1] * sigma[1]));
        priors.push(Prior { node, position, lever: params.lever_m, information });
    }
    if priors.is_empty() {
        let span = |v: &[f64]| (v.first().copied().unwrap_or(f64::NAN), v.last().copied().unwrap_or(f64::NAN));
        return Err(AnchorError::NoOverlap {
            max_gap_s: params.max_gap_s,
            log: (first.time_s, last.time_s),
            scans: span(&times),
            clock: log.clock,
        });
    }
    Ok(Matched { plane, unmatched: times.len() - priors.len(), priors, share })
}

/// The antenna's position of `pose`.
pub(crate) fn antenna(pose: &Pose2, lever: [f64; 2]) -> [f64; 2] {
    let (s, c) = pose.yaw.sin_cos();
    [pose.x + c * lever[0] - s * lever[1], pose.y + s * lever[0] + c * lever[1]]
}

/// The rigid motion that takes the poses' antennas onto their priors: weighted least squares
/// (2D Kabsch), reweighted with a Cauchy loss of 3 sigma so that bad samples do not turn it.
pub(crate) fn align(poses: &[Pose2], priors: &[Prior]) -> Result<Pose2, AnchorError> {
    let sigma2: Vec<f64> = priors.iter().map(|p| 2.0 / (p.information[(0, 0)] + p.information[(1, 1)])).collect();
    let from: Vec<[f64; 2]> = priors.iter().map(|p| antenna(&poses[p.node], p.lever)).collect();
    let spread = {
        let mean = [0, 1].map(|k| priors.iter().map(|p| p.position[k]).sum::<f64>() / priors.len() as f64);
        let sum: f64 =
            priors.iter().map(|p| (p.position[0] - mean[0]).powi(2) + (p.position[1] - mean[1]).powi(2)).sum();
        (sum / priors.len() as f64).sqrt()
    };
    let sigma = median(sigma2.iter().map(|v| v.sqrt()).collect()).unwrap_or(f64::INFINITY);
    if spread.is_nan() || spread < MIN_SPREAD_SIGMAS * sigma {
        return Err(AnchorError::TooSmall { spread_m: spread, sigma_m: sigma });
    }
    let mut robust = vec![1.0; priors.len()];
    let mut motion = Pose2::default();
    for _ in 0..10 {
        let w: Vec<f64> = robust.iter().zip(&sigma2).map(|(r, s2)| r / s2).collect();
        let total: f64 = w.iter().sum();
        let centre = |pts: &mut dyn Iterator<Item = [f64; 2]>| {
            let mut c = [0.0; 2];
            for (p, wk) in pts.zip(&w) {
                c = [c[0] + wk * p[0], c[1] + wk * p[1]];
            }
            [c[0] / total, c[1] / total]
        };
        let a = centre(&mut from.iter().copied());
        let b = centre(&mut priors.iter().map(|p| p.position));
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for ((f, p), wk) in from.iter().zip(priors).zip(&w) {
            let (u, v) = ([f[0] - a[0], f[1] - a[1]], [p.position[0] - b[0], p.position[1] - b[1]]);
            sxx += wk * (u[0] * v[0] + u[1] * v[1]);
            sxy += wk * (u[0] * v[1] - u[1] * v[0]);
        }
        let yaw = sxy.atan2(sxx);
        let (s, c) = yaw.sin_cos();
        motion = Pose2::new(b[0] - (c * a[0] - s * a[1]), b[1] - (s * a[0] + c * a[1]), yaw);
        for ((r, f), (p, s2)) in robust.iter_mut().zip(&from).zip(priors.iter().zip(&sigma2)) {
            let moved = motion.compose(&Pose2::new(f[0], f[1], 0.0));
            let e2 = ((moved.x - p.position[0]).powi(2) + (moved.y - p.position[1]).powi(2)) / s2;
            *r = 1.0 / (1.0 + e2 / 9.0);
        }
    }
    Ok(motion)
}

/// The map's origin at the first pose (x east, so a heading of 90 degrees), and the poses
/// carried from `plane` onto the tangent plane there.
pub(crate) fn recentre(
    plane: &LocalTangentPlane,
    poses: &[Pose2],
) -> Result<(GeodeticOrigin, Vec<Pose2>), AnchorError> {
    let first = poses.first().copied().unwrap_or_default();
    let at = plane.to_geodetic([first.x, first.y, 0.0]);
    let new = LocalTangentPlane::new(Geodetic { geoid_separation_m: 0.0, ..at }, MapAxes::default())?;
    let carried = poses
        .iter()
        .map(|p| {
            let (s, c) = p.yaw.sin_cos();
            let a = new.to_local(&plane.to_geodetic([p.x, p.y, 0.0]));
            let b = new.to_local(&plane.to_geodetic([p.x + c, p.y + s, 0.0]));
            Pose2::new(a[0], a[1], wrap_angle((b[1] - a[1]).atan2(b[0] - a[0])))
        })
        .collect();
    Ok((GeodeticOrigin { lat_deg: at.lat_deg, lon_deg: at.lon_deg, alt_m: at.alt_m, heading_deg: 90.0 }, carried))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::gnss_log::{Dropped, Sample};

    fn log(clock: Clock, samples: Vec<Sample>) -> GnssLog {
        GnssLog { samples, clock, dropped: Dropped::default(), sigma_from_gst: 0, sigma_from_hdop: 0 }
    }

    /// Samples at `times` moving east at 10 m/s from (47 N, 8 E), sigmas 1 m east and 2 m north.
    fn eastward(times: &[f64]) -> Vec<Sample> {
        let start = Geodetic { lat_deg: 47.0, lon_deg: 8.0, alt_m: 500.0, geoid_separation_m: 0.0 };
        let plane = LocalTangentPlane::new(start, MapAxes::default()).unwrap();
        times
            .iter()
            .map(|&t| {
                let g = plane.to_geodetic([10.0 * (t - times[0]), 0.0, 0.0]);
                Sample { time_s: t, lat_deg: g.lat_deg, lon_deg: g.lon_deg, alt_m: Some(500.0), sigma_en_m: [1.0, 2.0] }
            })
            .collect()
    }

    const PARAMS: AnchorParams = AnchorParams { max_gap_s: 1.0, lever_m: [0.0, 0.0] };

    #[test]
    fn scans_between_two_samples_take_the_interpolated_position() {
        // Samples at 1 Hz with one gap of 3 s (12..15); scans at 10 Hz from 9.95 to 17.
        let times = [10.0, 11.0, 12.0, 15.0, 16.0];
        let log = log(Clock::Scans, eastward(&times));
        let scans: Vec<f64> = (0..72).map(|k| 9.95 + 0.1 * k as f64).collect();
        let m = match_scans(&log, &scans, &PARAMS).unwrap();
        let matched: Vec<usize> = m.priors.iter().map(|p| p.node).collect();
        // 9.95 is before the first sample, 12.05..14.95 in the gap, after 16 past the last.
        assert_eq!(matched, (1..=20).chain(51..=60).collect::<Vec<_>>());
        assert_eq!(m.unmatched, 72 - 30);
        assert!((m.share - 0.1).abs() < 1e-9, "10 scans a sample: {}", m.share);
        let x = |node: usize| m.priors.iter().find(|p| p.node == node).unwrap().position[0];
        // Scans 1 and 6 are 0.5 s apart: 5 m (the plane's origin is the samples' mean).
        assert!(((x(6) - x(1)) - 5.0).abs() < 1e-3, "{} {}", x(6), x(1));
        assert!((x(56) - x(51) - 5.0).abs() < 1e-3);
        let p = m.priors[0];
        assert!((p.information[(0, 0)] - 0.1).abs() < 1e-12 && (p.information[(1, 1)] - 0.025).abs() < 1e-12);
    }

    #[test]
    fn nmea_times_of_day_meet_unix_stamps() {
        // Scans on 2024-01-01 at 00:59:30.05 UTC and after; the log at the same times of day.
        let start = 1_704_070_770.0;
        let scans: Vec<f64> = (0..50).map(|k| start + 0.05 + 0.1 * k as f64).collect();
        let day = start - (start / DAY_S).floor() * DAY_S;
        let log = log(Clock::UtcTimeOfDay, eastward(&(0..6).map(|k| day + k as f64).collect::<Vec<_>>()));
        let m = match_scans(&log, &scans, &PARAMS).unwrap();
        assert_eq!(m.priors.len(), 50);
        // Across midnight: the log from 23:59:58 (its times continue past 86 400 s), the scans
        // from 00:00:00.25 of the next day.
        let late = log_at(vec![DAY_S - 2.0, DAY_S - 1.0, DAY_S, DAY_S + 1.0]);
        let scans: Vec<f64> = (0..20).map(|k| 1_704_067_200.25 + 0.1 * k as f64).collect();
        let m = match_scans(&late, &scans, &PARAMS).unwrap();
        assert_eq!(m.priors.iter().map(|p| p.node).collect::<Vec<_>>(), (0..=7).collect::<Vec<_>>());
    }

    fn log_at(times: Vec<f64>) -> GnssLog {
        log(Clock::UtcTimeOfDay, eastward(&times))
    }

    #[test]
    fn no_overlap_in_time_is_an_error() {
        let far = log(Clock::Scans, eastward(&[100.0, 101.0, 102.0]));
        let scans: Vec<f64> = (0..10).map(|k| 0.1 * k as f64).collect();
        let err = match_scans(&far, &scans, &PARAMS).unwrap_err();
        assert!(matches!(err, AnchorError::NoOverlap { .. }), "{err}");
        assert!(err.to_string().contains("100.00"), "{err}");
        let empty = match_scans(&log(Clock::UtcTimeOfDay, Vec::new()), &scans, &PARAMS);
        assert!(matches!(empty, Err(AnchorError::NoOverlap { .. })));
    }

    fn turned(poses: &[Pose2], by: Pose2) -> Vec<Pose2> {
        poses.iter().map(|p| by.compose(p)).collect()
    }

    #[test]
    fn the_alignment_finds_the_motion_despite_a_bad_sample() {
        // An L-shaped drive of 100 + 50 m, in the first scan's frame.
        let poses: Vec<Pose2> = (0..150)
            .map(|k| if k < 100 { Pose2::new(k as f64, 0.0, 0.0) } else { Pose2::new(99.0, (k - 99) as f64, 1.5) })
            .collect();
        let truth = Pose2::new(30.0, -20.0, 2.0);
        let lever = [0.4, 0.1];
        let information = Matrix2::identity();
        let mut priors: Vec<Prior> = turned(&poses, truth)
            .iter()
            .enumerate()
            .map(|(node, p)| Prior { node, position: antenna(p, lever), lever, information })
            .collect();
        priors[70].position[0] += 200.0;
        let found = align(&poses, &priors).unwrap();
        assert!((found.x - truth.x).abs() < 0.05 && (found.y - truth.y).abs() < 0.05, "{found:?}");
        assert!(wrap_angle(found.yaw - truth.yaw).abs() < 1e-3, "{found:?}");
        // Too little spread to orient anything.
        let still: Vec<Prior> = priors.iter().take(5).copied().collect();
        assert!(matches!(align(&poses, &still), Err(AnchorError::TooSmall { .. })));
    }

    #[test]
    fn recentring_keeps_every_pose_on_the_earth() {
        let plane = LocalTangentPlane::new(
            Geodetic { lat_deg: 60.0, lon_deg: 25.0, alt_m: 30.0, geoid_separation_m: 0.0 },
            MapAxes::default(),
        )
        .unwrap();
        let poses = [Pose2::new(-400.0, 250.0, 0.3), Pose2::new(300.0, -200.0, -2.0), Pose2::new(0.0, 0.0, 3.1)];
        let (origin, carried) = recentre(&plane, &poses).unwrap();
        assert!(carried[0].x.abs() < 1e-6 && carried[0].y.abs() < 1e-6, "the first pose is the origin");
        assert_eq!(origin.heading_deg, 90.0);
        let new = LocalTangentPlane::new(
            Geodetic { lat_deg: origin.lat_deg, lon_deg: origin.lon_deg, alt_m: origin.alt_m, geoid_separation_m: 0.0 },
            MapAxes::default(),
        )
        .unwrap();
        for (p, q) in poses.iter().zip(&carried) {
            let (a, b) = (plane.to_geodetic([p.x, p.y, 0.0]), new.to_geodetic([q.x, q.y, 0.0]));
            let back = plane.to_local(&b);
            assert!((back[0] - p.x).hypot(back[1] - p.y) < 0.01, "{a:?} {b:?}");
            // 700 m apart the two planes' norths differ by about 700 m / 6400 km * tan(60) = 2e-4 rad.
            assert!(wrap_angle(q.yaw - p.yaw).abs() < 1e-3);
        }
    }
}
