//! Compact descriptors: a linear projection (PCA, not whitened) fitted at `map build` on the map's own
//! descriptors and stored in the map. Entries are stored projected; a query goes through the same
//! projection before its distances are computed.
//!
//! The projection keeps the leading principal axes unscaled (whitening would rescale every axis and
//! change what a feature distance means). The part of a descriptor in the dropped axes is not lost
//! from the distance: its squared length (the *residual*, one number per entry and per query) is
//! added back, `d^2 = |P q - P e|^2 + r_q + r_e`, which is the full distance when the two residuals
//! are orthogonal and larger otherwise. Without it the distances of places outside the map shrink
//! with D and pass the acceptance thresholds (docs/map.md measures this).
//!
//! The axes are found by randomised subspace iteration (Halko, Martinsson, Tropp 2011): a seeded
//! random start, [`POWER_ITERATIONS`] passes of `X^T X` with re-orthonormalisation, then the exact
//! eigen-decomposition of the small projected problem. It needs a few products with the
//! `entries x 8192` matrix instead of the eigen-decomposition of an `8192 x 8192` covariance.

use nalgebra::DMatrix;

use crate::model::Descriptor;

/// Projected length `map build` uses by default (`--dims auto`, for maps large enough to gain): the
/// smallest whose recall@1 stays within 0.3 points of the whole descriptor's on KITTI 00, 06 and
/// KITTIRot 00, 06 (docs/map.md).
pub const DEFAULT_DIMS: usize = 64;
/// Passes of the subspace iteration.
pub(crate) const POWER_ITERATIONS: usize = 4;
/// Extra axes carried through the iteration beyond the ones kept (sharpens the leading ones).
const OVERSAMPLE: usize = 16;
/// Seed of the random start: a map build is reproducible.
const SEED: u64 = 0x5EED_0B5E_71AC_E000;

/// A fitted projection from `input_dim` to `dims` values: `y = C (x - mean)`, C with orthonormal rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Compression {
    /// Mean of the fitted descriptors (`input_dim` values).
    pub(super) mean: Vec<f32>,
    /// Principal axes, row-major, `dims` rows of `input_dim` values, by decreasing variance.
    pub(super) axes: Vec<f32>,
    /// Length of the output.
    pub(super) dims: u32,
    /// Share of the fitted descriptors' variance the kept axes hold.
    pub(crate) retained_variance: f32,
}

/// Why a projection could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompressError {
    /// Asked for more axes than the descriptors can give.
    #[error("{dims} dimensions asked of {entries} descriptors of {input_dim} values: at most {max} can be fitted")]
    TooManyDims {
        /// Asked for.
        dims: usize,
        /// Descriptors fitted.
        entries: usize,
        /// Their length.
        input_dim: usize,
        /// The most possible (entries - 1, at most the length).
        max: usize,
    },
    /// No or zero dimensions, or descriptors of different lengths.
    #[error("{0}")]
    Input(String),
    /// The fitted axes are not finite (degenerate descriptors).
    #[error("the fit is degenerate (descriptors without variance along {0} axes)")]
    Degenerate(usize),
}

