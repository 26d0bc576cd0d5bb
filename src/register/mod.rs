//! Registration: the 2D rigid transform (x, y, yaw) between a query BEV image and a reference BEV image.
//!
//! **Frame convention.** Both images are in their own sensor frames (x forward, y left, z up; yaw
//! counter-clockwise about z, radians). The result [`Registration::pose`] is the pose of the query's sensor
//! frame in the reference's sensor frame: a point p seen by the query lies at `R(yaw) p + (x, y)` in the
//! reference frame, and the query's map pose is `entry_pose.compose(&pose)`. For two frames i (reference) and
//! j (query) with world poses T_i, T_j, the answer is the planar part of T_i^-1 T_j. Image axes: a point
//! (x, y) lies at row `sensor_row - x / cell`, column `sensor_col - y / cell` ([`Geometry`]; rows grow with -x,
//! columns with -y, the sensor at cell (75, 75) of the published KITTI images, whose truncated cell index makes
//! row and column 75 twice as wide: the engine splits them and registers in [`Geometry::linear`]).
//!
//! **Method** (docs/register.md has the measurements behind it). (1) Correlative search at 3.2 m cells over
//! the window's yaws (every 7.5 degrees; all 360 for a wide window) and whole-cell shifts, scored as the sum
//! of the reference's blurred occupancy under the query's occupied cells; the best yaw peaks keep their three
//! best shifts (along a street the right one can trail its neighbours). (2) Each hypothesis searched again at
//! 1.6 m and then 0.8 m cells, the yaw +- half the previous step and +-2 cells, the best kept after each
//! level. (3) The best few distinct hypotheses refined by inverse-compositional Gauss-Newton on the blurred
//! (sigma 1 cell) full-resolution intensities (sum of squared differences over the overlap; first on every
//! other cell, then on all); the one with the highest score wins. Coarse levels never return translations
//! more than half their cell outside the window; the refinement is not confined.
//!
//! **Score.** Normalised cross-correlation of the blurred query and the blurred reference resampled at the
//! pose, over the query cells whose transform lands in the reference's data area (both areas shrunk by the
//! blur's reach, 3 sigma; zeros included), in [-1, 1]; on KITTI true pairs score above 0.7 and wrong
//! registrations of look-alike places up to 0.67 ([`DEFAULT_ACCEPT_SCORE`]; slips along a street reach
//! 0.83 against a sparse map, which the locate stage's margin refuses). **Covariance** of (x, y, yaw): the inverse
//! Gauss-Newton Hessian at the optimum times the residual variance (per signal cell, times the cells a
//! blurred residual is correlated over, times [`RegisterConfig::covariance_scale`]); directions the images do
//! not constrain (a straight corridor's axis) get a large variance (capped at 1e4 m^2); a floor of (2 cm)^2
//! and (0.06 deg)^2 is added (identical images leave no residual). It describes the chosen basin only;
//! [`Registration::runner_up`] tells whether another basin scored close.
//!
//! The engine ([`Registrar`]) owns all scratch, sized at construction from the image size: preparing and
//! registering allocate nothing. It knows nothing of maps, threads or outputs.

mod coarse;
mod deskew;
mod geometry;
mod prepare;
mod refine;
mod rotate;
mod warp;

use std::f64::consts::PI;

use coarse::{best_shift, yaw_peaks, Bounds, Candidate, SHIFT_PEAKS};
pub(crate) use deskew::Sweep;
pub use geometry::Geometry;
pub use prepare::Prepared;
use prepare::{PrepScratch, FACTORS};
use refine::{refine, DataArea, RefineParams, Refined};
pub use rotate::rotate_image;
pub(crate) use warp::warp;

use crate::bev::BevImage;

/// A planar pose: position (m) and yaw (rad, counter-clockwise).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose2 {
    /// Forward (m).
    pub x: f64,
    /// Left (m).
    pub y: f64,
    /// Counter-clockwise about z (rad).
    pub yaw: f64,
}

