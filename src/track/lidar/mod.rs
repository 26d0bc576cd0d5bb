//! Point odometry: each scan's own points registered against a local map of the scans before it,
//! on KISS-ICP's recipe (Vizzo et al., RA-L 2023): every point deskewed with its own firing time
//! and the last motion, the scan voxel-downsampled twice (the finer set feeds the map, the coarser
//! one is registered), point-to-point ICP from a constant-velocity guess with an adaptive
//! correspondence distance (3 sigma) and a Geman-McClure kernel (of scale sigma), and a voxel-hash local map within the
//! sensor's range. The pose is full 3D (hills, a tilted mounting); the track's planar pose is its
//! projection onto a level frame: the ground plane of the segment's first scan, so the mounting's
//! tilt does not become a drift. It does not depend on the descriptor's projection at all.
//!
//! It gives the same [`Odom`] as the image odometry, with the same segment contract: a scan that
//! cannot be registered, or a gap in time, starts a new segment.

mod helper;
pub(crate) mod icp;
mod threshold;
pub(crate) mod voxel;

use std::sync::{Arc, RwLock};

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::odometry::{Odom, TrackLost};
use crate::register::{Pose2, Sweep};
use crate::scan::ground::{GroundEstimator, GroundPlane};
use crate::scan::Point;
use helper::{read, Helper};
use icp::{align, IcpFailure, IcpSettings, MIN_CORRESPONDENCES};
use threshold::AdaptiveThreshold;
use voxel::{Downsampler, VoxelMap};

/// Point odometry settings (owned by `config::TrackConfig`, which validates them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointParams {
    /// Side of the local map's voxels (m); the scan is downsampled at half of it for the map and
    /// at 1.5 times it for the registration.
    pub(crate) voxel_m: f64,
    /// Returns farther than this are not used, and the map keeps voxels within it (m).
    pub(crate) max_range_m: f64,
    /// Returns closer than this are not used (the vehicle itself, m).
    pub(crate) min_range_m: f64,
    /// Voxels the local map holds at most (its memory is fixed at start).
    pub(crate) map_voxels: usize,
    /// Correspondence scale before any motion has been seen (m).
    pub(crate) initial_threshold_m: f64,
    /// Motions off the prediction by less than this (m) do not feed the adaptive threshold.
    pub(crate) min_motion_m: f64,
    /// Gauss-Newton iterations of a scan's first registration at most. One that has not converged
    /// by then, or fits badly, is continued (and refined once from a heading searched again) for
    /// a bounded number more, so a scan's cost stays bounded.
    pub(crate) max_iterations: usize,
    /// A registration in which fewer of the scan's points than this share found a partner in the
    /// map is taken as failed (the track breaks) rather than believed: converged into the wrong
    /// place, as in a turn faster than the prediction can follow.
    pub(crate) min_inlier_fraction: f64,
    /// Threads a registration runs on, 1 or 2 (a second searches half of the partners).
    pub(crate) threads: usize,
}

impl Default for PointParams {
    /// KISS-ICP's outdoor settings (voxel = max range / 100, 2 m initial threshold, 0.1 m motion
    /// floor), with an iteration cap that bounds the cost of a scan.
    fn default() -> Self {
        PointParams {
            voxel_m: 1.0,
            max_range_m: 100.0,
            min_range_m: 1.0,
            map_voxels: 60_000,
            initial_threshold_m: 2.0,
            min_motion_m: 0.1,
            max_iterations: 60,
            min_inlier_fraction: 0.6,
            threads: 2,
        }
    }
}

impl PointParams {
    /// Whether the numbers can be used.
    pub(crate) fn is_usable(&self) -> bool {
        let p = self;
        [p.voxel_m, p.max_range_m, p.min_range_m, p.initial_threshold_m, p.min_motion_m].iter().all(|v| v.is_finite())
            && p.voxel_m > 0.0
            && p.min_range_m >= 0.0
            && p.max_range_m > p.min_range_m
            && p.initial_threshold_m > 0.0
            && p.min_motion_m >= 0.0
            && p.map_voxels > 0
            && p.max_iterations > 0
            && (0.0..=1.0).contains(&p.min_inlier_fraction)
            && (1..=2).contains(&p.threads)
    }
}