impl Compression {
    /// Fit `dims` principal axes to `descriptors` (all of one length).
    pub(crate) fn fit(descriptors: &[Descriptor], dims: usize) -> Result<Self, CompressError> {
        let n = descriptors.len();
        let f = descriptors.first().map_or(0, |d| d.values().len());
        if dims == 0 || f == 0 {
            return Err(CompressError::Input("zero dimensions or no descriptors".into()));
        }
        if descriptors.iter().any(|d| d.values().len() != f) {
            return Err(CompressError::Input("descriptors differ in length".into()));
        }
        let max = n.saturating_sub(1).min(f);
        if dims > max {
            return Err(CompressError::TooManyDims { dims, entries: n, input_dim: f, max });
        }
        let mut mean = vec![0f64; f];
        for d in descriptors {
            for (m, &v) in mean.iter_mut().zip(d.values()) {
                *m += v as f64;
            }
        }
        let mean: Vec<f32> = mean.iter().map(|m| (m / n as f64) as f32).collect();
        let x = DMatrix::<f32>::from_fn(n, f, |i, j| descriptors[i].values()[j] - mean[j]);
        let total_variance: f64 = x.iter().map(|&v| (v as f64) * (v as f64)).sum();
        let k = (dims + OVERSAMPLE).min(max);
        let mut state = SEED;
        let start = DMatrix::<f32>::from_fn(f, k, |_, _| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            if state >> 63 == 0 {
                1.0
            } else {
                -1.0
            }
        });
        let mut y = orthonormal(&x * start);
        for _ in 0..POWER_ITERATIONS {
            let z = orthonormal(x.tr_mul(&y));
            y = orthonormal(&x * z);
        }
        // B = Y^T X (k x f); its right singular vectors are the axes.
        let b = y.tr_mul(&x);
        let gram = (&b * b.transpose()).map(|v| v as f64);
        let eigen = gram.symmetric_eigen();
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &c| eigen.eigenvalues[c].total_cmp(&eigen.eigenvalues[a]));
        let mut axes = Vec::with_capacity(dims * f);
        let mut kept_variance = 0.0;
        for (rank, &i) in order.iter().take(dims).enumerate() {
            let lambda = eigen.eigenvalues[i];
            if !(lambda.is_finite() && lambda > 0.0) {
                return Err(CompressError::Degenerate(dims - rank));
            }
            kept_variance += lambda;
            let u = eigen.eigenvectors.column(i).map(|v| v as f32);
            let axis = b.tr_mul(&u);
            let norm = axis.norm();
            if !(norm.is_finite() && norm > 0.0) {
                return Err(CompressError::Degenerate(dims - rank));
            }
            axes.extend(axis.iter().map(|v| v / norm));
        }
        let retained_variance = if total_variance > 0.0 { (kept_variance / total_variance) as f32 } else { 0.0 };
        Ok(Compression { mean, axes, dims: dims as u32, retained_variance })
    }

    /// Length of the input (the model's descriptor).
    pub(crate) fn input_dim(&self) -> usize {
        self.mean.len()
    }

    /// Length of the output.
    pub(crate) fn dims(&self) -> usize {
        self.dims as usize
    }

    /// Bytes the projection takes (it is stored once per map).
    pub(crate) fn bytes(&self) -> usize {
        4 * (self.mean.len() + self.axes.len())
    }

    /// True when the sizes agree and every value is finite.
    pub(crate) fn is_consistent(&self) -> bool {
        let (d, f) = (self.dims(), self.input_dim());
        d > 0
            && f > 0
            && d <= f
            && self.axes.len() == d * f
            && self.mean.iter().chain(&self.axes).all(|v| v.is_finite())
            && self.retained_variance.is_finite()
    }

    /// Project `input` (of `input_dim` values) into `out` (resized to `dims`; no allocation once
    /// sized) and return its residual (the squared length outside the axes, at least 0). The sums run
    /// in a fixed order, so the result is the same on every CPU. An input of another length gives an
    /// empty `out`.
    pub(crate) fn project(&self, input: &[f32], out: &mut Vec<f32>) -> f32 {
        let f = self.input_dim();
        out.clear();
        if input.len() != f {
            return 0.0;
        }
        for axis in self.axes.chunks_exact(f) {
            out.push(centred_dot(axis, input, &self.mean));
        }
        let centred: f64 = input.iter().zip(&self.mean).map(|(&x, &m)| ((x - m) as f64).powi(2)).sum();
        let kept: f64 = out.iter().map(|&y| (y as f64).powi(2)).sum();
        (centred - kept).max(0.0) as f32
    }

    /// Project a descriptor: its projection and residual.
    pub fn project_descriptor(&self, d: &Descriptor) -> (Descriptor, f32) {
        let mut out = Vec::with_capacity(self.dims());
        let residual = self.project(d.values(), &mut out);
        (Descriptor::from_values(out), residual)
    }
}

