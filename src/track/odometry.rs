//! Scan-to-keyframe odometry: every scan's BEV image registered against the last keyframe with the
//! registration engine's narrow window around a constant-velocity prediction.
//!
//! The *keyframe chain* (the poses of successive keyframes, where all the drift accrues) can be
//! registered differently ([`Chain`]): a new keyframe's scan, range-compensated (`range_exponent`),
//! against a local map, an image in the previous keyframe's frame that averages the keyframes before it,
//! each weighted down by `map_decay` per keyframe; a running mean of its corrections (`chain_gain`) is
//! applied to the plain keyframe steps. The scans between keyframes keep the plain registration to
//! their keyframe. With both settings 0 there is no chain.
//!
//! Poses are in the `odom` frame of a *segment*: the first scan of a segment is its origin; a scan that cannot be registered
//! (too little structure, a low score, a gap in time) ends the segment and starts the next one, whose
//! poses have no known relation to the previous segment's.
//!
//! Drift accrues only when the keyframe moves (a new keyframe when the scan is far enough from the old
//! one in distance or heading), so a robot standing still does not drift. When the keyframe does not
//! register (the scene changed: traffic, sparse structure), the previous scan is tried before the
//! segment ends, and the scan becomes the keyframe.

use std::f64::consts::PI;

use crate::bev::BevImage;
use crate::register::{
    warp, wrap_angle, Geometry, NoRegistration, Pose2, Prepared, RegisterConfig, Registrar, SearchWindow, Sweep,
};

/// Tracker settings (owned by `config::TrackConfig`, which validates them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryParams {
    /// Half side of the translation window around the prediction (m).
    pub(crate) window_m: f64,
    /// Half width of the yaw window around the prediction (rad).
    pub(crate) window_yaw_rad: f64,
    /// Lowest registration score accepted as a tracked step.
    pub(crate) accept_score: f64,
    /// A scan this far (m) from its keyframe becomes the next keyframe.
    pub(crate) keyframe_distance_m: f64,
    /// Or this far in heading (rad).
    pub(crate) keyframe_yaw_rad: f64,
    /// Scans further apart in time than this (s) do not continue a segment (the prediction is void).
    pub(crate) max_gap_s: f64,
    /// The scans' sweep: each image is deskewed with the predicted velocity (a zero period: not at all).
    pub(crate) sweep: Sweep,
    /// Blur of the images for the fine alignment (cells; the global path's is 1).
    pub(crate) fine_sigma: f64,
    /// The keyframe chain's local map keeps this weight of the older keyframes at each new one, in
    /// [0, 1).
    pub(crate) map_decay: f64,
    /// Range compensation of the chain's images (`RegisterConfig::range_exponent`).
    pub(crate) range_exponent: f64,
    /// Weight of each new keyframe's correction by the chain in the running mean applied, in (0, 1]
    /// (1: the chain's pose itself; less keeps the plain registration's lower noise).
    pub(crate) chain_gain: f64,
}

impl Default for OdometryParams {
    /// The settings measured on KITTI (docs/track.md): windows for 10 Hz scans of a car, deskewing as
    /// KITTI's HDL-64E sweeps, the keyframe chain chosen on the tuning frames.
    fn default() -> Self {
        OdometryParams {
            window_m: 1.5,
            window_yaw_rad: 10f64.to_radians(),
            accept_score: 0.6,
            keyframe_distance_m: 6.0,
            keyframe_yaw_rad: 10f64.to_radians(),
            max_gap_s: 0.5,
            sweep: crate::register::Sweep::kitti(),
            fine_sigma: 0.7,
            map_decay: 0.3,
            range_exponent: 0.75,
            chain_gain: 0.1,
        }
    }
}

/// The odometry of one scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Odom {
    /// Segment the pose belongs to (poses of different segments are unrelated).
    pub(crate) segment: u32,
    /// Pose of the scan's sensor frame in the segment's odom frame.
    pub(crate) pose: Pose2,
    /// Velocity in the sensor frame (forward, left; m/s) and yaw rate (rad/s), from the last step.
    pub(crate) velocity: [f64; 3],
    /// Variance of each velocity component ((m/s)^2): twice the step registration's position
    /// variance over the step time squared (0 for a segment's first scan, whose velocity is unknown).
    pub(crate) velocity_variance: f64,
    /// Path length of the segment up to this scan (m).
    pub(crate) distance_m: f64,
    /// Registration score of the step (None for the first scan of a segment).
    pub(crate) score: Option<f64>,
    /// For the first scan of a segment after another one: why the previous segment ended.
    pub(crate) lost: Option<TrackLost>,
}