/// What the point odometry can report about itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PointStats {
    /// The ground plane of the current segment's first scan (`None`: none found; levelled as
    /// mounted).
    pub(crate) ground: Option<GroundPlane>,
    /// Voxels in the local map.
    pub(crate) map_voxels: usize,
    /// Points the local map refused because it was full (a map too small for the scene).
    pub(crate) map_refused: u64,
    /// The last scan's registration work, in iterations over its whole registered set.
    pub(crate) iterations: f64,
}

/// A registration with a smaller share of points with a partner is tried again from other
/// headings (a step of a steady drive has 0.97 or more; the first frames of a sharp turn 0.4-0.8).
const RETRY_BELOW: f64 = 0.9;
/// The headings searched around the prediction then: every `SEARCH_STEP_DEG` up to
/// `SEARCH_STEPS` steps either side (60 degrees: a dropped scan in a 200 degrees/s turn), each
/// scored by the sparse points with a map point within `SEARCH_DISTANCE_M` (or 3 sigma); the two
/// best are registered.
const SEARCH_STEP_DEG: f64 = 5.0;
const SEARCH_STEPS: usize = 12;
const SEARCH_DISTANCE_M: f64 = 0.5;

/// Iterations of a registration continued after deskewing again, or refined from a heading.
const REFINE_ITERATIONS: usize = 30;
/// Iterations of each heading registered again, on every `RETRY_STRIDE`th registered point.
const RETRY_ITERATIONS: usize = 12;
const RETRY_STRIDE: usize = 4;

/// Stop iterating when the update is below this (m and rad). KISS-ICP stops at 1e-4; 1e-3 drifted
/// the same or less on the simulated drives (VLP-16 / VLP-32C / HDL-32E 0.226 / 0.126 / 0.146 %
/// against 0.227 / 0.127 / 0.167 %) in 20-30 % less time a scan.
const CONVERGENCE: f64 = 1e-3;

/// The point odometry's state and scratch (all made at construction).
pub(crate) struct PointOdometry {
    params: PointParams,
    sweep: Sweep,
    max_gap_s: f64,
    /// The local map, shared with the helper thread for reading (written between registrations).
    map: Arc<RwLock<VoxelMap>>,
    /// The second thread of a registration (`threads` 2).
    helper: Option<Helper>,
    /// The scan's points with their time after mid-sweep (s), downsampled for the map.
    frame: Vec<(Point3<f32>, f32)>,
    /// The velocity the frame's points are deskewed with now.
    deskewed: (Vector3<f64>, Vector3<f64>),
    /// The coarser set that is registered.
    source_points: Vec<Point3<f32>>,
    /// Every `RETRY_STRIDE`th of them, for the headings tried again.
    sparse: Vec<Point3<f32>>,
    /// Point-to-map searches of the last scan's registration.
    work: usize,
    downsampler: Downsampler,
    ground: GroundEstimator,
    ground_plane: Option<GroundPlane>,
    threshold: AdaptiveThreshold,
    /// Pose of the last scan in the segment's first sensor frame.
    pose: Isometry3<f64>,
    /// Motion of the last step per second: linear (m/s) and angular (rad/s), last sensor frame.
    velocity: (Vector3<f64>, Vector3<f64>),
    /// The segment's level: the rotation making its first scan's ground horizontal.
    level: Rotation3<f64>,
    /// The planar pose of the segment's first scan in the level frame (its odom origin).
    origin: Pose2,
    last: Option<Last>,
    segment: u32,
}

#[derive(Debug, Clone, Copy)]
struct Last {
    time_s: f64,
    odom: Odom,
}

