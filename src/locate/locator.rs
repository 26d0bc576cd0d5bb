//! The locate stage in full: retrieval, the paper's estimator, and verification by registration of
//! the top-k entries' BEV images with the scan's (re-ranking by registration score). A registration
//! the acceptance rule takes (src/locate/accept.rs) gives a pose (position and heading); otherwise
//! the estimator's position is the fix, without heading, with the best score recorded in it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::accept::{best_held, AcceptRule, Candidate};
use super::estimate::{locate, retrieve, EstimateParams, NoFix, Scratch};
use super::helper::Helper;
use crate::bev::{BevImage, BevParams};
use crate::fix::{Fix, FixQuality, Match};
use crate::map::Map;
use crate::register::{Geometry, Pose2, Prepared, RegisterConfig, Registrar, Registration, SearchWindow};

/// Registration settings of the locate stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PoseParams {
    /// Entries (best by descriptor distance) registered per scan; 0 turns registration off.
    pub(crate) top_k: usize,
    /// Which registration, if any, gives the pose.
    pub(crate) accept: AcceptRule,
    /// Threads registering a query's entries: 1 or 2 (`map.register_threads`).
    pub(crate) threads: usize,
    /// With registration on, the estimator's position (no heading) stands in for a failed
    /// registration only when the top-1 feature distance is at most this.
    pub(crate) unregistered_feature_distance: f64,
    /// Half side of the translation window searched around each entry, and the radius around the
    /// map's entries within which a registered pose is held by the map (m): its reference radius.
    pub(crate) window_m: f64,
}

/// Time spent per part of one [`Locator::locate`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct LocateTimes {
    /// Distances to every entry and the top-1.
    pub(crate) retrieve: Duration,
    /// References and trilateration.
    pub(crate) estimate: Duration,
    /// Registration of the top-k entries.
    pub(crate) register: Duration,
}

/// What [`Locator::locate_all`] found.
#[derive(Debug, Clone)]
pub(crate) struct Located {
    /// The fix: registered when the best registration is accepted, else the estimator's.
    pub(crate) fix: Result<Fix, NoFix>,
    /// The paper estimator's fix.
    pub(crate) estimated: Result<Fix, NoFix>,
    /// The best registration of the top-k entries and its entry, accepted or not.
    pub(crate) registration: Option<(usize, Registration)>,
}

/// Retrieval, estimation and registration against one map, with every buffer made at start.
pub(crate) struct Locator {
    map: Arc<Map>,
    params: EstimateParams,
    pose: PoseParams,
    scratch: Scratch,
    /// None when registration is off.
    registering: Option<Registering>,
    candidates: Vec<(f32, usize)>,
    /// The last query's registrations, in descriptor order.
    registered: Vec<Candidate>,
}

/// The engine, its buffers, and the helper thread that takes every other entry.
struct Registering {
    registrar: Registrar,
    query: Prepared,
    entry: EntryBuffers,
    /// None with one thread.
    helper: Option<Helper>,
    /// This thread's and the helper's registrations, in their entries' order.
    own: Vec<Option<Registration>>,
    theirs: Vec<Option<Registration>>,
}

/// What registering one entry needs besides the engine and the prepared query.
pub(crate) struct EntryBuffers {
    reference: Prepared,
    image: BevImage,
    /// The entry's image stream read from the map file.
    stream: Vec<u8>,
}

impl EntryBuffers {
    /// Buffers for the entries of `map` and the engine `registrar`.
    pub(crate) fn new(map: &Map, registrar: &Registrar) -> Self {
        let side = map.images().side();
        EntryBuffers {
            reference: registrar.prepared(),
            image: BevImage::zeros(side, side),
            stream: Vec::with_capacity(map.images().max_stream_len()),
        }
    }
}

/// Entry `entry` of `map` registered against the prepared `query` within `window`; None when the
/// entry has no heading or its image does not decode, prepare or register.
pub(crate) fn register_entry(
    map: &Map,
    registrar: &mut Registrar,
    query: &Prepared,
    b: &mut EntryBuffers,
    entry: usize,
    window: &SearchWindow,
) -> Option<Registration> {
    map.entries()[entry].yaw?;
    map.images().decode_into(entry, &mut b.stream, &mut b.image).ok()?;
    registrar.prepare(&b.image, &mut b.reference).ok()?;
    registrar.register(query, &b.reference, window).ok()
}

/// Why the locator cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("registration: {0}")]
pub struct LocatorError(String);