/// `axis . (x - mean)` with eight running sums (a shape the compiler vectorises; the order is fixed).
fn centred_dot(axis: &[f32], x: &[f32], mean: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (a8, x8, m8) = (axis.chunks_exact(8), x.chunks_exact(8), mean.chunks_exact(8));
    let tail: f32 = a8.remainder().iter().zip(x8.remainder()).zip(m8.remainder()).map(|((a, v), m)| a * (v - m)).sum();
    for ((a, v), m) in a8.zip(x8).zip(m8) {
        for k in 0..8 {
            acc[k] += a[k] * (v[k] - m[k]);
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Orthonormal columns spanning `m`'s (thin QR).
fn orthonormal(m: DMatrix<f32>) -> DMatrix<f32> {
    m.qr().q()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Descriptors of unit norm that vary along `rank` fixed directions plus a little noise.
    fn low_rank(n: usize, f: usize, rank: usize) -> Vec<Descriptor> {
        let mut s = 12345u64;
        let mut next = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        let basis: Vec<Vec<f32>> = (0..rank).map(|_| (0..f).map(|_| next()).collect()).collect();
        (0..n)
            .map(|_| {
                let w: Vec<f32> = (0..rank).map(|r| next() * (rank - r) as f32).collect();
                let v: Vec<f32> =
                    (0..f).map(|j| (0..rank).map(|r| w[r] * basis[r][j]).sum::<f32>() + 0.001 * next()).collect();
                let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                Descriptor::from_values(v.iter().map(|x| x / norm).collect())
            })
            .collect()
    }

    #[test]
    fn axes_are_orthonormal_and_keep_the_variance_of_a_low_rank_set() {
        let set = low_rank(200, 96, 6);
        let c = Compression::fit(&set, 6).unwrap();
        assert!(c.is_consistent());
        assert!(c.retained_variance > 0.999, "retained {}", c.retained_variance);
        for i in 0..6 {
            for j in 0..6 {
                let dot: f32 = (0..96).map(|k| c.axes[i * 96 + k] * c.axes[j * 96 + k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-4, "axes {i},{j}: {dot}");
            }
        }
        // Distances between projected descriptors are the full ones (nothing lies in the dropped axes).
        let ((a, ra), (b, rb)) = (c.project_descriptor(&set[3]), c.project_descriptor(&set[150]));
        let full = set[3].distance_squared(&set[150]).sqrt();
        let projected = a.distance_squared(&b).sqrt();
        assert!((full - projected).abs() < 0.01 * full, "{full} vs {projected}");
        assert!(ra < 1e-4 && rb < 1e-4, "residuals {ra} {rb}");
    }

    #[test]
    fn fewer_axes_shrink_distances_and_never_grow_them() {
        let set = low_rank(120, 64, 20);
        let c = Compression::fit(&set, 5).unwrap();
        assert!(c.retained_variance < 0.99 && c.retained_variance > 0.3, "{}", c.retained_variance);
        for (i, j) in [(0, 1), (5, 77), (100, 119)] {
            let full = set[i].distance_squared(&set[j]);
            let ((a, ra), (b, rb)) = (c.project_descriptor(&set[i]), c.project_descriptor(&set[j]));
            let p = a.distance_squared(&b);
            assert!(p <= full * 1.0001, "{p} > {full}");
            // With the residuals the distance comes back to about the full one.
            let back = p + ra + rb;
            assert!((back - full).abs() < 0.5 * full, "{back} vs {full}");
            // The residual is the length outside the axes: with the projection, the centred length.
            let centred: f32 = set[i].values().iter().zip(&c.mean).map(|(x, m)| (x - m).powi(2)).sum();
            assert!((a.values().iter().map(|v| v * v).sum::<f32>() + ra - centred).abs() < 1e-4);
        }
    }

    #[test]
    fn impossible_fits_are_errors() {
        let set = low_rank(10, 32, 3);
        assert!(matches!(Compression::fit(&set, 10), Err(CompressError::TooManyDims { max: 9, .. })));
        assert!(Compression::fit(&set, 0).is_err());
        assert!(Compression::fit(&[], 2).is_err());
        let mut bad = set.clone();
        bad[2] = Descriptor::zeros(31);
        assert!(Compression::fit(&bad, 2).is_err());
        let same = vec![set[0].clone(); 10];
        assert!(matches!(Compression::fit(&same, 2), Err(CompressError::Degenerate(_))));
    }

    #[test]
    fn projection_of_a_wrong_length_is_empty() {
        let c = Compression::fit(&low_rank(20, 16, 3), 3).unwrap();
        let mut out = vec![1.0];
        assert_eq!(c.project(&[0.0; 15], &mut out), 0.0);
        assert!(out.is_empty());
    }
}