/// Why a scan did not continue the segment (it starts the next one instead).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub(crate) enum TrackLost {
    /// The scan could not be registered to the keyframe.
    #[error("registration failed: {0}")]
    Registration(NoRegistration),
    /// It registered below the acceptance score.
    #[error("registration score {0:.3} below the acceptance score")]
    LowScore(f64),
    /// Too long since the previous scan (s).
    #[error("{0:.2} s since the previous scan")]
    Gap(f64),
    /// The image is not one the tracker can use (size).
    #[error("image unusable: {0}")]
    Image(NoRegistration),
    /// The scan's points could not be registered to the local map (or were too few).
    #[error("point registration failed: {0}")]
    Points(super::lidar::icp::IcpFailure),
}

/// Fewer occupied cells than this: too little structure to track (the engine's own floor is lower).
const MIN_OCCUPIED: usize = 50;

/// Why the tracker cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tracker: {0}")]
pub struct OdometryError(String);

/// The local map: running sums of the keyframes' cell values and occupancy and of their weights, in
/// the engine's linear layout and the current keyframe's frame.
struct LocalMap {
    value: Vec<f32>,
    occupancy: Vec<f32>,
    weight: Vec<f32>,
    /// The averages handed to the engine, and a buffer for warping.
    mean: [Vec<f32>; 2],
    tmp: Vec<f32>,
}

impl LocalMap {
    fn new(cells: usize) -> Self {
        let zeros = || vec![0.0f32; cells];
        LocalMap { value: zeros(), occupancy: zeros(), weight: zeros(), mean: [zeros(), zeros()], tmp: zeros() }
    }

    /// The map of one scan (values and occupancy, linear layout).
    fn reset(&mut self, (value, occupancy): (&[f32], &[f32])) {
        self.value.copy_from_slice(value);
        self.occupancy.copy_from_slice(occupancy);
        self.weight.fill(1.0);
    }

    /// Carry the map into the frame of a scan at `pose` (in the current map's frame), keep `decay` of
    /// it and add the scan.
    fn add(&mut self, (value, occupancy): (&[f32], &[f32]), grid: &Geometry, pose: Pose2, decay: f32) {
        for (sum, new) in [(&mut self.value, value), (&mut self.occupancy, occupancy)] {
            warp(sum, grid, pose, &mut self.tmp);
            for ((s, t), n) in sum.iter_mut().zip(&self.tmp).zip(new) {
                *s = decay * t + n;
            }
        }
        warp(&self.weight, grid, pose, &mut self.tmp);
        for (w, t) in self.weight.iter_mut().zip(&self.tmp) {
            *w = decay * t + 1.0;
        }
    }

    /// Prepare the map's average values and occupancy into `out`.
    fn prepare(&mut self, registrar: &mut Registrar, out: &mut Prepared) -> Result<(), NoRegistration> {
        let [value, occupancy] = &mut self.mean;
        for (mean, sum) in [(&mut *value, &self.value), (&mut *occupancy, &self.occupancy)] {
            for ((m, s), w) in mean.iter_mut().zip(sum).zip(&self.weight) {
                *m = s / w;
            }
        }
        registrar.prepare_values(value, occupancy, out)
    }
}

/// The keyframe chain: a new keyframe registered again, range-compensated, against the local map of
/// the keyframes before it, around the plain registration's pose.
struct Chain {
    registrar: Registrar,
    query: Prepared,
    reference: Prepared,
    map: LocalMap,
    decay: f32,
    /// Running mean of the chain's correction of the plain keyframe steps (x, y, yaw in the new
    /// keyframe's frame), weight `gain` on each new one.
    bias: [f64; 3],
    gain: f64,
}

/// The chain's registration may move a keyframe this far from the plain one (m, rad).
const CHAIN_WINDOW: (f64, f64) = (0.5, 0.035);

impl Chain {
    /// Prepare `image` as the chain's query.
    fn prepare(&mut self, image: &BevImage, sweep: &Sweep, velocity: [f64; 3]) -> Result<(), NoRegistration> {
        self.registrar.prepare_moving(image, sweep, velocity, &mut self.query)
    }

