//! Why a scan gave no fix, and the counts of those reasons in a run's summary.

use crate::locate::NoFix;

/// Why a scan gave no position.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum NoFixReason {
    /// No data packet within the silence timeout.
    SensorSilence,
    /// The scan had too few points (how many it had).
    TooFewPoints(usize),
    /// The top-1 match is too far in feature space.
    NotRecognised(f64),
    /// Registration failed and the match is too far in feature space for a position without it.
    Unregistered(f64),
    /// Tracking: no registered global fix has corrected the current track yet (before the first,
    /// after a break of the odometry, or too far since the last).
    NotLocalised,
    /// Trilateration failed.
    Solver(crate::locate::SolveError),
    /// The model failed on the scan.
    Model(String),
    /// The localizer was not set up for this step (no map, or no projection for points).
    NotSetUp(&'static str),
}

/// No-fix outputs counted by reason (the run summary's breakdown of its no-fixes).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NoFixCounts {
    /// [`NoFixReason::SensorSilence`].
    pub(crate) sensor_silence: u64,
    /// [`NoFixReason::TooFewPoints`].
    pub(crate) too_few_points: u64,
    /// [`NoFixReason::NotRecognised`].
    pub(crate) not_recognised: u64,
    /// [`NoFixReason::Unregistered`].
    pub(crate) unregistered: u64,
    /// [`NoFixReason::NotLocalised`].
    pub not_localised: u64,
    /// [`NoFixReason::Solver`].
    pub(crate) solver: u64,
    /// [`NoFixReason::Model`]: inference failed or gave no valid descriptor (or the localizer was not set up for the step).
    pub model_error: u64,
}

impl NoFixCounts {
    /// Count one no-fix.
    pub(crate) fn record(&mut self, reason: &NoFixReason) {
        let count = match reason {
            NoFixReason::SensorSilence => &mut self.sensor_silence,
            NoFixReason::TooFewPoints(_) => &mut self.too_few_points,
            NoFixReason::NotRecognised(_) => &mut self.not_recognised,
            NoFixReason::Unregistered(_) => &mut self.unregistered,
            NoFixReason::NotLocalised => &mut self.not_localised,
            NoFixReason::Solver(_) => &mut self.solver,
            NoFixReason::Model(_) | NoFixReason::NotSetUp(_) => &mut self.model_error,
        };
        *count += 1;
    }
}

impl From<NoFix> for NoFixReason {
    fn from(e: NoFix) -> Self {
        match e {
            NoFix::NotRecognised(d) => NoFixReason::NotRecognised(d),
            NoFix::Unregistered(d) => NoFixReason::Unregistered(d),
            NoFix::Solver(s) => NoFixReason::Solver(s),
            NoFix::WrongDescriptor { .. } => NoFixReason::Model(e.to_string()),
        }
    }
}