impl PointOdometry {
    /// Odometry for scans of at most `max_points` points, their sweep (for points without their
    /// own time) and the longest gap that continues a segment; `None` for unusable settings. If
    /// the second thread cannot start, registrations run on one.
    pub(crate) fn new(params: PointParams, sweep: Sweep, max_gap_s: f64, max_points: usize) -> Option<Self> {
        if !(params.is_usable() && sweep.is_usable() && max_gap_s.is_finite() && max_gap_s > 0.0) {
            return None;
        }
        let map = Arc::new(RwLock::new(VoxelMap::new(params.voxel_m, params.max_range_m, params.map_voxels)));
        let helper = match params.threads {
            2 => Helper::start(map.clone(), max_points / 2 + 1)
                .map_err(|e| log::warn!("point odometry on one thread: its second did not start ({e})"))
                .ok(),
            _ => None,
        };
        Some(PointOdometry {
            params,
            sweep,
            max_gap_s,
            map,
            helper,
            frame: Vec::with_capacity(max_points),
            deskewed: (Vector3::zeros(), Vector3::zeros()),
            source_points: Vec::with_capacity(max_points),
            sparse: Vec::with_capacity(max_points / RETRY_STRIDE + 1),
            work: 0,
            downsampler: Downsampler::new(max_points),
            ground: GroundEstimator::default(),
            ground_plane: None,
            threshold: AdaptiveThreshold::new(params.initial_threshold_m, params.min_motion_m, params.max_range_m),
            pose: Isometry3::identity(),
            velocity: (Vector3::zeros(), Vector3::zeros()),
            level: Rotation3::identity(),
            origin: Pose2::default(),
            last: None,
            segment: u32::MAX,
        })
    }

    /// The local map's state and the ground the segment was levelled on.
    pub(crate) fn stats(&self) -> PointStats {
        PointStats {
            ground: self.ground_plane,
            map_voxels: read(&self.map).len(),
            map_refused: read(&self.map).refused,
            iterations: self.work as f64 / self.source_points.len().max(1) as f64,
        }
    }

    /// Forget the segment: the next scan starts a new one.
    pub(crate) fn reset(&mut self) {
        self.last = None;
    }

    /// Track the scan `points` taken at `time_s` (s, increasing); `has_time`: the points carry
    /// their time in the scan, else it follows from their azimuth and the sweep.
    pub(crate) fn track(&mut self, points: &[Point], has_time: bool, time_s: f64) -> Result<Odom, TrackLost> {
        self.prepare(points, has_time);
        if self.frame.len() < MIN_CORRESPONDENCES {
            self.last = None;
            return Err(TrackLost::Points(IcpFailure::TooFewCorrespondences(self.frame.len())));
        }
        let Some(last) = self.last else {
            return Ok(self.start_segment(time_s, None));
        };
        let dt = time_s - last.time_s;
        if !(dt > 0.0 && dt <= self.max_gap_s) {
            return Ok(self.start_segment(time_s, Some(TrackLost::Gap(dt))));
        }
        let (v, w) = self.velocity;
        self.deskew(self.velocity);
        let guess = self.pose * motion(v * dt, w * dt);
        let aligned = match self.register(guess, dt) {
            Ok(a) => a,
            Err(e) => return Ok(self.start_segment(time_s, Some(TrackLost::Points(e)))),
        };
        let inliers = self.share(&aligned);
        if inliers < self.params.min_inlier_fraction {
            return Ok(self.start_segment(time_s, Some(TrackLost::LowScore(inliers))));
        }
        self.threshold.update(&(guess.inverse() * aligned.pose));
        self.velocity = self.motion_to(&aligned.pose, dt);
        self.pose = aligned.pose;
        self.update_map();

        let pose = self.planar();
        let step = last.odom.pose.inverse().compose(&pose);
        let variance = aligned.position_variance[0].max(aligned.position_variance[1]);
        let odom = Odom {
            segment: self.segment,
            pose,
            velocity: [step.x / dt, step.y / dt, step.yaw / dt],
            velocity_variance: 2.0 * variance / (dt * dt),
            distance_m: last.odom.distance_m + step.x.hypot(step.y),
            score: Some(inliers),
            lost: None,
        };
        self.last = Some(Last { time_s, odom });
        Ok(odom)
    }

