//! The one fix type: what the localizer says about one scan, from the locate stage (global fixes) or
//! the tracker (tracked fixes) to the outputs. A fix says what it is; the outputs decide per message
//! what they can send from it.

use serde::Serialize;

/// How a fix was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
    pub registration_score: Option<f64>,
    /// Index of the top-1 map entry (after re-ranking by registration, the registered one).
    pub top_entry: usize,
    /// Its feature distance.
    pub top_feature_distance: f64,
    /// References used.
    pub references: usize,
    /// References whose feature distance saturated their mapping (clamped).
    pub clamped: usize,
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