impl Locator {
    /// A locator for `map` whose images were made with `projection`.
    pub(crate) fn new(
        map: Arc<Map>,
        projection: &BevParams,
        params: EstimateParams,
        pose: PoseParams,
    ) -> Result<Self, LocatorError> {
        let AcceptRule { score, margin } = pose.accept;
        let usable = score.is_finite() && margin.is_finite() && pose.window_m.is_finite() && pose.window_m > 0.0;
        if !usable || !(1..=2).contains(&pose.threads) {
            return Err(LocatorError(format!("unusable settings {pose:?}")));
        }
        crate::map::int8_distance::start_threads_for(map.descriptors().values());
        let side = map.images().side();
        let geometry = Geometry::from_bev_params(projection);
        if geometry.rows != side || geometry.cols != side {
            return Err(LocatorError(format!(
                "the map's images are {side}x{side}, the projection's {}x{}",
                geometry.rows, geometry.cols
            )));
        }
        let registering = if pose.top_k > 0 {
            let config = RegisterConfig { max_translation_m: pose.window_m, ..RegisterConfig::default() };
            let engine = || Registrar::new(geometry, config).map_err(|e| LocatorError(e.to_string()));
            let registrar = engine()?;
            let helper = if pose.threads > 1 && pose.top_k > 1 {
                let capacity = pose.top_k / 2;
                Some(Helper::start(map.clone(), engine()?, capacity).map_err(|e| LocatorError(e.to_string()))?)
            } else {
                None
            };
            Some(Registering {
                query: registrar.prepared(),
                entry: EntryBuffers::new(&map, &registrar),
                registrar,
                helper,
                own: Vec::with_capacity(pose.top_k),
                theirs: Vec::with_capacity(pose.top_k),
            })
        } else {
            None
        };
        Ok(Locator {
            scratch: Scratch::for_map(&map),
            map,
            params,
            pose,
            registering,
            candidates: Vec::with_capacity(pose.top_k),
            registered: Vec::with_capacity(pose.top_k),
        })
    }

    /// The map.
    pub(crate) fn map(&self) -> &Map {
        &self.map
    }

    /// The fix of a scan from its BEV image and descriptor; the parts are timed into `times`.
    pub fn locate(&mut self, image: &BevImage, descriptor: &[f32], times: &mut LocateTimes) -> Result<Fix, NoFix> {
        self.locate_all(image, descriptor, times).fix
    }

    /// Squared feature distances of the last query to every entry.
    pub(crate) fn distances(&self) -> &[f32] {
        self.scratch.distances()
    }

    /// The last query's registrations of its top-k entries, in descriptor order (empty when it was
    /// not registered).
    pub(crate) fn registrations(&self) -> &[Candidate] {
        &self.registered
    }

    /// As [`Locator::locate`], with the estimator's fix and the best registration beside the fix
    /// (for evaluation).
    pub(crate) fn locate_all(&mut self, image: &BevImage, descriptor: &[f32], times: &mut LocateTimes) -> Located {
        *times = LocateTimes::default();
        self.registered.clear();
        let t = Instant::now();
        let retrieved = retrieve(&self.map, descriptor, &mut self.scratch);
        times.retrieve = t.elapsed();
        let (top, top_d) = match retrieved {
            Ok(t) => t,
            Err(e) => return Located { fix: Err(e.clone()), estimated: Err(e), registration: None },
        };
        let t = Instant::now();
        let estimated = locate(&self.map, top, top_d, &self.params, &mut self.scratch);
        times.estimate = t.elapsed();
        // With registration on, the registration rule alone decides on a pose, whatever the
        // feature distance (docs/register.md, "The locate stage's acceptance rule"); the
        // estimator keeps its gates.
        if self.registering.is_none() && estimated.as_ref().is_err_and(|e| matches!(e, NoFix::NotRecognised(_))) {
            return Located { fix: estimated.clone(), estimated, registration: None };
        }
        let t = Instant::now();
        self.register_top_k(image);
        times.register = t.elapsed();
        let registration = best_held(&self.registered).map(|c| (c.entry, c.registration));
        let fix = match self.pose.accept.accepted(&self.registered) {
            Some(c) => Ok(self.registered_fix(c.entry, &c.registration)),
            None if estimated.as_ref().is_err_and(|e| matches!(e, NoFix::NotRecognised(_))) => estimated.clone(),
            None if self.registering.is_some() && top_d > self.pose.unregistered_feature_distance => {
                Err(NoFix::Unregistered(top_d))
            }
            None => match registration {
                Some((_, reg)) => estimated.clone().map(|mut fix| {
                    if let Some(m) = fix.matched.as_mut() {
                        m.registration_score = Some(reg.score);
                    }
                    fix
                }),
                None => estimated.clone(),
            },
        };
        Located { fix, estimated, registration }
    }