impl Pose2 {
    /// The pose (x, y, yaw).
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Pose2 { x, y, yaw }
    }

    /// `self ∘ other`: `other` expressed in the frame `self` is the pose of.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.yaw.sin_cos();
        Pose2 {
            x: self.x + c * other.x - s * other.y,
            y: self.y + s * other.x + c * other.y,
            yaw: wrap_angle(self.yaw + other.yaw),
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.yaw.sin_cos();
        Pose2 { x: -(c * self.x + s * self.y), y: s * self.x - c * self.y, yaw: wrap_angle(-self.yaw) }
    }
}

/// An angle in (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w - 2.0 * PI
    } else {
        w
    }
}

/// Where to look: the query's pose in the reference frame lies within `translation_m` of `prior` in x and in y
/// (a square), and within `yaw_rad` of its yaw (`>= pi`: any yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchWindow {
    /// Centre of the search.
    pub(crate) prior: Pose2,
    /// Half side of the translation square (m); at most [`RegisterConfig::max_translation_m`].
    pub(crate) translation_m: f64,
    /// Half width of the yaw interval (rad).
    pub(crate) yaw_rad: f64,
}

impl SearchWindow {
    /// Any yaw, translations within `translation_m` of the reference's sensor (a map entry).
    pub fn wide(translation_m: f64) -> Self {
        SearchWindow { prior: Pose2::default(), translation_m, yaw_rad: PI }
    }

    /// Around a prior (a tracker's prediction).
    pub fn around(prior: Pose2, translation_m: f64, yaw_rad: f64) -> Self {
        SearchWindow { prior, translation_m, yaw_rad }
    }
}

/// Engine settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegisterConfig {
    /// Largest translation window the engine accepts (m); sizes the scratch.
    pub max_translation_m: f64,
    /// Blur of the full-resolution images for refinement and score (cells).
    pub fine_sigma: f64,
    /// Blur of the coarse grids (cells of each level).
    pub coarse_sigma: f64,
    /// Yaw steps over 360 degrees at the coarsest level (each finer level halves the step).
    pub yaw_steps: usize,
    /// Yaw peaks of the coarsest level followed through the finer levels.
    pub coarse_candidates: usize,
    /// Distinct hypotheses refined at full resolution.
    pub refine_candidates: usize,
    /// Gauss-Newton iterations at most, per hypothesis.
    pub max_iterations: usize,
    /// Multiplies the covariance from the residual variance and the blur's correlation area (4 pi sigma^2
    /// cells); 3 makes the median squared Mahalanobis error on KITTI 06 about that of chi-square with 3
    /// degrees of freedom (docs/register.md).
    pub covariance_scale: f64,
    /// Each cell's value is multiplied by `(range / 10 m)^range_exponent` before the blur: 1 undoes the
    /// fall of a wall's point count with range, a pattern that moves with the sensor (0: as measured).
    pub range_exponent: f64,
}

impl Default for RegisterConfig {
    fn default() -> Self {
        RegisterConfig {
            max_translation_m: 8.0,
            fine_sigma: 1.0,
            coarse_sigma: 1.0,
            yaw_steps: 48,
            coarse_candidates: 8,
            refine_candidates: 3,
            max_iterations: 8,
            covariance_scale: 3.0,
            range_exponent: 0.0,
        }
    }
}

/// The transform found, its score and covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// Pose of the query's sensor frame in the reference's sensor frame.
    pub pose: Pose2,
    /// Normalised cross-correlation of the blurred images over the overlap at `pose`, in [-1, 1].
    pub score: f64,
    /// Best score another hypothesis reached more than 1 m or 3 degrees from `pose`, if any (a hypothesis
    /// stops refining once it trails the best by 0.25, so this is a lower bound of its optimum).
    pub runner_up: Option<f64>,
    /// Covariance of (x, y, yaw): m^2, m rad, rad^2.
    pub covariance: [[f64; 3]; 3],
    /// Fraction of the query's data area that lies in the reference's data area at `pose`.
    pub(crate) overlap: f64,
}

