//! Localisation quality over a query set against a map: recall, precision-recall over the acceptance
//! threshold, and position errors of the top-1 match, of the estimator and of the registered pose,
//! through the same [`Locator`] the live path runs; and whether each fix's stated covariance covers
//! its error.

use std::time::Duration;

use crate::bev::BevImage;
use crate::dataset::Pose;
use crate::fix::{Fix, FixQuality};
use crate::locate::{references, LocateTimes, Locator};
use crate::model::Descriptor;

/// Outcome of one query.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub(crate) struct QueryOutcome {
    /// Top-1 feature distance.
    pub(crate) top_feature_distance: f64,
    /// True when the top-1 entry lies within the positive radius of the ground truth.
    pub(crate) top1_correct: bool,
    /// True when some entry lies within the positive radius (the query is answerable).
    pub(crate) has_positive: bool,
    /// True when a positive is among the top 1% entries.
    pub(crate) in_top_1pct: bool,
    /// Distance from the top-1 entry's position to the ground truth (m).
    pub(crate) top1_error_m: f64,
    /// Distance from the estimated position to the ground truth (m); None when there was no fix.
    pub(crate) estimate_error_m: Option<f64>,
    /// True when the estimate was trilaterated (not a match-only fix).
    pub(crate) trilaterated: bool,
    /// Per reference of the top match: (true distance to the query, recovered distance), metres.
    pub(crate) reference_distances: Vec<(f64, f64)>,
    /// True when the localizer's fix is a registered pose.
    pub(crate) registered: bool,
    /// True when the localizer gives any fix (registered or estimated).
    pub(crate) fixed: bool,
    /// Distance from the localizer's fix (registered or estimated) to the ground truth (m).
    pub fix_error_m: Option<f64>,
    /// The kind of the localizer's fix.
    pub fix_quality: Option<FixQuality>,
    /// Mahalanobis distance of the ground truth from the localizer's fix under the fix's covariance.
    pub fix_sigmas: Option<f64>,
    /// Position and yaw errors of the registered pose (m, degrees).
    pub(crate) pose_error: Option<(f64, f64)>,
    /// Best registration score of the top-k entries.
    pub(crate) registration_score: Option<f64>,
    /// True when the top entry after re-ranking (the entry nearest to the registered pose when one
    /// was accepted, else the top-1) lies within the positive radius.
    pub(crate) reranked_correct: bool,
    /// Every registration of the top-k entries, in descriptor order.
    pub(crate) candidates: Vec<CandidateOutcome>,
    /// Time the registration of the top-k entries took.
    #[serde(skip)]
    pub(crate) register_time: Duration,
    /// Time of the whole locate stage: retrieval, estimation and registration.
    #[serde(skip)]
    pub(crate) locate_time: Duration,
}

/// One registered top-k entry of a query, against the truth (the features an acceptance rule is
/// fitted on: `eval --plots` writes them to candidates.csv).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub(crate) struct CandidateOutcome {
    /// The entry.
    pub(crate) entry: usize,
    /// Feature distance of the query to the entry.
    pub(crate) feature_distance: f64,
    /// Registration score.
    pub(crate) score: f64,
    /// Best score of another basin of the same registration.
    pub(crate) runner_up: Option<f64>,
    /// The map pose through this entry.
    pub(crate) pose: [f64; 3],
    /// Distance from that pose to the entry (m).
    pub(crate) entry_m: f64,
    /// Distance from that pose to the map entry nearest to it (m).
    pub(crate) nearest_entry_m: f64,
    /// Whether the map holds that pose (within its reference radius of an entry).
    pub(crate) held: bool,
    /// Position and yaw errors of the map pose through this entry (m, degrees).
    pub(crate) error_m: f64,
    /// See `error_m`.
    pub(crate) yaw_error_deg: f64,
    /// Whether the rule in force accepted this one.
    pub(crate) accepted: bool,
}

fn planar(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The smallest difference of two angles, degrees.
fn yaw_error_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d).to_degrees()
}