    /// The `top_k` entries nearest in descriptor distance registered against `image`, into
    /// `registered` (nothing when registration is off): with the helper, it takes the 2nd, 4th, ...
    /// entries while this thread registers the others.
    fn register_top_k(&mut self, image: &BevImage) {
        let Some(r) = self.registering.as_mut() else { return };
        smallest(self.scratch.distances(), self.pose.top_k, &mut self.candidates);
        let window = SearchWindow::wide(self.pose.window_m);
        if let Some(helper) = &r.helper {
            helper.begin(image, self.candidates.iter().skip(1).step_by(2).map(|c| c.1), window);
        }
        let step = if r.helper.is_some() { 2 } else { 1 };
        let prepared = r.registrar.prepare(image, &mut r.query).is_ok();
        r.own.clear();
        for &(_, entry) in self.candidates.iter().step_by(step) {
            let registered =
                prepared.then(|| register_entry(&self.map, &mut r.registrar, &r.query, &mut r.entry, entry, &window));
            r.own.push(registered.flatten());
        }
        r.theirs.clear();
        if let Some(helper) = &r.helper {
            helper.finish(&mut r.theirs);
        }
        for (i, &(_, entry)) in self.candidates.iter().enumerate() {
            let mine = step == 1 || i % 2 == 0;
            let result = if mine { r.own.get(i / step) } else { r.theirs.get(i / 2) };
            let Some(&Some(registration)) = result else { continue };
            let e = &self.map.entries()[entry];
            let pose = Pose2::new(e.x, e.y, e.yaw.unwrap_or(0.0)).compose(&registration.pose);
            // The map covers its reference radius around each entry: a pose further from every
            // entry is at a place the map does not hold.
            let held = self.map.nearest([pose.x, pose.y]).1 <= self.pose.window_m;
            self.registered.push(Candidate { entry, registration, pose, held });
        }
    }

    /// The map pose of a scan registered to `entry`: the entry's pose composed with the transform,
    /// the covariance rotated into the map frame.
    fn registered_fix(&self, entry: usize, reg: &Registration) -> Fix {
        let e = &self.map.entries()[entry];
        let entry_pose = Pose2::new(e.x, e.y, e.yaw.unwrap_or(0.0));
        let pose = entry_pose.compose(&reg.pose);
        let (s, c) = entry_pose.yaw.sin_cos();
        let r = [[c, -s], [s, c]];
        let cv = reg.covariance;
        let mut covariance = [[0.0; 2]; 2];
        for (a, row) in covariance.iter_mut().enumerate() {
            for (b, value) in row.iter_mut().enumerate() {
                *value = (0..2).map(|k| (0..2).map(|l| r[a][k] * cv[k][l] * r[b][l]).sum::<f64>()).sum();
            }
        }
        Fix {
            position: [pose.x, pose.y],
            covariance,
            yaw_rad: Some(pose.yaw),
            yaw_variance: Some(cv[2][2]),
            quality: FixQuality::Registered,
            matched: Some(Match {
                registration_score: Some(reg.score),
                top_entry: entry,
                top_feature_distance: f64::from(self.scratch.distances()[entry]).max(0.0).sqrt(),
                references: 0,
                clamped: 0,
            }),
            track: None,
        }
    }
}

/// The `k` smallest values of `distances` with their indices, ascending, into `out` (no
/// allocation when `out` has room for `k`).
fn smallest(distances: &[f32], k: usize, out: &mut Vec<(f32, usize)>) {
    out.clear();
    if k == 0 {
        return;
    }
    for (i, &d) in distances.iter().enumerate() {
        if out.len() == k && out.last().is_some_and(|&(worst, _)| d.total_cmp(&worst).is_ge()) {
            continue;
        }
        let at = out.partition_point(|&(v, _)| v.total_cmp(&d).is_le());
        if out.len() == k {
            out.pop();
        }
        out.insert(at, (d, i));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::synthetic::{make, queries, Spec};

    /// The helper thread takes every other entry; the registrations, their order and the fixes are
    /// those of one thread.
    #[test]
    fn two_threads_register_as_one() {
        let body = make(&Spec { entries: 300, dims: Some(32), like: None }).unwrap();
        let map = Arc::new(Map::from_body(body, 0, "synthetic").unwrap());
        let projection = map.header().projection.clone().unwrap();
        let locator = |threads| {
            let accept = AcceptRule { score: 0.7, margin: 0.05 };
            let pose = PoseParams { top_k: 5, accept, threads, unregistered_feature_distance: 0.8, window_m: 5.0 };
            Locator::new(map.clone(), &projection, EstimateParams::for_map(&map), pose).unwrap()
        };
        let (mut one, mut two) = (locator(1), locator(2));
        assert!(one.registering.as_ref().unwrap().helper.is_none());
        assert!(two.registering.as_ref().unwrap().helper.is_some());
        let mut times = LocateTimes::default();
        let mut registered = 0;
        for q in queries(&map, 0, 6).unwrap() {
            let a = one.locate_all(&q.image, q.descriptor.values(), &mut times);
            let b = two.locate_all(&q.image, q.descriptor.values(), &mut times);
            assert_eq!(one.registrations(), two.registrations());
            assert_eq!(a.fix, b.fix);
            registered += one.registrations().len();
        }
        assert!(registered >= 12, "only {registered} registrations of 30");
    }

    #[test]
    fn smallest_keeps_the_k_best_in_order() {
        let d = [5.0, 1.0, 4.0, 1.0, 0.5, 9.0, 2.0];
        let mut out = Vec::with_capacity(3);
        smallest(&d, 3, &mut out);
        assert_eq!(out, vec![(0.5, 4), (1.0, 1), (1.0, 3)]);
        smallest(&d, 0, &mut out);
        assert!(out.is_empty());
        smallest(&d[..2], 5, &mut out);
        assert_eq!(out, vec![(1.0, 1), (5.0, 0)]);
    }
}
