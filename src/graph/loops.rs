//! Loop closures of a drive: candidates by descriptor retrieval among the frames older than a window,
//! verified by registration (score, the map's gate, and consistency with the odometry's stated drift).

use rayon::prelude::*;

use crate::bev::BevImage;
use crate::map::{Compression, DEFAULT_DIMS};
use crate::model::Descriptor;
use crate::register::{wrap_angle, Geometry, Pose2, RegisterConfig, Registrar, Registration, SearchWindow};

/// Settings of the loop search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LoopParams {
    /// Candidates of frame j are the frames up to j - this.
    pub(crate) window_frames: usize,
    /// Candidates per frame, best by descriptor distance.
    pub(crate) top_k: usize,
    /// Largest feature distance of a candidate (the map's `accept_feature_distance`).
    pub(crate) max_feature_distance: f64,
    /// Lowest registration score of a loop (the map's `accept_registration_score`).
    pub(crate) accept_score: f64,
    /// Translation window of the registration, and the gate: a loop further apart is dropped (the
    /// map's reference radius, as the locate stage's).
    pub(crate) window_m: f64,
    /// A loop is consistent with the odometry when it lies within this many of its standard
    /// deviations (the drift it states over the path between the two frames, plus the loop's own).
    pub(crate) consistency_sigmas: f64,
}

/// A frame and an older one that look alike.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Candidate {
    /// The newer frame (index into the drive).
    pub(crate) query: usize,
    /// The older one.
    pub(crate) reference: usize,
    pub(crate) feature_distance: f32,
}

/// The frames that may close a loop with frame `j` are those before this one: every frame of an
/// earlier drive (the drives begin at `drive_starts`), and those of its own drive older by at least
/// the window.
fn partners_end(j: usize, drive_starts: &[usize], params: &LoopParams) -> usize {
    let drive_start = drive_starts.iter().rev().find(|&&s| s <= j).copied().unwrap_or(0);
    drive_start.max((j + 1).saturating_sub(params.window_frames))
}

/// For each frame, the `top_k` older frames nearest in descriptor distance within
/// `max_feature_distance`: those of earlier drives (the drives begin at `drive_starts`) and those
/// of its own drive older by at least the window. Distances go through a PCA of the drives' own
/// descriptors with each one's residual, as a map's (docs/map.md), when there are enough to fit one.
pub(crate) fn candidates(descriptors: &[Descriptor], drive_starts: &[usize], params: &LoopParams) -> Vec<Candidate> {
    let n = descriptors.len();
    let projected: Vec<(Vec<f32>, f32)> = match Compression::fit(descriptors, DEFAULT_DIMS) {
        Ok(c) if n > 4 * DEFAULT_DIMS => descriptors
            .iter()
            .map(|d| {
                let (p, r) = c.project_descriptor(d);
                (p.values().to_vec(), r)
            })
            .collect(),
        _ => descriptors.iter().map(|d| (d.values().to_vec(), 0.0)).collect(),
    };
    let limit = (params.max_feature_distance * params.max_feature_distance) as f32;
    (0..n)
        .into_par_iter()
        .flat_map_iter(|j| {
            let (q, rq) = &projected[j];
            let older = partners_end(j, drive_starts, params);
            let mut best: Vec<(f32, usize)> = Vec::with_capacity(params.top_k + 1);
            for (i, (e, re)) in projected[..older].iter().enumerate() {
                let d: f32 = q.iter().zip(e).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() + rq + re;
                if d > limit || best.len() == params.top_k && best.last().is_some_and(|w| d >= w.0) {
                    continue;
                }
                let at = best.partition_point(|w| w.0 <= d);
                best.insert(at, (d, i));
                best.truncate(params.top_k);
            }
            best.into_iter().map(move |(d, i)| Candidate {
                query: j,
                reference: i,
                feature_distance: d.max(0.0).sqrt(),
            })
        })
        .collect()
}