/// Evaluate every query (image, descriptor, ground-truth pose in the map frame) with `locator`.
pub(crate) fn evaluate_queries(
    locator: &mut Locator,
    images: &[BevImage],
    queries: &[Descriptor],
    truth: &[Pose],
    positive_m: f64,
) -> Vec<QueryOutcome> {
    let entries = locator.map().entries().len();
    let one_percent = ((entries as f64 / 100.0).round() as usize).max(1);
    let mut order: Vec<(f32, usize)> = Vec::new();
    let mut times = LocateTimes::default();
    let mut outcomes = Vec::with_capacity(queries.len());
    for ((image, q), pose) in images.iter().zip(queries).zip(truth) {
        let t = pose.position;
        let located = locator.locate_all(image, q.values(), &mut times);
        let map = locator.map();
        let pos = |i: usize| [map.entries()[i].x, map.entries()[i].y];
        let distances = locator.distances();
        let (top, top_d2) =
            distances.iter().copied().enumerate().min_by(|a, b| a.1.total_cmp(&b.1)).expect("non-empty map");
        order.clear();
        order.extend(distances.iter().copied().zip(0..));
        let k = one_percent.min(order.len());
        order.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let registered = located.fix.as_ref().ok().filter(|f| f.quality == FixQuality::Registered);
        // The re-ranked place: the entry nearest to the registered pose (the registered entry
        // may lie up to the search window's corner from it), else the top-1.
        let reranked = registered.map_or(top, |f| map.nearest(f.position).0);
        outcomes.push(QueryOutcome {
            top_feature_distance: (top_d2 as f64).max(0.0).sqrt(),
            top1_correct: planar(pos(top), t) < positive_m,
            has_positive: map.within(t, positive_m).iter().any(|&i| planar(pos(i), t) < positive_m),
            in_top_1pct: order[..k].iter().any(|&(_, i)| planar(pos(i), t) < positive_m),
            top1_error_m: planar(pos(top), t),
            estimate_error_m: located.estimated.as_ref().ok().map(|f| planar(f.position, t)),
            trilaterated: located.estimated.as_ref().is_ok_and(|f| f.quality == FixQuality::Estimated),
            reference_distances: references(map, top, distances)
                .iter()
                .map(|r| (planar(r.position, t), r.distance_m))
                .collect(),
            registered: registered.is_some(),
            fixed: located.fix.is_ok(),
            fix_error_m: located.fix.as_ref().ok().map(|f| planar(f.position, t)),
            fix_quality: located.fix.as_ref().ok().map(|f| f.quality),
            fix_sigmas: located.fix.as_ref().ok().map(|f| mahalanobis(f, t)),
            pose_error: registered.and_then(|f| Some((planar(f.position, t), yaw_error_deg(f.yaw_rad?, pose.yaw)))),
            registration_score: located.registration.map(|(_, r)| r.score),
            reranked_correct: planar(pos(reranked), t) < positive_m,
            candidates: locator
                .registrations()
                .iter()
                .map(|c| CandidateOutcome {
                    entry: c.entry,
                    feature_distance: f64::from(distances[c.entry]).max(0.0).sqrt(),
                    score: c.registration.score,
                    runner_up: c.registration.runner_up,
                    pose: [c.pose.x, c.pose.y, c.pose.yaw],
                    entry_m: c.registration.pose.x.hypot(c.registration.pose.y),
                    nearest_entry_m: map.nearest([c.pose.x, c.pose.y]).1,
                    held: c.held,
                    error_m: planar([c.pose.x, c.pose.y], t),
                    yaw_error_deg: yaw_error_deg(c.pose.yaw, pose.yaw),
                    accepted: registered.and_then(|f| f.matched).is_some_and(|m| m.top_entry == c.entry),
                })
                .collect(),
            register_time: times.register,
            locate_time: times.retrieve + times.estimate + times.register,
        });
    }
    outcomes
}

/// Mahalanobis distance of `truth` from `fix` under its covariance (infinite when the covariance is
/// not positive definite).
fn mahalanobis(fix: &Fix, truth: [f64; 2]) -> f64 {
    let [[a, b], [c, d]] = fix.covariance;
    let det = a * d - b * c;
    if !(a > 0.0 && det > 0.0) {
        return f64::INFINITY;
    }
    let (x, y) = (fix.position[0] - truth[0], fix.position[1] - truth[1]);
    ((d * x * x - (b + c) * x * y + a * y * y) / det).max(0.0).sqrt()
}