    /// The map starts again from the query (and, with `forget`, the corrections' mean from 0).
    fn reset(&mut self, forget: bool) -> Result<(), NoRegistration> {
        if forget {
            self.bias = [0.0; 3];
        }
        self.map.reset(self.registrar.last_prepared());
        self.map.prepare(&mut self.registrar, &mut self.reference)
    }

    /// The query's pose in the map's frame near `plain`, when it registers at `accept_score`.
    fn register(&mut self, plain: Pose2, accept_score: f64) -> Option<Pose2> {
        let window = SearchWindow::around(plain, CHAIN_WINDOW.0, CHAIN_WINDOW.1);
        let r = self.registrar.register(&self.query, &self.reference, &window).ok()?;
        let finite = [r.pose.x, r.pose.y, r.pose.yaw].iter().all(|v| v.is_finite());
        (finite && r.score >= accept_score).then_some(r.pose)
    }

    /// The query, at `pose` in the map's frame, becomes the map's frame and joins it.
    fn add(&mut self, pose: Pose2) -> Result<(), NoRegistration> {
        self.map.add(self.registrar.last_prepared(), self.registrar.grid(), pose, self.decay);
        self.map.prepare(&mut self.registrar, &mut self.reference)
    }
}

impl OdometryError {
    /// Settings that cannot be used.
    pub(crate) fn unusable(settings: &impl std::fmt::Debug) -> Self {
        OdometryError(format!("unusable settings {settings:?}"))
    }
}

/// The tracker's state and scratch (all made at construction).
pub(crate) struct Odometry {
    params: OdometryParams,
    registrar: Registrar,
    /// Prepared images: the keyframe ([`MAP`]), and the previous scan and the query, two of the
    /// others by index, so nothing is copied.
    images: [Prepared; 3],
    previous: usize,
    query: usize,
    /// The previous scan is the keyframe.
    previous_is_keyframe: bool,
    /// The keyframe's values and occupancy (the query's until it becomes the keyframe).
    keyframe: LocalMap,
    /// The query's values and occupancy as prepared (linear layout, deskewed), for the keyframe.
    query_cells: [Vec<f32>; 2],
    chain: Option<Chain>,
    /// Odom pose of the keyframe.
    keyframe_pose: Pose2,
    /// The first scan of the segment, kept to deskew it once the velocity is known (it is the
    /// keyframe until `skewed_keyframe` is cleared).
    first_image: BevImage,
    skewed_keyframe: bool,
    last: Option<Last>,
    segment: u32,
}

/// Index of the keyframe's prepared image.
const MAP: usize = 0;

#[derive(Debug, Clone, Copy)]
struct Last {
    time_s: f64,
    odom: Odom,
}

impl Odometry {
    /// Whether `params` are usable settings.
    pub(crate) fn check(params: &OdometryParams) -> Result<(), OdometryError> {
        let p = params;
        let usable =
            [p.window_m, p.window_yaw_rad, p.accept_score, p.keyframe_distance_m, p.keyframe_yaw_rad, p.max_gap_s]
                .iter()
                .all(|v| v.is_finite());
        if !usable
            || !p.sweep.is_usable()
            || p.window_m <= 0.0
            || p.window_yaw_rad <= 0.0
            || p.window_yaw_rad > PI
            || p.max_gap_s <= 0.0
            || !(0.0..1.0).contains(&p.map_decay)
            || !(p.chain_gain > 0.0 && p.chain_gain <= 1.0)
        {
            return Err(OdometryError::unusable(params));
        }
        Ok(())
    }

