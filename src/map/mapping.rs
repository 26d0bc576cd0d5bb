//! The paper's mapping from geometric to feature distance, d_f = alpha (1 - exp(-d_g^gamma / beta)),
//! its robust fit and its inverse.

use nalgebra::{Matrix3, Vector3};

/// Parameters of one distance mapping (all positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceMapping {
    /// Saturation feature distance.
    pub alpha: f64,
    /// Scale.
    pub beta: f64,
    /// Shape exponent.
    pub gamma: f64,
}

/// A geometric distance recovered from a feature distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recovered {
    /// Geometric distance in metres.
    pub(crate) distance_m: f64,
    /// True when the feature distance was at or above alpha and had to be clamped.
    pub(crate) clamped: bool,
}

/// Why a fit was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer usable pairs than the fit needs.
    #[error("{0} usable pairs, at least {MIN_PAIRS} needed")]
    TooFewPairs(usize),
    /// Levenberg-Marquardt did not converge or left the valid parameter range.
    #[error("the fit did not converge")]
    NoConvergence,
}

/// Fewest (geometric, feature) pairs a fit accepts.
pub(crate) const MIN_PAIRS: usize = 8;
/// Feature distances within this fraction below alpha count as saturated when inverting.
const CLAMP_FRACTION: f64 = 1e-3;

impl DistanceMapping {
    /// Feature distance predicted for a geometric distance.
    pub fn feature_distance(&self, geometric_m: f64) -> f64 {
        self.alpha * (1.0 - (-geometric_m.max(0.0).powf(self.gamma) / self.beta).exp())
    }

    /// Invert: the geometric distance of a feature distance, clamped below alpha.
    pub(crate) fn geometric_distance(&self, feature: f64) -> Recovered {
        let ceiling = self.alpha * (1.0 - CLAMP_FRACTION);
        let clamped = feature >= ceiling;
        let y = feature.clamp(0.0, ceiling);
        let u = -(1.0 - y / self.alpha).ln();
        Recovered { distance_m: (self.beta * u).powf(1.0 / self.gamma), clamped }
    }

    /// True when all parameters are finite and positive.
    pub(crate) fn is_valid(&self) -> bool {
        [self.alpha, self.beta, self.gamma].iter().all(|v| v.is_finite() && *v > 0.0)
    }

