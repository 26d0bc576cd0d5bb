//! A global place descriptor, and the check that it is one.

/// Largest accepted |norm - 1| of a descriptor. The graph L2-normalises its output, so the norm of
/// a sound descriptor differs from 1 only by f32 rounding (about 1e-6 for 8192 values); 1e-3 leaves
/// room for reduced-precision graphs and still refuses a graph without the normalisation.
pub const NORM_TOLERANCE: f64 = 1e-3;

/// Why a model's output is not a descriptor.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptorFault {
    /// Some values are NaN or infinite.
    #[error("{count} of {len} values are not finite (the first at index {first})")]
    NotFinite {
        /// Non-finite values.
        count: usize,
        /// Values in all.
        len: usize,
        /// Index of the first one.
        first: usize,
    },
    /// The values are finite, but their norm is not 1.
    #[error("norm {norm:.6}, not 1 (within {NORM_TOLERANCE})")]
    NotUnit {
        /// The norm.
        norm: f64,
    },
}

/// An L2-normalised global descriptor (8192 values for BEVPlace).
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptor {
    values: Vec<f32>,
}

impl Descriptor {
    /// A zero descriptor of `dim` values (a buffer to be filled by the model).
    pub fn zeros(dim: usize) -> Self {
        Descriptor { values: vec![0.0; dim] }
    }

    /// A descriptor from its values.
    pub fn from_values(values: Vec<f32>) -> Self {
        Descriptor { values }
    }

    /// The values.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The values, writable (the length stays fixed).
    pub fn values_mut(&mut self) -> &mut [f32] {
        &mut self.values
    }

    /// Euclidean norm (accumulated in f64).
    pub(crate) fn norm(&self) -> f64 {
        dot(&self.values, &self.values).sqrt()
    }

    /// `Ok` when every value is finite and the norm is 1 within [`NORM_TOLERANCE`]: what matching
    /// against a map assumes of every descriptor.
    pub(crate) fn check_unit(&self) -> Result<(), DescriptorFault> {
        let len = self.values.len();
        if let Some(first) = self.values.iter().position(|v| !v.is_finite()) {
            let count = self.values.iter().filter(|v| !v.is_finite()).count();
            return Err(DescriptorFault::NotFinite { count, len, first });
        }
        let norm = self.norm();
        if (norm - 1.0).abs() > NORM_TOLERANCE {
            return Err(DescriptorFault::NotUnit { norm });
        }
        Ok(())
    }

    /// Cosine similarity to another descriptor of the same length (accumulated in f64).
    pub fn cosine(&self, other: &Descriptor) -> f64 {
        let denom = self.norm() * other.norm();
        if denom > 0.0 {
            dot(&self.values, &other.values) / denom
        } else {
            0.0
        }
    }

    /// Squared Euclidean distance to another descriptor of the same length.
    pub fn distance_squared(&self, other: &Descriptor) -> f32 {
        self.values.iter().zip(&other.values).map(|(a, b)| (a - b) * (a - b)).sum()
    }
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_finite_unit_descriptors_pass() {
        let unit = Descriptor::from_values(vec![0.6, 0.8, 0.0]);
        assert_eq!(unit.check_unit(), Ok(()));
        let nan = Descriptor::from_values(vec![0.6, f32::NAN, 0.8, f32::INFINITY]);
        assert_eq!(nan.check_unit(), Err(DescriptorFault::NotFinite { count: 2, len: 4, first: 1 }));
        assert!(matches!(Descriptor::zeros(8).check_unit(), Err(DescriptorFault::NotUnit { norm }) if norm == 0.0));
        let long = Descriptor::from_values(vec![0.6, 0.8, 0.1]);
        assert!(matches!(long.check_unit(), Err(DescriptorFault::NotUnit { .. })));
        let within = Descriptor::from_values(vec![1.0 + (NORM_TOLERANCE / 2.0) as f32]);
        assert_eq!(within.check_unit(), Ok(()));
    }
}