    /// A tracker for images of `geometry`.
    pub(crate) fn new(geometry: Geometry, params: OdometryParams) -> Result<Self, OdometryError> {
        Odometry::check(&params)?;
        let p = &params;
        let config =
            RegisterConfig { max_translation_m: p.window_m, fine_sigma: p.fine_sigma, ..RegisterConfig::default() };
        let registrar = Registrar::new(geometry, config).map_err(|e| OdometryError(e.to_string()))?;
        let images = [registrar.prepared(), registrar.prepared(), registrar.prepared()];
        let cells = registrar.grid().rows * registrar.grid().cols;
        let chain = if p.map_decay == 0.0 && p.range_exponent == 0.0 {
            None
        } else {
            let config = RegisterConfig { range_exponent: p.range_exponent, ..config };
            let registrar = Registrar::new(geometry, config).map_err(|e| OdometryError(e.to_string()))?;
            let (query, reference) = (registrar.prepared(), registrar.prepared());
            let (map, decay) = (LocalMap::new(cells), p.map_decay as f32);
            Some(Chain { registrar, query, reference, map, decay, bias: [0.0; 3], gain: p.chain_gain })
        };
        Ok(Odometry {
            params,
            registrar,
            images,
            previous: 1,
            query: 2,
            previous_is_keyframe: true,
            keyframe: LocalMap::new(cells),
            query_cells: [vec![0.0; cells], vec![0.0; cells]],
            chain,
            keyframe_pose: Pose2::default(),
            first_image: BevImage::zeros(geometry.rows, geometry.cols),
            skewed_keyframe: false,
            last: None,
            // The first segment is numbered 0.
            segment: u32::MAX,
        })
    }

    /// Track the scan `image` taken at `time_s` (s, any epoch, increasing): its odometry, continuing
    /// the current segment or, when it cannot ([`Odom::lost`] says why), as the origin of the next.
    /// `Err`: the image itself is unusable (too little structure); the next scan starts a new segment.
    pub(crate) fn track(&mut self, image: &BevImage, time_s: f64) -> Result<Odom, TrackLost> {
        // Deskewed with the velocity the prediction uses (none without a usable previous scan).
        let velocity = match self.last {
            Some(last) if time_s - last.time_s > 0.0 && time_s - last.time_s <= self.params.max_gap_s => {
                last.odom.velocity
            }
            _ => [0.0; 3],
        };
        let sweep = self.params.sweep;
        if let Err(e) = self.registrar.prepare_moving(image, &sweep, velocity, &mut self.images[self.query]) {
            self.last = None;
            return Err(TrackLost::Image(e));
        }
        if self.images[self.query].occupied() < MIN_OCCUPIED {
            self.last = None;
            return Err(TrackLost::Image(NoRegistration::EmptyQuery));
        }
        let (value, occupancy) = self.registrar.last_prepared();
        self.query_cells[0].copy_from_slice(value);
        self.query_cells[1].copy_from_slice(occupancy);
        let Some(last) = self.last else {
            return self.start_segment(image, time_s, velocity, None);
        };
        let dt = time_s - last.time_s;
        if !(dt > 0.0 && dt <= self.params.max_gap_s) {
            return self.start_segment(image, time_s, velocity, Some(TrackLost::Gap(dt)));
        }
        if self.skewed_keyframe && sweep.period_s > 0.0 && velocity.iter().any(|v| *v != 0.0) {
            // The segment's first scan, still the keyframe, deskewed with the first velocity known.
            let first = &mut self.images[MAP];
            let mut prepared = self.registrar.prepare_moving(&self.first_image, &sweep, velocity, first);
            if let Some(chain) = self.chain.as_mut() {
                prepared = prepared
                    .and_then(|()| chain.prepare(&self.first_image, &sweep, velocity))
                    .and_then(|()| chain.reset(false));
            }
            if let Err(e) = prepared {
                return self.start_segment(image, time_s, velocity, Some(TrackLost::Image(e)));
            }
            self.skewed_keyframe = false;
        }
        // Constant velocity: the motion of the last step repeated over dt.
        let v = last.odom.velocity;
        let predicted = last.odom.pose.compose(&Pose2::new(v[0] * dt, v[1] * dt, v[2] * dt));
        let from_keyframe = self.register(MAP, self.keyframe_pose.inverse().compose(&predicted));
        let (registration, fell_back) = match from_keyframe {
            Ok(r) if self.usable(&r) => (r, false),
            first => match (!self.previous_is_keyframe)
                .then(|| self.register(self.previous, last.odom.pose.inverse().compose(&predicted)))
            {
                Some(Ok(r)) if self.usable(&r) => (r, true),
                _ => {
                    let lost = match first {
                        Ok(r) => TrackLost::LowScore(r.score),
                        Err(e) => TrackLost::Registration(e),
                    };
                    return self.start_segment(image, time_s, velocity, Some(lost));
                }
            },
        };
        let base = if fell_back { last.odom.pose } else { self.keyframe_pose };
        let mut pose = base.compose(&registration.pose);
        let from_keyframe = self.keyframe_pose.inverse().compose(&pose);
        self.previous_is_keyframe = fell_back
            || from_keyframe.x.hypot(from_keyframe.y) >= self.params.keyframe_distance_m
            || wrap_angle(from_keyframe.yaw).abs() >= self.params.keyframe_yaw_rad;
        if let Some(chain) = self.chain.as_mut().filter(|_| self.previous_is_keyframe) {
            // A new keyframe: its pose from the chain's registration (or the plain one when that fails;
            // after a fallback the chain's map did not hold this place: it starts again).
            let chained = chain.prepare(image, &sweep, velocity).and_then(|()| {
                match (!fell_back).then(|| chain.register(from_keyframe, self.params.accept_score)).flatten() {
                    Some(p) => {
                        let d = from_keyframe.inverse().compose(&p);
                        for (b, v) in chain.bias.iter_mut().zip([d.x, d.y, d.yaw]) {
                            *b += chain.gain * (v - *b);
                        }
                        let [x, y, yaw] = chain.bias;
                        pose = pose.compose(&Pose2::new(x, y, yaw));
                        chain.add(p)
                    }
                    None => chain.reset(false),
                }
            });
            if let Err(e) = chained {
                self.last = None;
                return Err(TrackLost::Image(e));
            }
        }
        let step = last.odom.pose.inverse().compose(&pose);
        let odom = Odom {
            segment: self.segment,
            pose,
            velocity: [step.x / dt, step.y / dt, step.yaw / dt],
            velocity_variance: 2.0 * registration.covariance[0][0].max(registration.covariance[1][1]) / (dt * dt),
            distance_m: last.odom.distance_m + step.x.hypot(step.y),
            score: Some(registration.score),
            lost: None,
        };
        if self.previous_is_keyframe {
            let [value, occupancy] = &self.query_cells;
            self.keyframe.reset((value, occupancy));
            if let Err(e) = self.keyframe.prepare(&mut self.registrar, &mut self.images[MAP]) {
                self.last = None;
                return Err(TrackLost::Image(e));
            }
            self.keyframe_pose = pose;
            self.skewed_keyframe = false;
        }
        std::mem::swap(&mut self.previous, &mut self.query);
        self.last = Some(Last { time_s, odom });
        Ok(odom)
    }