/// For every `every`-th frame, the nearest frame by the positions `poses` (the graph's first
/// solution) within `params.window_m` among those that may close a loop with it (as
/// [`candidates`]) and are not in `linked` (query, reference), with a window of `window_m` and
/// `window_yaw_rad` around the relative pose the solution gives: the loops retrieval missed (a
/// parallel lane, the far side of a street, whose images share less), sought where the graph now
/// puts the frames.
pub(crate) fn proximity_pairs(
    poses: &[Pose2],
    drive_starts: &[usize],
    linked: &std::collections::HashSet<(usize, usize)>,
    every: usize,
    (window_m, window_yaw_rad): (f64, f64),
    params: &LoopParams,
) -> Vec<(usize, usize, SearchWindow)> {
    (0..poses.len())
        .step_by(every.max(1))
        .collect::<Vec<_>>()
        .into_par_iter()
        .filter_map(|j| {
            let older = partners_end(j, drive_starts, params);
            let p = poses[j];
            let (i, _) = (0..older)
                .filter(|&i| !linked.contains(&(j, i)))
                .map(|i| (i, (poses[i].x - p.x).hypot(poses[i].y - p.y)))
                .filter(|&(_, d)| d <= params.window_m)
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            let prior = poses[i].inverse().compose(&p);
            Some((j, i, SearchWindow::around(prior, window_m, window_yaw_rad)))
        })
        .collect()
}

/// Register each pair's query image against its reference image within its window (query,
/// reference, window): the pose of the query in the reference's frame, or `None` when the
/// registration fails. The engine's translation limit is `params.window_m`.
pub(crate) fn register(
    geometry: &Geometry,
    images: &[BevImage],
    pairs: &[(usize, usize, SearchWindow)],
    params: &LoopParams,
) -> Result<Vec<Option<Registration>>, crate::register::ConfigError> {
    let config = RegisterConfig { max_translation_m: params.window_m, ..RegisterConfig::default() };
    Registrar::new(*geometry, config)?;
    Ok(pairs
        .par_iter()
        .map_init(
            || {
                let registrar = Registrar::new(*geometry, config).expect("checked above");
                let (q, r) = (registrar.prepared(), registrar.prepared());
                (registrar, q, r)
            },
            |(registrar, q, r), &(query, reference, window)| {
                registrar.prepare(&images[query], q).ok()?;
                registrar.prepare(&images[reference], r).ok()?;
                registrar.register(q, r, &window).ok()
            },
        )
        .collect())
}

/// The 360-degree window of a loop candidate (the map's reference radius around the older frame).
pub(crate) fn loop_window(params: &LoopParams) -> SearchWindow {
    SearchWindow::wide(params.window_m)
}

/// Why a registered candidate is not a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Refusal {
    /// The registration failed.
    Unregistered,
    /// Its score is below the acceptance score.
    LowScore,
    /// It puts the frames further apart than the window.
    Gate,
    /// It disagrees with the odometry beyond the odometry's stated drift.
    Inconsistent,
}

/// The odometry between two frames of one segment: the relative pose and the path length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct OdometryBetween {
    pub(crate) relative: Pose2,
    pub(crate) distance_m: f64,
}

/// The odometry's stated drift (the tracker's, docs/track.md): over a path of d metres, a position
/// standard deviation of `fraction * d + yaw_rad_per_m * d^2 / 2` and a yaw one of `yaw_rad_per_m * d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Drift {
    pub(crate) fraction: f64,
    pub(crate) yaw_rad_per_m: f64,
}

/// Whether `registration` is a loop: its score, the gate, and (when the two frames are in one
/// segment, `odometry`) its agreement with the odometry within the stated drift.
pub(crate) fn verify(
    registration: Option<&Registration>,
    odometry: Option<OdometryBetween>,
    drift: Drift,
    params: &LoopParams,
) -> Result<(), Refusal> {
    let reg = registration.ok_or(Refusal::Unregistered)?;
    if reg.score < params.accept_score {
        return Err(Refusal::LowScore);
    }
    if reg.pose.x.hypot(reg.pose.y) > params.window_m {
        return Err(Refusal::Gate);
    }
    let Some(odo) = odometry else { return Ok(()) };
    let d = odo.distance_m.max(0.0);
    let sigma_m = drift.fraction * d + drift.yaw_rad_per_m * d * d / 2.0;
    let sigma_yaw = drift.yaw_rad_per_m * d;
    let c = reg.covariance;
    let position = (sigma_m * sigma_m + c[0][0].max(c[1][1])).sqrt();
    let yaw = (sigma_yaw * sigma_yaw + c[2][2]).sqrt();
    let off = odo.relative.inverse().compose(&reg.pose);
    let k = params.consistency_sigmas;
    if off.x.hypot(off.y) > k * position || wrap_angle(off.yaw).abs() > k * yaw {
        return Err(Refusal::Inconsistent);
    }
    Ok(())
}

/// Loops within this many frames (of the newer frame) check each other ([`supported`]).
pub(crate) const SUPPORT_FRAMES: usize = 20;
/// A loop needs this many neighbours that agree with it.
pub(crate) const SUPPORT_NEEDED: usize = 2;