    /// The scan's usable points with their time after mid-sweep, downsampled for the map.
    fn prepare(&mut self, points: &[Point], has_time: bool) {
        let (min2, max2) = (self.params.min_range_m.powi(2) as f32, self.params.max_range_m.powi(2) as f32);
        self.frame.clear();
        self.deskewed = (Vector3::zeros(), Vector3::zeros());
        self.work = 0;
        let capacity = self.frame.capacity();
        for p in points {
            let r2 = p.x * p.x + p.y * p.y + p.z * p.z;
            if !(p.is_finite() && r2 >= min2 && r2 <= max2) || self.frame.len() == capacity {
                continue;
            }
            let t = if has_time {
                p.time
            } else {
                self.sweep.time_from_middle(f64::from(p.y).atan2(f64::from(p.x))) as f32
            };
            self.frame.push((Point3::new(p.x, p.y, p.z), t));
        }
        if has_time {
            let (lo, hi) =
                self.frame.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), (_, t)| (lo.min(*t), hi.max(*t)));
            let middle = if lo.is_finite() { 0.5 * (lo + hi) } else { 0.0 };
            self.frame.iter_mut().for_each(|(_, t)| *t -= middle);
        }
        self.downsampler.downsample(&mut self.frame, 0.5 * self.params.voxel_m, |(p, _)| *p);
    }

    /// Register the deskewed scan from `guess`, `dt` after the last one, within a bounded number of
    /// iterations. A registration in which few points find a partner is continued after deskewing
    /// again with the motion it found (a turn the last motion did not foresee smears the sweep),
    /// and if that fits no better, tried again from headings around the guess on a sparser set,
    /// the best of them refined on the whole set.
    fn register(&mut self, guess: Isometry3<f64>, dt: f64) -> Result<icp::Aligned, IcpFailure> {
        let sigma = self.threshold.threshold();
        let limit = self.params.max_iterations;
        let settings = |max_iterations: usize| IcpSettings {
            max_distance_m: 3.0 * sigma,
            kernel_m: sigma,
            max_iterations,
            convergence: CONVERGENCE,
        };
        let n = self.source_points.len();
        let mut aligned = align(&self.source_points, &read(&self.map), guess, &settings(limit), self.helper.as_ref())?;
        self.work = aligned.iterations * n;
        if self.share(&aligned) >= RETRY_BELOW && aligned.iterations < limit {
            return Ok(aligned);
        }
        self.deskew(self.motion_to(&aligned.pose, dt));
        if let Ok(a) = align(
            &self.source_points,
            &read(&self.map),
            aligned.pose,
            &settings(REFINE_ITERATIONS),
            self.helper.as_ref(),
        ) {
            self.work += a.iterations * n;
            aligned = a;
        }
        if self.share(&aligned) >= RETRY_BELOW {
            return Ok(aligned);
        }
        self.sparse.clear();
        self.sparse.extend(self.source_points.iter().step_by(RETRY_STRIDE));
        let mut candidates = [(0usize, 0.0f64); 2];
        for k in 0..=2 * SEARCH_STEPS {
            let yaw = (k as f64 - SEARCH_STEPS as f64) * SEARCH_STEP_DEG;
            let turned = guess * motion(Vector3::zeros(), Vector3::z() * yaw.to_radians());
            let near = self.near(&turned, (3.0 * sigma).max(SEARCH_DISTANCE_M));
            self.work += self.sparse.len();
            if near > candidates[1].0 {
                candidates[1] = (near, yaw);
                candidates.sort_by_key(|c| std::cmp::Reverse(c.0));
            }
        }
        let mut best: Option<icp::Aligned> = None;
        for (_, yaw) in candidates {
            let turned = guess * motion(Vector3::zeros(), Vector3::z() * yaw.to_radians());
            if let Ok(a) =
                align(&self.sparse, &read(&self.map), turned, &settings(RETRY_ITERATIONS), self.helper.as_ref())
            {
                self.work += a.iterations * self.sparse.len();
                let share = a.inliers as f64 / self.sparse.len().max(1) as f64;
                if share > self.share(&aligned) && best.is_none_or(|b| a.inliers > b.inliers) {
                    best = Some(a);
                }
            }
        }
        if let Some(b) = best {
            self.deskew(self.motion_to(&b.pose, dt));
            if let Ok(a) =
                align(&self.source_points, &read(&self.map), b.pose, &settings(REFINE_ITERATIONS), self.helper.as_ref())
            {
                self.work += a.iterations * n;
                if self.share(&a) > self.share(&aligned) {
                    return Ok(a);
                }
            }
            self.deskew(self.motion_to(&aligned.pose, dt));
        }
        Ok(aligned)
    }

    /// How many of the sparse points lie within `distance_m` of a map point at `pose`.
    fn near(&self, pose: &Isometry3<f64>, distance_m: f64) -> usize {
        let map = read(&self.map);
        self.sparse.iter().filter(|p| map.nearest(&(pose * p.cast::<f64>()), distance_m).is_some()).count()
    }

    /// The share of the registered points that found a partner.
    fn share(&self, a: &icp::Aligned) -> f64 {
        a.inliers as f64 / self.source_points.len().max(1) as f64
    }

    /// The velocity (linear, angular; last sensor frame) that moves the last pose to `pose` in `dt`.
    fn motion_to(&self, pose: &Isometry3<f64>, dt: f64) -> (Vector3<f64>, Vector3<f64>) {
        let step = self.pose.inverse() * pose;
        (step.translation.vector / dt, step.rotation.scaled_axis() / dt)
    }

    /// Move every point to where it lies at mid-sweep under `velocity` (undoing the one it was
    /// deskewed with before), then make the coarser set that is registered.
    fn deskew(&mut self, velocity: (Vector3<f64>, Vector3<f64>)) {
        let ((v0, w0), (v, w)) = (self.deskewed, velocity);
        if v0 != v || w0 != w {
            for (p, t) in self.frame.iter_mut() {
                let tau = f64::from(*t);
                let raw = motion(v0 * tau, w0 * tau).inverse() * p.cast::<f64>();
                *p = (motion(v * tau, w * tau) * raw).cast();
            }
            self.deskewed = velocity;
        }
        self.source_points.clear();
        self.source_points.extend(self.frame.iter().map(|(p, _)| *p));
        self.downsampler.downsample(&mut self.source_points, 1.5 * self.params.voxel_m, |p| *p);
    }

    fn update_map(&mut self) {
        write(&self.map).update(self.frame.iter().map(|(p, _)| *p), &self.pose);
    }

    /// The last pose in the segment's planar odom frame.
    fn planar(&self) -> Pose2 {
        let leveled =
            Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_rotation_matrix(&self.level))
                * self.pose;
        let r = leveled.rotation.to_rotation_matrix();
        let t = leveled.translation.vector;
        self.origin.inverse().compose(&Pose2::new(t.x, t.y, r[(1, 0)].atan2(r[(0, 0)])))
    }

    /// The prepared scan starts the next segment: a new map, level from its ground.
    fn start_segment(&mut self, time_s: f64, lost: Option<TrackLost>) -> Odom {
        self.segment = self.segment.wrapping_add(1);
        self.pose = Isometry3::identity();
        self.velocity = (Vector3::zeros(), Vector3::zeros());
        self.threshold.reset();
        self.ground_plane = self.ground.estimate(self.frame.iter().map(|(p, _)| [p.x, p.y, p.z]));
        self.level = self.ground_plane.map_or_else(Rotation3::identity, |g| g.leveling());
        self.origin = Pose2::default();
        let origin = self.planar();
        self.origin = origin;
        write(&self.map).clear();
        self.update_map();
        let odom = Odom {
            segment: self.segment,
            pose: Pose2::default(),
            velocity: [0.0; 3],
            velocity_variance: 0.0,
            distance_m: 0.0,
            score: None,
            lost,
        };
        self.last = Some(Last { time_s, odom });
        odom
    }
}

/// The map for writing, also after a panic elsewhere.
fn write(map: &RwLock<VoxelMap>) -> std::sync::RwLockWriteGuard<'_, VoxelMap> {
    map.write().unwrap_or_else(|e| e.into_inner())
}

/// The rigid motion of a translation `t` and a rotation vector `w`.
fn motion(t: Vector3<f64>, w: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(w))
}

#[cfg(test)]
mod tests;