    /// Register the query against image `reference` around `prior` (the query in its frame).
    fn register(&mut self, reference: usize, prior: Pose2) -> Result<crate::register::Registration, NoRegistration> {
        let window = SearchWindow::around(prior, self.params.window_m, self.params.window_yaw_rad);
        self.registrar.register(&self.images[self.query], &self.images[reference], &window)
    }

    /// A registration the track may continue with: at or above the acceptance score, and finite.
    fn usable(&self, r: &crate::register::Registration) -> bool {
        let finite =
            [r.pose.x, r.pose.y, r.pose.yaw].iter().chain(r.covariance.iter().flatten()).all(|v| v.is_finite());
        finite && r.score >= self.params.accept_score
    }

    /// Forget the segment: the next scan starts a new one (a sensor gap the caller knows of).
    pub(crate) fn reset(&mut self) {
        self.last = None;
    }

    /// `image` (prepared into the query buffer, deskewed with `velocity`) starts the next segment.
    fn start_segment(
        &mut self,
        image: &BevImage,
        time_s: f64,
        velocity: [f64; 3],
        lost: Option<TrackLost>,
    ) -> Result<Odom, TrackLost> {
        let [value, occupancy] = &self.query_cells;
        self.keyframe.reset((value, occupancy));
        let mut prepared = self.keyframe.prepare(&mut self.registrar, &mut self.images[MAP]);
        if let Some(chain) = self.chain.as_mut() {
            prepared = prepared
                .and_then(|()| chain.prepare(image, &self.params.sweep, velocity))
                .and_then(|()| chain.reset(true));
        }
        if let Err(e) = prepared {
            self.last = None;
            return Err(TrackLost::Image(e));
        }
        self.first_image.pixels_mut().copy_from_slice(image.pixels());
        self.skewed_keyframe = true;
        self.segment = self.segment.wrapping_add(1);
        self.previous_is_keyframe = true;
        std::mem::swap(&mut self.previous, &mut self.query);
        self.keyframe_pose = Pose2::default();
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
        Ok(odom)
    }
}