/// A verified loop: the older frame, the newer one, and the newer's pose in the older's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Loop {
    pub(crate) from: usize,
    pub(crate) to: usize,
    pub(crate) measured: Pose2,
}

/// Which loops agree with at least [`SUPPORT_NEEDED`] others whose newer frame lies within
/// [`SUPPORT_FRAMES`] of theirs. Two loops a and b agree when the cycle they close with the
/// odometry (`odometry(i, j)`, within one segment) is consistent: the older frames' relative pose
/// through the loops, `Z_a . odo(a.to, b.to) . Z_b^-1`, lies within `consistency_sigmas` of the
/// odometry's own `odo(a.from, b.from)`, by the drift stated over both stretches. A true revisit
/// gives a run of loops that agree; a look-alike street matched at places that slide or jump does
/// not (KITTI 00: 40 such loops at a score of 0.71-0.83).
pub(crate) fn supported(
    loops: &[Loop],
    odometry: impl Fn(usize, usize) -> Option<OdometryBetween>,
    drift: Drift,
    params: &LoopParams,
) -> Vec<bool> {
    let agree = |a: &Loop, b: &Loop| {
        let (Some(newer), Some(older)) = (odometry(a.to, b.to), odometry(a.from, b.from)) else { return false };
        let through = a.measured.compose(&newer.relative).compose(&b.measured.inverse());
        let off = older.relative.inverse().compose(&through);
        let d = newer.distance_m.abs() + older.distance_m.abs();
        let sigma_m = drift.fraction * d + drift.yaw_rad_per_m * d * d / 2.0 + LOOP_SIGMA_M;
        let sigma_yaw = drift.yaw_rad_per_m * d + LOOP_SIGMA_YAW;
        let k = params.consistency_sigmas;
        off.x.hypot(off.y) <= k * sigma_m && wrap_angle(off.yaw).abs() <= k * sigma_yaw
    };
    loops
        .iter()
        .map(|a| {
            let near = loops.iter().filter(|b| b.to != a.to && b.to.abs_diff(a.to) <= SUPPORT_FRAMES);
            near.filter(|b| agree(a, b)).count() >= SUPPORT_NEEDED
        })
        .collect()
}

