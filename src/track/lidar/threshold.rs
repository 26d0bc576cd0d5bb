//! KISS-ICP's adaptive threshold: the spread of the motion the constant-velocity prediction got
//! wrong, as the correspondence scale of the next registration.

use nalgebra::Isometry3;

/// The running spread of the prediction's errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AdaptiveThreshold {
    initial_m: f64,
    min_motion_m: f64,
    max_range_m: f64,
    sum_squares: f64,
    samples: u64,
}

impl AdaptiveThreshold {
    /// A threshold starting at `initial_m`; deviations below `min_motion_m` are not counted; a
    /// rotation counts as the displacement it causes at `max_range_m`.
    pub(crate) fn new(initial_m: f64, min_motion_m: f64, max_range_m: f64) -> Self {
        AdaptiveThreshold { initial_m, min_motion_m, max_range_m, sum_squares: 0.0, samples: 0 }
    }

    /// Forget the deviations seen (a new segment).
    pub(crate) fn reset(&mut self) {
        self.sum_squares = 0.0;
        self.samples = 0;
    }

    /// The correspondence scale (m): the RMS of the counted deviations, or the initial value.
    pub(crate) fn threshold(&self) -> f64 {
        if self.samples == 0 {
            self.initial_m
        } else {
            (self.sum_squares / self.samples as f64).sqrt()
        }
    }

    /// Record the registration's correction of the prediction (prediction^-1 * registered). A
    /// correction larger than the initial scale counts as that: a turn the heading search caught
    /// (tens of metres at the range) must not widen every later correspondence.
    pub(crate) fn update(&mut self, deviation: &Isometry3<f64>) {
        let theta = deviation.rotation.angle();
        let error = deviation.translation.vector.norm() + 2.0 * self.max_range_m * (theta / 2.0).sin();
        if error > self.min_motion_m {
            let error = error.min(self.initial_m);
            self.sum_squares += error * error;
            self.samples += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn small_deviations_keep_the_initial_value_and_large_ones_set_the_rms() {
        let mut t = AdaptiveThreshold::new(2.0, 0.1, 100.0);
        t.update(&Isometry3::translation(0.05, 0.0, 0.0));
        assert_eq!(t.threshold(), 2.0);
        t.update(&Isometry3::translation(0.3, 0.0, 0.0));
        t.update(&Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 0.004)));
        let expected = ((0.09 + (200.0f64 * 0.002f64.sin()).powi(2)) / 2.0).sqrt();
        assert!((t.threshold() - expected).abs() < 1e-9, "{}", t.threshold());
        t.reset();
        assert_eq!(t.threshold(), 2.0);
    }
}