/// Fixes of one kind, and those whose error lies within 3 sigma of their stated covariance
/// (Mahalanobis distance at most 3: 98.9 % of a 2-d Gaussian).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SigmaShare {
    /// Fixes of the kind.
    pub fixes: usize,
    /// Of them, within 3 sigma.
    pub within: usize,
    /// `within / fixes` (NaN without fixes).
    pub share: f64,
}

/// [`SigmaShare`] per kind of global fix.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Within3Sigma {
    /// Registered poses.
    pub registered: SigmaShare,
    /// Trilaterated positions.
    pub estimated: SigmaShare,
    /// Top-match positions.
    pub match_only: SigmaShare,
}

/// Whether the fixes' covariances cover their errors, per kind, over every query with a fix.
pub fn within_3_sigma(outcomes: &[QueryOutcome]) -> Within3Sigma {
    let share = |kind: FixQuality| {
        let sigmas: Vec<f64> =
            outcomes.iter().filter(|o| o.fix_quality == Some(kind)).filter_map(|o| o.fix_sigmas).collect();
        let within = sigmas.iter().filter(|&&s| s <= 3.0).count();
        SigmaShare { fixes: sigmas.len(), within, share: within as f64 / sigmas.len() as f64 }
    };
    Within3Sigma {
        registered: share(FixQuality::Registered),
        estimated: share(FixQuality::Estimated),
        match_only: share(FixQuality::MatchOnly),
    }
}

/// A point of the precision-recall curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub(crate) struct PrPoint {
    /// Acceptance threshold on the top-1 feature distance.
    pub(crate) threshold: f64,
    /// Correct accepted / accepted.
    pub(crate) precision: f64,
    /// Correct accepted / answerable queries.
    pub(crate) recall: f64,
}

/// Precision-recall over every distinct acceptance threshold, and the best F1 on it.
pub(crate) fn precision_recall(outcomes: &[QueryOutcome]) -> (Vec<PrPoint>, f64) {
    let answerable = outcomes.iter().filter(|o| o.has_positive).count().max(1) as f64;
    let mut sorted: Vec<&QueryOutcome> = outcomes.iter().collect();
    sorted.sort_by(|a, b| a.top_feature_distance.total_cmp(&b.top_feature_distance));
    let (mut accepted, mut correct, mut best_f1) = (0usize, 0usize, 0f64);
    let mut curve = Vec::with_capacity(sorted.len());
    for o in sorted {
        accepted += 1;
        correct += usize::from(o.top1_correct && o.has_positive);
        let precision = correct as f64 / accepted as f64;
        let recall = correct as f64 / answerable;
        if precision + recall > 0.0 {
            best_f1 = best_f1.max(2.0 * precision * recall / (precision + recall));
        }
        curve.push(PrPoint { threshold: o.top_feature_distance, precision, recall });
    }
    (curve, best_f1)
}

/// Mean, median and 90th percentile of a list (NaN for an empty one).
pub(crate) fn error_stats(values: &[f64]) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    (v.iter().sum::<f64>() / v.len() as f64, q(0.5), q(0.9))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error is measured in the fix's own sigmas along its axes: 5 m is 2.5 sigma where the
    /// variance is 4 m^2, 4 m is 4 sigma where it is 1 m^2.
    #[test]
    fn sigmas_follow_the_covariance_and_refuse_a_degenerate_one() {
        let mut fix = Fix {
            position: [0.0, 0.0],
            covariance: [[4.0, 0.0], [0.0, 1.0]],
            yaw_rad: None,
            yaw_variance: None,
            quality: FixQuality::MatchOnly,
            matched: None,
            track: None,
        };
        assert!((mahalanobis(&fix, [5.0, 0.0]) - 2.5).abs() < 1e-12);
        assert!((mahalanobis(&fix, [0.0, 4.0]) - 4.0).abs() < 1e-12);
        fix.covariance = [[1.0, 1.0], [1.0, 1.0]];
        assert_eq!(mahalanobis(&fix, [0.0, 0.0]), f64::INFINITY);
    }
}
