//! A global place descriptor.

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
    pub fn norm(&self) -> f64 {
        dot(&self.values, &self.values).sqrt()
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
