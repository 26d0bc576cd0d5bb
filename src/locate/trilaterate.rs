//! Least-squares trilateration: the point whose distances to reference positions best match the
//! recovered distances, t = argmin sum_k (|t - t_k| - d_k)^2, by Gauss-Newton with step halving.
//!
//! A weak prior pulls towards the start point (weight PRIOR_WEIGHT per m^2), so references on a
//! straight line (a straight road) still give a solution: along the line it is trilaterated, across
//! it the start is kept and the covariance says how little is known there.

use nalgebra::{Matrix2, Vector2};

/// A solved position with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Solution {
    /// Estimated planar position.
    pub(crate) position: [f64; 2],
    /// Covariance of the position (m^2), from the residual variance and the normal matrix.
    pub(crate) covariance: [[f64; 2]; 2],
    /// Root mean square of the distance residuals (m).
    pub(crate) rms_m: f64,
    /// Gauss-Newton iterations used.
    pub(crate) iterations: usize,
}

/// Why trilateration gave no solution.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, thiserror::Error)]
pub enum SolveError {
    /// Fewer than three references.
    #[error("{0} references, at least 3 needed")]
    TooFewReferences(usize),
    /// The references are collinear or coincide: the position is not determined.
    #[error("the reference geometry does not determine a position")]
    Degenerate,
    /// No convergence within the iteration limit.
    #[error("trilateration did not converge")]
    NoConvergence,
}

const MAX_ITERATIONS: usize = 50;
const STEP_TOLERANCE_M: f64 = 1e-4;
/// Floor of the per-axis standard deviation reported (m).
const MIN_SIGMA_M: f64 = 0.05;
/// Weight of the pull towards the start point, relative to one distance residual.
pub(crate) const PRIOR_WEIGHT: f64 = 1e-4;

fn cost(t: &Vector2<f64>, start: &Vector2<f64>, refs: &[([f64; 2], f64)]) -> f64 {
    let data: f64 = refs.iter().map(|(p, d)| ((t - Vector2::from(*p)).norm() - d).powi(2)).sum();
    data + PRIOR_WEIGHT * (t - start).norm_squared()
}

/// Solve from `start` for references (position, recovered distance).
pub(crate) fn trilaterate(refs: &[([f64; 2], f64)], start: [f64; 2]) -> Result<Solution, SolveError> {
    if refs.len() < 3 {
        return Err(SolveError::TooFewReferences(refs.len()));
    }
    let start = Vector2::from(start);
    let mut t = start;
    let mut current = cost(&t, &start, refs);
    for iteration in 1..=MAX_ITERATIONS {
        let (jtj, jtr) = normal_equations(&t, &start, refs);
        let step = jtj.try_inverse().ok_or(SolveError::Degenerate)? * (-jtr);
        let mut scale = 1.0;
        let mut accepted = false;
        while scale > 1e-4 {
            let candidate = t + step * scale;
            let c = cost(&candidate, &start, refs);
            if c <= current {
                t = candidate;
                current = c;
                accepted = true;
                break;
            }
            scale *= 0.5;
        }
        if !accepted || step.norm() * scale < STEP_TOLERANCE_M {
            return finish(t, &start, refs, current, iteration);
        }
    }
    Err(SolveError::NoConvergence)
}

fn normal_equations(t: &Vector2<f64>, start: &Vector2<f64>, refs: &[([f64; 2], f64)]) -> (Matrix2<f64>, Vector2<f64>) {
    let mut jtj = Matrix2::identity() * PRIOR_WEIGHT;
    let mut jtr = (t - start) * PRIOR_WEIGHT;
    for (p, d) in refs {
        let diff = t - Vector2::from(*p);
        let range = diff.norm().max(1e-9);
        let j = diff / range;
        jtj += j * j.transpose();
        jtr += j * (range - d);
    }
    (jtj, jtr)
}

fn finish(
    t: Vector2<f64>,
    start: &Vector2<f64>,
    refs: &[([f64; 2], f64)],
    cost: f64,
    iterations: usize,
) -> Result<Solution, SolveError> {
    let (jtj, _) = normal_equations(&t, start, refs);
    let data_cost = cost - PRIOR_WEIGHT * (t - start).norm_squared();
    let dof = (refs.len() as f64 - 2.0).max(1.0);
    let variance = (data_cost / dof).max(MIN_SIGMA_M * MIN_SIGMA_M);
    let cov = jtj.try_inverse().ok_or(SolveError::Degenerate)? * variance;
    Ok(Solution {
        position: [t.x, t.y],
        covariance: [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
        rms_m: (data_cost.max(0.0) / refs.len() as f64).sqrt(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_point_from_exact_distances() {
        let truth: [f64; 2] = [3.0, -2.0];
        let refs: Vec<([f64; 2], f64)> = [[0.0, 0.0], [10.0, 0.0], [0.0, 8.0], [7.0, 7.0]]
            .iter()
            .map(|p| (*p, ((p[0] - truth[0]).powi(2) + (p[1] - truth[1]).powi(2)).sqrt()))
            .collect();
        let s = trilaterate(&refs, [0.5, 0.5]).unwrap();
        assert!((s.position[0] - truth[0]).abs() < 1e-3 && (s.position[1] - truth[1]).abs() < 1e-3, "{s:?}");
        assert!(s.rms_m < 1e-3);
    }

    #[test]
    fn refuses_too_few_and_reports_collinear_uncertainty() {
        assert_eq!(trilaterate(&[([0.0, 0.0], 1.0); 2], [0.0, 0.0]), Err(SolveError::TooFewReferences(2)));
        let truth = 2.2;
        let line: Vec<([f64; 2], f64)> =
            (0..4).map(|i| ([i as f64 * 2.0, 0.0], (i as f64 * 2.0 - truth).abs())).collect();
        let s = trilaterate(&line, [1.0, 0.0]).unwrap();
        assert!((s.position[0] - truth).abs() < 0.05, "{s:?}");
        assert!(s.covariance[1][1] > 100.0 * s.covariance[0][0], "{s:?}");
    }
}