/// Why there is no registration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NoRegistration {
    /// An image does not have the engine's size.
    #[error("image size differs from the engine's")]
    SizeMismatch,
    /// A [`Prepared`] was not filled by [`Registrar::prepare`] or comes from another engine.
    #[error("image not prepared by this engine")]
    NotPrepared,
    /// The query has too few occupied cells.
    #[error("query image (nearly) empty")]
    EmptyQuery,
    /// The reference has too few occupied cells.
    #[error("reference image (nearly) empty")]
    EmptyReference,
    /// The window is not finite, negative, or larger than the engine's maximum.
    #[error("search window unusable")]
    BadWindow,
    /// No hypothesis overlapped enough signal to be refined.
    #[error("no hypothesis with enough overlap")]
    NoOverlap,
    /// A sweep or velocity for deskewing that is not finite (or a negative period).
    #[error("sweep or velocity unusable")]
    BadMotion,
    /// Cell values to prepare that are not finite.
    #[error("cell values not finite")]
    BadValues,
}

/// Accept a registration whose score is at least this (KITTI 00 and 06: every true pair; with the locate
/// stage's margin over competing hypotheses, none of the wrong registrations; docs/register.md).
pub(crate) const DEFAULT_ACCEPT_SCORE: f64 = 0.7;

/// Fewer occupied cells than this: nothing to register.
const MIN_OCCUPIED: usize = 20;

