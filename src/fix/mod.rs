//! The one fix type: what the localizer says about one scan, from the locate stage (global fixes) or
//! the tracker (tracked fixes) to the outputs. A fix says what it is; the outputs decide per message
//! what they can send from it. [`LiveFix`] is a fix (or why there is none) as it leaves the localizer
//! for the outputs, with its time and the stream's reset counter.

mod no_fix;
mod resets;

pub use no_fix::{NoFixCounts, NoFixReason};
pub(crate) use resets::ResetCounter;

use serde::Serialize;

/// How a fix was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FixQuality {
    /// Registered against a map entry's BEV image: position and heading from the entry's pose
    /// composed with the scan-to-entry transform.
    Registered,
    /// Trilaterated from at least three references.
    Estimated,
    /// Fewer than three references, or a trilateration that left the references' radius: the top
    /// match's position, with a larger covariance.
    MatchOnly,
    /// Carried by the tracker's odometry from the last registered global fix (src/track/).
    Tracked,
}

/// A position fix in the map frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fix {
    /// Planar position (m).
    pub position: [f64; 2],
    /// Position covariance (m^2).
    pub covariance: [[f64; 2]; 2],
    /// Heading in the map frame (rad, counter-clockwise from map +x), when known.
    pub yaw_rad: Option<f64>,
    /// Its variance (rad^2).
    pub yaw_variance: Option<f64>,
    /// How it was obtained.
    pub quality: FixQuality,
    /// The map match of a global fix (`None` for a tracked fix).
    pub matched: Option<Match>,
    /// The motion and correction state of a tracked fix (`None` for a global fix).
    pub track: Option<TrackInfo>,
}

/// What a global fix matched in the map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Match {
    /// Best registration score of the candidates (normalised cross-correlation, see
    /// [`crate::register`]), when registration ran: below the acceptance score the fix is the
    /// estimator's, without heading.
    pub(crate) registration_score: Option<f64>,
    /// Index of the top-1 map entry (after re-ranking by registration, the registered one).
    pub(crate) top_entry: usize,
    /// Its feature distance.
    pub(crate) top_feature_distance: f64,
    /// References used.
    pub(crate) references: usize,
    /// References whose feature distance saturated their mapping (clamped).
    pub(crate) clamped: usize,
}

/// What the tracker adds to a fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackInfo {
    /// Velocity in the body frame: forward, left (m/s).
    pub velocity_body: [f64; 2],
    /// Variance of each velocity component ((m/s)^2).
    pub velocity_variance: f64,
    /// Yaw rate, counter-clockwise (rad/s).
    pub yaw_rate: f64,
    /// Re-localisations so far (wraps).
    pub resets: u8,
    /// Scan of the global fix last applied.
    pub correction_scan: u64,
    /// Age of that correction (s, by the scans' clock).
    pub correction_age_s: f64,
    /// Distance travelled since it (m).
    pub since_correction_m: f64,
}

impl Fix {
    /// The largest position standard deviation the fix states (m): the major semi-axis of its
    /// 1-sigma ellipse.
    pub fn sigma_major_m(&self) -> f64 {
        let c = self.covariance;
        let (mean, det) = ((c[0][0] + c[1][1]) / 2.0, c[0][0] * c[1][1] - c[0][1] * c[1][0]);
        (mean + (mean * mean - det).max(0.0).sqrt()).max(0.0).sqrt()
    }
}

/// One output of the localizer: the fix of a scan (or why there is none) with its time, as every
/// output receives it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveFix {
    /// Scan sequence number (None for events without a scan, such as sensor silence).
    pub scan: Option<u64>,
    /// Wall-clock time of the scan's last packet (or of the event), microseconds since the Unix epoch.
    pub time_unix_us: u64,
    /// The position, or why there is none.
    pub fix: Result<Fix, NoFixReason>,
    /// From the scan's last packet to this fix leaving the estimator, before the outputs (ms).
    pub latency_ms: Option<f64>,
    /// Jumps of the estimate so far (wraps): set by the one [`ResetCounter`] of a run, before the
    /// outputs; MAVLink's `reset_counter`.
    pub reset_counter: u8,
}

impl LiveFix {
    /// A fix or no-fix whose reset counter is still to be set.
    pub fn new(scan: Option<u64>, time_unix_us: u64, fix: Result<Fix, NoFixReason>, latency_ms: Option<f64>) -> Self {
        LiveFix { scan, time_unix_us, fix, latency_ms, reset_counter: 0 }
    }

    /// True for a position a consumer may use.
    pub fn is_fix(&self) -> bool {
        self.fix.is_ok()
    }

    /// The quality of a fix.
    pub fn quality(&self) -> Option<FixQuality> {
        self.fix.as_ref().ok().map(|f| f.quality)
    }
}

/// Fixes for the unit tests of the outputs.
#[cfg(test)]
pub(crate) mod testing {
    use super::{Fix, FixQuality, LiveFix, TrackInfo};

    /// A `quality` fix at `position` with `covariance` and an optional heading, without match or
    /// track details.
    pub(crate) fn fix(position: [f64; 2], covariance: [[f64; 2]; 2], yaw_rad: Option<f64>, quality: FixQuality) -> Fix {
        Fix { position, covariance, yaw_rad, yaw_variance: None, quality, matched: None, track: None }
    }

    /// A tracked fix moving at `velocity_body` (m/s) with `resets` re-localisations.
    pub(crate) fn tracked(position: [f64; 2], velocity_body: [f64; 2], resets: u8) -> Fix {
        let track = TrackInfo {
            velocity_body,
            velocity_variance: 0.01,
            yaw_rate: 0.1,
            resets,
            correction_scan: 0,
            correction_age_s: 0.5,
            since_correction_m: 1.0,
        };
        Fix { track: Some(track), ..fix(position, [[0.04, 0.0], [0.0, 0.04]], Some(0.2), FixQuality::Tracked) }
    }

    /// `fix` at `time_unix_us` with reset counter `reset_counter`.
    pub(crate) fn live(time_unix_us: u64, fix: Fix, reset_counter: u8) -> LiveFix {
        LiveFix { reset_counter, ..LiveFix::new(Some(1), time_unix_us, Ok(fix), None) }
    }

    /// A no-fix at `time_unix_us`.
    pub(crate) fn no_fix(time_unix_us: u64) -> LiveFix {
        LiveFix::new(None, time_unix_us, Err(super::NoFixReason::SensorSilence), None)
    }
}
