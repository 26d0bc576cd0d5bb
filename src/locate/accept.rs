//! Which of a query's registrations, if any, gives its pose: the best score among those the map
//! holds, when it reaches the acceptance score and leads every competing hypothesis by the margin
//! (docs/register.md, "Acceptance").

use crate::register::{wrap_angle, Pose2, Registration};

/// Two map poses further apart than this (m) or [`AGREE_YAW_RAD`] are competing hypotheses: the
/// success criterion's bounds.
pub(crate) const AGREE_M: f64 = 2.0;
/// See [`AGREE_M`] (5 degrees).
pub(crate) const AGREE_YAW_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// One of a query's top-k entries, registered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Candidate {
    /// The entry.
    pub(crate) entry: usize,
    /// The scan registered to the entry's image.
    pub(crate) registration: Registration,
    /// The scan's map pose through this entry.
    pub(crate) pose: Pose2,
    /// Whether the map holds that pose: some entry lies within the map's reference radius of it.
    pub(crate) held: bool,
}

/// The acceptance rule (`map.accept_registration_score`, `map.accept_registration_margin`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AcceptRule {
    /// Lowest score accepted.
    pub(crate) score: f64,
    /// Least lead of the best score over its competitors: the registration's own runner-up basin
    /// and every other candidate that puts the scan elsewhere (held by the map or not).
    pub(crate) margin: f64,
}

impl AcceptRule {
    /// The candidate that gives the pose, if any: the highest-scoring one the map holds, accepted
    /// when its score reaches `score` and leads every competitor by `margin`.
    pub(crate) fn accepted<'a>(&self, candidates: &'a [Candidate]) -> Option<&'a Candidate> {
        let best = best_held(candidates)?;
        let lead = best.registration.score - competitor(best, candidates);
        (best.registration.score >= self.score && lead >= self.margin).then_some(best)
    }
}

/// The highest-scoring candidate the map holds (of equal scores, the first).
pub(crate) fn best_held(candidates: &[Candidate]) -> Option<&Candidate> {
    candidates.iter().filter(|c| c.held).fold(None, |best: Option<&Candidate>, c| match best {
        Some(b) if b.registration.score >= c.registration.score => Some(b),
        _ => Some(c),
    })
}

/// The best score of a hypothesis competing with `best`: its own runner-up basin, or another
/// candidate whose map pose lies further than [`AGREE_M`] or [`AGREE_YAW_RAD`] from its pose
/// (-1, the lowest score, when there is none).
fn competitor(best: &Candidate, candidates: &[Candidate]) -> f64 {
    let elsewhere = |c: &&Candidate| {
        let (a, b) = (&c.pose, &best.pose);
        (a.x - b.x).hypot(a.y - b.y) > AGREE_M || wrap_angle(a.yaw - b.yaw).abs() > AGREE_YAW_RAD
    };
    let others = candidates.iter().filter(|c| !std::ptr::eq(*c, best)).filter(elsewhere);
    others.map(|c| c.registration.score).fold(best.registration.runner_up.unwrap_or(-1.0), f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(entry: usize, score: f64, runner_up: Option<f64>, pose: Pose2, held: bool) -> Candidate {
        let registration =
            Registration { pose: Pose2::default(), score, runner_up, covariance: [[0.0; 3]; 3], overlap: 1.0 };
        Candidate { entry, registration, pose, held }
    }

    const RULE: AcceptRule = AcceptRule { score: 0.70, margin: 0.05 };

    /// Registrations to several entries that agree on the pose do not compete (KITTI 00 query
    /// 3274: three entries, 0.859-0.866, 0.2 m apart).
    #[test]
    fn agreeing_registrations_do_not_compete() {
        let at = Pose2::new(10.0, 5.0, 0.3);
        let near = Pose2::new(10.1, 5.1, 0.31);
        let candidates = [candidate(7, 0.866, Some(0.13), at, true), candidate(8, 0.861, Some(0.12), near, true)];
        assert_eq!(RULE.accepted(&candidates).map(|c| c.entry), Some(7));
    }

    /// Two entries that put the scan 12 m apart along a street at nearly the same score (KITTI 00
    /// every 12th frame, query 3615: 0.830 and 0.813, the accepted one 4.9 m off): the old rule
    /// accepted the first; the lead of 0.017 is refused. The same lead over the registration's own
    /// second basin is refused too, and a clear lead is accepted.
    #[test]
    fn refuses_a_best_score_that_a_competitor_matches() {
        let a = Pose2::new(0.0, 0.0, 0.0);
        let b = Pose2::new(12.0, 0.0, 0.0);
        let rivals = [candidate(56, 0.830, Some(0.30), a, true), candidate(54, 0.813, Some(0.27), b, true)];
        assert!(RULE.accepted(&rivals).is_none());
        assert!(RULE.accepted(&[candidate(56, 0.830, Some(0.803), a, true)]).is_none());
        let clear = [candidate(56, 0.830, Some(0.30), a, true), candidate(54, 0.70, None, b, false)];
        assert_eq!(RULE.accepted(&clear).map(|c| c.entry), Some(56));
    }

    /// A candidate the map does not hold is never the pose, but it competes; below the score
    /// nothing is accepted.
    #[test]
    fn an_unheld_candidate_competes_but_is_not_taken() {
        let a = Pose2::new(0.0, 0.0, 0.0);
        let far = Pose2::new(0.0, 30.0, 0.0);
        assert!(RULE.accepted(&[candidate(1, 0.9, None, a, false)]).is_none());
        assert!(RULE.accepted(&[candidate(1, 0.80, None, a, true), candidate(2, 0.78, None, far, false)]).is_none());
        assert!(RULE.accepted(&[candidate(1, 0.69, None, a, true)]).is_none());
        let turned = Pose2::new(0.0, 0.0, 0.2);
        assert!(RULE.accepted(&[candidate(1, 0.80, None, a, true), candidate(2, 0.79, None, turned, true)]).is_none());
    }
}