/// Settings that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("registration config: {0}")]
pub struct ConfigError(&'static str);

/// The registration engine: owns its scratch, made once from the image size.
#[derive(Debug)]
pub struct Registrar {
    /// The images' layout.
    geometry: Geometry,
    /// The linear layout registered in (`geometry.linear()`).
    grid: Geometry,
    config: RegisterConfig,
    area: DataArea,
    prep: PrepScratch,
    search: SearchScratch,
    own: [Prepared; 2],
}

#[derive(Debug)]
struct SearchScratch {
    acc: Vec<f32>,
    yaws: Vec<Candidate>,
    seconds: Vec<Candidate>,
    peaks: Vec<usize>,
    coarse: Vec<Candidate>,
    refined: Vec<Refined>,
    max_radius: usize,
}

impl Registrar {
    /// An engine for images of `geometry`.
    pub fn new(geometry: Geometry, config: RegisterConfig) -> Result<Self, ConfigError> {
        if !geometry.is_usable() {
            return Err(ConfigError("geometry unusable"));
        }
        let c = &config;
        if !(0.0..=100.0).contains(&c.max_translation_m) {
            return Err(ConfigError("max_translation_m must be in [0, 100]"));
        }
        if !(0.0..=10.0).contains(&c.fine_sigma) || !(0.0..=10.0).contains(&c.coarse_sigma) {
            return Err(ConfigError("blur sigmas must be in [0, 10] cells"));
        }
        if !(8..=3600).contains(&c.yaw_steps) || c.coarse_candidates == 0 || c.refine_candidates == 0 {
            return Err(ConfigError("yaw_steps in 8..=3600, candidates at least 1"));
        }
        if c.max_iterations == 0 || !(c.covariance_scale.is_finite() && c.covariance_scale > 0.0) {
            return Err(ConfigError("max_iterations at least 1, covariance_scale finite and > 0"));
        }
        if !(0.0..=2.0).contains(&c.range_exponent) {
            return Err(ConfigError("range_exponent must be in [0, 2]"));
        }
        let grid = geometry.linear();
        let max_radius = (c.max_translation_m / (geometry.cell_size * FACTORS[LEVELS - 1] as f64)).ceil() as usize;
        let n = 2 * max_radius.max(FINE_RADIUS) + 1;
        let search = SearchScratch {
            acc: vec![0.0; n * n],
            yaws: Vec::with_capacity(c.yaw_steps),
            seconds: Vec::with_capacity(c.yaw_steps * (SHIFT_PEAKS - 1)),
            peaks: Vec::with_capacity(c.yaw_steps),
            coarse: Vec::with_capacity(SHIFT_PEAKS * c.coarse_candidates),
            refined: Vec::with_capacity(c.refine_candidates),
            max_radius,
        };
        let pads = [FINE_RADIUS + 1, FINE_RADIUS + 1, max_radius.max(FINE_RADIUS) + 1];
        Ok(Registrar {
            geometry,
            grid,
            config,
            area: DataArea::new(&grid, (3.0 * c.fine_sigma).ceil() * grid.cell_size),
            prep: PrepScratch::new(&grid, c.fine_sigma, c.coarse_sigma, c.range_exponent),
            search,
            own: [Prepared::new(&grid, pads), Prepared::new(&grid, pads)],
        })
    }

    /// The image layout this engine was made for.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The settings.
    pub fn config(&self) -> &RegisterConfig {
        &self.config
    }

    /// Buffers for one prepared image (allocates; make them at setup and reuse).
    pub fn prepared(&self) -> Prepared {
        Prepared { ready: false, ..self.own[0].clone() }
    }

    /// Prepare `image` (query or reference) into `out`, reusing its buffers.
    pub fn prepare(&mut self, image: &BevImage, out: &mut Prepared) -> Result<(), NoRegistration> {
        out.ready = false;
        if image.height() != self.geometry.rows || image.width() != self.geometry.cols {
            return Err(NoRegistration::SizeMismatch);
        }
        if !self.compatible(out) {
            return Err(NoRegistration::NotPrepared);
        }
        prepare::prepare(image, &self.geometry, None, &mut self.prep, out);
        Ok(())
    }

    /// [`Registrar::prepare`] for a scan taken while moving: deskewed to mid-sweep, from the sweep's timing
    /// and the sensor's velocity (forward, left m/s; yaw rate rad/s; sensor frame).
    pub(crate) fn prepare_moving(
        &mut self,
        image: &BevImage,
        sweep: &Sweep,
        velocity: [f64; 3],
        out: &mut Prepared,
    ) -> Result<(), NoRegistration> {
        out.ready = false;
        if image.height() != self.geometry.rows || image.width() != self.geometry.cols {
            return Err(NoRegistration::SizeMismatch);
        }
        if !self.compatible(out) {
            return Err(NoRegistration::NotPrepared);
        }
        let moving = sweep.period_s > 0.0 && velocity.iter().any(|v| *v != 0.0);
        if !(sweep.is_usable() && velocity.iter().all(|v| v.is_finite())) {
            return Err(NoRegistration::BadMotion);
        }
        prepare::prepare(image, &self.geometry, moving.then_some((sweep, velocity)), &mut self.prep, out);
        Ok(())
    }

    /// Prepare cell values and occupancy already in the engine's linear layout ([`Registrar::grid`]), such
    /// as a map accumulated from several prepared images ([`Registrar::last_prepared`]).
    pub(crate) fn prepare_values(
        &mut self,
        values: &[f32],
        occupancy: &[f32],
        out: &mut Prepared,
    ) -> Result<(), NoRegistration> {
        out.ready = false;
        let n = self.grid.rows * self.grid.cols;
        if values.len() != n || occupancy.len() != n {
            return Err(NoRegistration::SizeMismatch);
        }
        if !self.compatible(out) {
            return Err(NoRegistration::NotPrepared);
        }
        if !values.iter().chain(occupancy).all(|v| v.is_finite()) {
            return Err(NoRegistration::BadValues);
        }
        prepare::prepare_values(values, occupancy, &mut self.prep, out);
        Ok(())
    }

    /// The cell values (intensity / 255) and occupancy of the image prepared last, in the linear layout
    /// and deskewed, before the blur.
    pub(crate) fn last_prepared(&self) -> (&[f32], &[f32]) {
        self.prep.last()
    }

    /// The linear layout the engine registers in (the image's, with split cells split).
    pub(crate) fn grid(&self) -> &Geometry {
        &self.grid
    }

    /// Register two prepared images (prepare a query once for several references).
    pub fn register(
        &mut self,
        query: &Prepared,
        reference: &Prepared,
        window: &SearchWindow,
    ) -> Result<Registration, NoRegistration> {
        if !(query.ready && reference.ready && self.compatible(query) && self.compatible(reference)) {
            return Err(NoRegistration::NotPrepared);
        }
        search(&mut self.search, &self.grid, &self.config, &self.area, query, reference, window)
    }

    /// Prepare both images into the engine's own buffers and register them.
    pub fn register_images(
        &mut self,
        query: &BevImage,
        reference: &BevImage,
        window: &SearchWindow,
    ) -> Result<Registration, NoRegistration> {
        let [q, r] = &mut self.own;
        for (image, out) in [(query, &mut *q), (reference, &mut *r)] {
            out.ready = false;
            if image.height() != self.geometry.rows || image.width() != self.geometry.cols {
                return Err(NoRegistration::SizeMismatch);
            }
            prepare::prepare(image, &self.geometry, None, &mut self.prep, out);
        }
        search(&mut self.search, &self.grid, &self.config, &self.area, q, r, window)
    }

    fn compatible(&self, p: &Prepared) -> bool {
        let own = &self.own[0];
        p.rows == own.rows
            && p.cols == own.cols
            && p.levels.iter().zip(&own.levels).all(|(a, b)| a.pad == b.pad && a.grid.len() == b.grid.len())
    }
}

/// A hypothesis whose score trails the best refined one by more than this stops refining.
const ABANDON_MARGIN: f64 = 0.25;
/// Iterations a hypothesis after the first gets unless it overtakes the first.
const SIDE_ITERATIONS: usize = 3;
/// Coarse levels (0.8, 1.6, 3.2 m).
const LEVELS: usize = FACTORS.len();
/// Shift radius (cells) of the finer levels around each hypothesis.
const FINE_RADIUS: usize = 2;

fn search(
    s: &mut SearchScratch,
    geometry: &Geometry,
    config: &RegisterConfig,
    area: &DataArea,
    query: &Prepared,
    reference: &Prepared,
    window: &SearchWindow,
) -> Result<Registration, NoRegistration> {
    let w = window;
    let prior_ok = w.prior.x.is_finite() && w.prior.y.is_finite() && w.prior.yaw.is_finite();
    if !(prior_ok && w.translation_m.is_finite() && w.yaw_rad.is_finite()) {
        return Err(NoRegistration::BadWindow);
    }
    if w.translation_m < 0.0 || w.translation_m > config.max_translation_m + 1e-9 || w.yaw_rad < 0.0 {
        return Err(NoRegistration::BadWindow);
    }
    if query.occupied < MIN_OCCUPIED {
        return Err(NoRegistration::EmptyQuery);
    }
    if reference.occupied < MIN_OCCUPIED {
        return Err(NoRegistration::EmptyReference);
    }

    // (1) Coarsest level: every yaw of the window, every whole-cell shift.
    let coarsest = &reference.levels[LEVELS - 1];
    let step = 2.0 * PI / config.yaw_steps as f64;
    let half = (w.yaw_rad / step).ceil() as usize;
    let circular = 2 * half + 1 >= config.yaw_steps;
    let (first, count) = if circular { (0i64, config.yaw_steps) } else { (-(half as i64), 2 * half + 1) };
    let radius = ((w.translation_m / coarsest.cell).ceil() as usize).min(s.max_radius);
    let centre = [w.prior.x, w.prior.y];
    // Each level may return translations up to half its cell outside the window.
    let bounds = |cell: f64| {
        let t = w.translation_m + cell / 2.0;
        Bounds { lo: [centre[0] - t, centre[1] - t], hi: [centre[0] + t, centre[1] + t] }
    };
    let b = bounds(coarsest.cell);
    s.yaws.clear();
    s.seconds.clear();
    for k in 0..count {
        let yaw = wrap_angle(w.prior.yaw + (first + k as i64) as f64 * step);
        let shifts = best_shift(&query.levels[LEVELS - 1].points, coarsest, yaw, centre, radius, &b, &mut s.acc);
        s.yaws.push(shifts[0]);
        s.seconds.extend_from_slice(&shifts[1..]);
    }
    yaw_peaks(&s.yaws, circular, &mut s.peaks);
    if s.peaks.is_empty() {
        return Err(NoRegistration::NoOverlap);
    }
    let yaws = &s.yaws;
    s.peaks.sort_unstable_by(|&a, &b| yaws[b].score.total_cmp(&yaws[a].score).then(a.cmp(&b)));
    s.peaks.truncate(config.coarse_candidates);
    s.coarse.clear();
    for &p in &s.peaks {
        s.coarse.push(yaws[p]);
        let others = &s.seconds[p * (SHIFT_PEAKS - 1)..(p + 1) * (SHIFT_PEAKS - 1)];
        s.coarse.extend(others.iter().filter(|c| c.score.is_finite()));
    }

    // (2) Each finer level around each hypothesis: the yaw +- half the previous step, +-2 cells.
    let mut level_step = step;
    for level in (0..LEVELS - 1).rev() {
        level_step /= 2.0;
        let (q_points, grid) = (&query.levels[level].points, &reference.levels[level]);
        let b = bounds(grid.cell);
        for c in s.coarse.iter_mut() {
            let mut best = Candidate { score: f32::NEG_INFINITY, ..*c };
            for j in -1..=1 {
                let yaw = wrap_angle(c.pose.yaw + j as f64 * level_step);
                let [cand, ..] = best_shift(q_points, grid, yaw, [c.pose.x, c.pose.y], FINE_RADIUS, &b, &mut s.acc);
                if cand.score > best.score {
                    best = cand;
                }
            }
            *c = best;
        }
        s.coarse.sort_unstable_by(|a, b| b.score.total_cmp(&a.score));
        s.coarse.truncate(config.coarse_candidates);
    }

    // (3) Refine the best distinct hypotheses; keep the highest score.
    let params = RefineParams {
        max_iterations: config.max_iterations,
        correlation_cells: config.covariance_scale * 4.0 * PI * config.fine_sigma.max(0.5).powi(2),
        max_step: [0.5, 2f64.to_radians()],
        tolerance: [3e-3, 1e-4],
    };
    s.refined.clear();
    let mut tried = 0;
    for i in 0..s.coarse.len() {
        if tried == config.refine_candidates {
            break;
        }
        let c = s.coarse[i].pose;
        if s.coarse[..i].iter().any(|o| same_basin(&o.pose, &c, 1.5, 5f64.to_radians())) {
            continue;
        }
        tried += 1;
        // The first hypothesis refines fully; the others get a few iterations, stop once they trail it, and are
        // finished only if they overtake it.
        let leader = s.refined.iter().filter(|r| !r.abandoned).map(|r| r.score).reduce(f64::max);
        let (limit, abandon_below) = match leader {
            None => (config.max_iterations, f64::NEG_INFINITY),
            Some(l) => (SIDE_ITERATIONS.min(config.max_iterations), l - ABANDON_MARGIN),
        };
        let first = RefineParams { max_iterations: limit, ..params };
        let Some(mut r) = refine(query, reference, geometry, area, c, &first, abandon_below) else {
            continue;
        };
        if !r.abandoned && !r.converged && leader.is_some_and(|l| r.score > l) && config.max_iterations > limit {
            let rest = RefineParams { max_iterations: config.max_iterations - limit, ..params };
            if let Some(done) = refine(query, reference, geometry, area, r.pose, &rest, f64::NEG_INFINITY) {
                r = done;
            }
        }
        s.refined.push(r);
    }
    let best = s
        .refined
        .iter()
        .filter(|r| !r.abandoned)
        .copied()
        .reduce(|a, b| if b.score > a.score { b } else { a })
        .ok_or(NoRegistration::NoOverlap)?;
    let runner_up = s
        .refined
        .iter()
        .filter(|r| !same_basin(&r.pose, &best.pose, 1.0, 3f64.to_radians()))
        .map(|r| r.score)
        .reduce(f64::max);
    Ok(Registration {
        pose: best.pose,
        score: best.score,
        runner_up,
        covariance: best.covariance,
        overlap: best.overlap_cells as f64 / area.cells().max(1) as f64,
    })
}

fn same_basin(a: &Pose2, b: &Pose2, metres: f64, radians: f64) -> bool {
    (a.x - b.x).hypot(a.y - b.y) <= metres && wrap_angle(a.yaw - b.yaw).abs() <= radians
}

#[cfg(test)]
pub(crate) mod scene;
#[cfg(test)]
mod tests;