    /// Robust Levenberg-Marquardt fit (Cauchy weights, iteratively re-weighted) to
    /// (geometric, feature) distance pairs. Parameters are fitted in log space, so they stay positive.
    pub(crate) fn fit(pairs: &[(f64, f64)]) -> Result<Self, FitError> {
        let usable: Vec<(f64, f64)> =
            pairs.iter().copied().filter(|(g, f)| g.is_finite() && f.is_finite() && *g >= 0.0 && *f >= 0.0).collect();
        if usable.len() < MIN_PAIRS {
            return Err(FitError::TooFewPairs(usable.len()));
        }
        let mut p = initial_guess(&usable);
        let mut lambda = 1e-3;
        let mut cost = robust_cost(&usable, &p, cauchy_scale(&usable, &p));
        for _ in 0..200 {
            let scale = cauchy_scale(&usable, &p);
            let (jtj, jtr) = normal_equations(&usable, &p, scale);
            let mut improved = false;
            for _ in 0..10 {
                let damped = jtj + Matrix3::from_diagonal(&jtj.diagonal().map(|d| d.max(1e-12) * lambda));
                let Some(step) = damped.lu().solve(&(-jtr)) else { break };
                let candidate = p + step;
                let c = robust_cost(&usable, &candidate, scale);
                if c.is_finite() && c <= cost {
                    let done = step.norm() < 1e-9 || (cost - c) <= 1e-12 * cost.max(1e-300);
                    p = candidate;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = true;
                    if done {
                        return finish(p);
                    }
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                return finish(p);
            }
        }
        finish(p)
    }
}

fn finish(p: Vector3<f64>) -> Result<DistanceMapping, FitError> {
    let m = DistanceMapping { alpha: p[0].exp(), beta: p[1].exp(), gamma: p[2].exp() };
    if m.is_valid() && m.gamma < 20.0 {
        Ok(m)
    } else {
        Err(FitError::NoConvergence)
    }
}

fn initial_guess(pairs: &[(f64, f64)]) -> Vector3<f64> {
    let mut f: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    f.sort_by(f64::total_cmp);
    let alpha = (f[f.len() * 95 / 100] * 1.05).max(1e-6);
    let mut by_g: Vec<(f64, f64)> = pairs.to_vec();
    by_g.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (g_mid, f_mid) = by_g[by_g.len() / 2];
    let u = -(1.0 - (f_mid / alpha).clamp(1e-3, 0.95)).ln();
    let beta = g_mid.max(1e-3) / u;
    Vector3::new(alpha.ln(), beta.ln(), 0.0)
}

/// Residual and its gradient with respect to (ln alpha, ln beta, ln gamma).
fn residual(g: f64, f: f64, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
    let (alpha, beta, gamma) = (p[0].exp(), p[1].exp(), p[2].exp());
    let u = if g > 0.0 { g.powf(gamma) / beta } else { 0.0 };
    let e = (-u).exp();
    let model = alpha * (1.0 - e);
    let d_log_g = if g > 0.0 { alpha * e * u * gamma * g.ln() } else { 0.0 };
    (model - f, Vector3::new(model, -alpha * e * u, d_log_g))
}

/// Scale of the Cauchy weights: 2.385 x the median absolute residual (95% efficiency).
fn cauchy_scale(pairs: &[(f64, f64)], p: &Vector3<f64>) -> f64 {
    let mut r: Vec<f64> = pairs.iter().map(|&(g, f)| residual(g, f, p).0.abs()).collect();
    r.sort_by(f64::total_cmp);
    (2.385 * r[r.len() / 2] / 0.6745).max(1e-9)
}

fn robust_cost(pairs: &[(f64, f64)], p: &Vector3<f64>, scale: f64) -> f64 {
    pairs.iter().map(|&(g, f)| (1.0 + (residual(g, f, p).0 / scale).powi(2)).ln()).sum()
}

fn normal_equations(pairs: &[(f64, f64)], p: &Vector3<f64>, scale: f64) -> (Matrix3<f64>, Vector3<f64>) {
    let mut jtj = Matrix3::zeros();
    let mut jtr = Vector3::zeros();
    for &(g, f) in pairs {
        let (r, j) = residual(g, f, p);
        let w = 1.0 / (1.0 + (r / scale).powi(2));
        jtj += w * j * j.transpose();
        jtr += w * r * j;
    }
    (jtj, jtr)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> DistanceMapping {
        DistanceMapping { alpha: 1.3, beta: 40.0, gamma: 1.4 }
    }

    #[test]
    fn inverse_undoes_forward_and_clamps_at_alpha() {
        let m = truth();
        for g in [0.0, 0.5, 3.0, 12.0, 30.0] {
            let r = m.geometric_distance(m.feature_distance(g));
            assert!((r.distance_m - g).abs() < 1e-6 * (1.0 + g), "{g} -> {r:?}");
            assert!(!r.clamped);
        }
        let r = m.geometric_distance(2.0);
        assert!(r.clamped && r.distance_m.is_finite());
    }

    #[test]
    fn robust_fit_recovers_parameters_despite_outliers() {
        let m = truth();
        let mut state = 12345u64;
        let mut noise = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut pairs: Vec<(f64, f64)> = (0..300)
            .map(|i| {
                let g = i as f64 * 0.15;
                (g, m.feature_distance(g) + 0.01 * noise())
            })
            .collect();
        for k in 0..20 {
            pairs[k * 13].1 = 0.05;
        }
        let fit = DistanceMapping::fit(&pairs).unwrap();
        for g in [1.0, 5.0, 15.0, 40.0] {
            assert!((fit.feature_distance(g) - m.feature_distance(g)).abs() < 0.01, "{g}: {fit:?}");
        }
    }

    #[test]
    fn degenerate_inputs_are_refused() {
        assert_eq!(DistanceMapping::fit(&[(1.0, 0.5); 3]), Err(FitError::TooFewPairs(3)));
        let nan = vec![(f64::NAN, 0.5); 20];
        assert_eq!(DistanceMapping::fit(&nan), Err(FitError::TooFewPairs(0)));
    }
}