/// The standard deviations a loop's registration is taken to have in [`supported`]: m and rad.
const LOOP_SIGMA_M: f64 = 0.2;
const LOOP_SIGMA_YAW: f64 = 0.01;

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> LoopParams {
        LoopParams {
            window_frames: 3,
            top_k: 2,
            max_feature_distance: 1.0,
            accept_score: 0.7,
            window_m: 5.0,
            consistency_sigmas: 3.0,
        }
    }

    fn registration(pose: Pose2, score: f64) -> Registration {
        let covariance = [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 1e-5]];
        Registration { pose, score, runner_up: None, covariance, overlap: 1.0 }
    }

    #[test]
    fn candidates_are_older_than_the_window_and_near_in_descriptor() {
        // Frames 0 and 5 alike, everything else apart.
        let unit = |k: usize| {
            let mut v = vec![0.0f32; 16];
            v[k] = 1.0;
            Descriptor::from_values(v)
        };
        let descriptors: Vec<Descriptor> = (0..8).map(|k| unit(if k == 5 { 0 } else { k })).collect();
        let found = candidates(&descriptors, &[0], &params());
        assert_eq!(found, vec![Candidate { query: 5, reference: 0, feature_distance: 0.0 }]);
        let narrow = LoopParams { window_frames: 6, ..params() };
        assert!(candidates(&descriptors, &[0], &narrow).is_empty(), "frame 0 is within 6 frames of frame 5");
        // With a second drive from frame 3, frame 0 is an earlier drive's for frame 5: no window.
        let found = candidates(&descriptors, &[0, 3], &narrow);
        assert_eq!(found, vec![Candidate { query: 5, reference: 0, feature_distance: 0.0 }]);
        // ... but frames of its own drive stay behind the window.
        let alike_in_drive: Vec<Descriptor> = (0..8).map(|k| unit(if k == 5 { 3 } else { k })).collect();
        assert!(candidates(&alike_in_drive, &[0, 3], &narrow).is_empty(), "frame 3 is within 6 frames of 5");
    }

    #[test]
    fn proximity_pairs_each_frame_with_its_nearest_eligible_one() {
        // Frames 0..4 along y = 0; frames 4..8 back along y = 8 (a parallel lane), x = 7 - k.
        let poses: Vec<Pose2> = (0..8)
            .map(|k| {
                if k < 4 {
                    Pose2::new(k as f64, 0.0, 0.0)
                } else {
                    Pose2::new((7 - k) as f64, 8.0, std::f64::consts::PI)
                }
            })
            .collect();
        let params = LoopParams { window_frames: 4, window_m: 10.0, ..params() };
        let linked = std::collections::HashSet::from([(7, 0)]);
        let pairs = proximity_pairs(&poses, &[0], &linked, 1, (2.0, 0.1), &params);
        let found: Vec<(usize, usize)> = pairs.iter().map(|p| (p.0, p.1)).collect();
        // Frame j takes the nearest of frames 0..=j-4: 4 -> 0 (8.5 m), 5 -> 1, 6 -> 1 (8 m); 7 is
        // linked to 0 already, so it takes 1 (8.06 m).
        assert_eq!(found, [(4, 0), (5, 1), (6, 1), (7, 1)]);
        let (_, _, window) = pairs[0];
        assert_eq!(window, SearchWindow::around(poses[0].inverse().compose(&poses[4]), 2.0, 0.1));
        // Nothing within 5 m across the lanes; a second drive from frame 4 has no window.
        let near = LoopParams { window_m: 5.0, ..params };
        assert!(proximity_pairs(&poses, &[0], &linked, 1, (2.0, 0.1), &near).is_empty());
        let drives = proximity_pairs(&poses, &[0, 4], &std::collections::HashSet::new(), 2, (2.0, 0.1), &params);
        assert_eq!(drives.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(), [(4, 3), (6, 1)]);
    }

    #[test]
    fn loops_that_do_not_agree_with_their_neighbours_lack_support() {
        // A straight road driven twice at 1 m a frame, frames 100.. over frames 0..: the truth is
        // frame 100 + k at frame k. Loops 0..5 right; loops 10..15 match a look-alike that jumps.
        let drift = Drift { fraction: 0.03, yaw_rad_per_m: 0.05f64.to_radians() };
        let pose = |k: usize| Pose2::new(if k >= 100 { (k - 100) as f64 } else { k as f64 }, 0.0, 0.0);
        let odometry = |i: usize, j: usize| {
            Some(OdometryBetween { relative: pose(i).inverse().compose(&pose(j)), distance_m: j as f64 - i as f64 })
        };
        let mut loops: Vec<Loop> =
            (0..5).map(|k| Loop { from: k, to: 100 + k, measured: Pose2::new(0.1, -0.05, 0.0) }).collect();
        let jumps = [40, 47, 38, 52, 44];
        loops.extend((10..15).map(|k| Loop { from: jumps[k - 10], to: 100 + k, measured: Pose2::new(1.0, 0.5, 0.0) }));
        let p = params();
        let support = supported(&loops, odometry, drift, &p);
        assert_eq!(support, [true, true, true, true, true, false, false, false, false, false]);
    }

    #[test]
    fn a_loop_against_the_odometry_is_refused() {
        let drift = Drift { fraction: 0.03, yaw_rad_per_m: 0.05f64.to_radians() };
        let odometry = Some(OdometryBetween { relative: Pose2::new(1.0, 0.5, 0.1), distance_m: 30.0 });
        let p = params();
        let right = registration(Pose2::new(1.2, 0.3, 0.11), 0.9);
        assert_eq!(verify(Some(&right), odometry, drift, &p), Ok(()));
        // 30 m of path: the odometry vouches for 1.3 m and 1.5 degrees (1 sigma); this is 4.7 m off.
        let wrong = registration(Pose2::new(-3.0, 3.0, 0.1), 0.9);
        assert_eq!(verify(Some(&wrong), odometry, drift, &p), Err(Refusal::Inconsistent));
        let turned = registration(Pose2::new(1.0, 0.5, 0.1 + 0.5), 0.9);
        assert_eq!(verify(Some(&turned), odometry, drift, &p), Err(Refusal::Inconsistent));
        assert_eq!(verify(Some(&wrong), None, drift, &p), Ok(()), "another segment: the odometry cannot tell");
        assert_eq!(verify(Some(&registration(right.pose, 0.5)), odometry, drift, &p), Err(Refusal::LowScore));
        assert_eq!(verify(Some(&registration(Pose2::new(4.0, 4.0, 0.0), 0.9)), None, drift, &p), Err(Refusal::Gate));
        assert_eq!(verify(None, odometry, drift, &p), Err(Refusal::Unregistered));
    }
}
