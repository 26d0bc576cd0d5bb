//! Terms the output protocols share: accuracy measures of a covariance, UTC calendar time, angles.

/// Horizontal accuracy as DRMS, `sqrt(σx² + σy²)` in metres, from a 2x2 covariance (m²).
pub(crate) fn drms_m(cov: &[[f64; 2]; 2]) -> f64 {
    (cov[0][0].max(0.0) + cov[1][1].max(0.0)).sqrt()
}

/// The error ellipse of a 2x2 covariance: (σ major, σ minor, angle of the major axis in radians
/// counter-clockwise from the first axis).
pub(crate) fn error_ellipse(cov: &[[f64; 2]; 2]) -> (f64, f64, f64) {
    let (a, b, c) = (cov[0][0], cov[0][1], cov[1][1]);
    let mean = 0.5 * (a + c);
    let radius = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let major = (mean + radius).max(0.0).sqrt();
    let minor = (mean - radius).max(0.0).sqrt();
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    (major, minor, angle)
}

/// UTC calendar time split from Unix microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct UtcTime {
    /// Full year, e.g. 2025.
    pub(crate) year: i64,
    /// Month 1..=12.
    pub(crate) month: u32,
    /// Day of month 1..=31.
    pub(crate) day: u32,
    /// Hour 0..=23.
    pub(crate) hour: u32,
    /// Minute 0..=59.
    pub(crate) minute: u32,
    /// Second 0..=59.
    pub(crate) second: u32,
    /// Microseconds within the second.
    pub(crate) micros: u32,
}

impl UtcTime {
    /// Converts Unix microseconds (no leap seconds, as Unix time has none) to the UTC calendar.
    pub(crate) fn from_unix_us(time_unix_us: u64) -> Self {
        let secs = time_unix_us / 1_000_000;
        let micros = (time_unix_us % 1_000_000) as u32;
        let days = (secs / 86_400) as i64;
        let rem = secs % 86_400;
        // Civil-from-days (H. Hinnant), valid for all days after 1970.
        let z = days + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z - era * 146_097;
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
        let year = yoe + era * 400 + i64::from(month <= 2);
        UtcTime {
            year,
            month,
            day,
            hour: (rem / 3600) as u32,
            minute: (rem % 3600 / 60) as u32,
            second: (rem % 60) as u32,
            micros,
        }
    }
}

/// Wraps an angle to (-π, π].
pub(crate) fn wrap_pi(angle: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = angle.rem_euclid(two_pi);
    if a > std::f64::consts::PI {
        a -= two_pi;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_calendar() {
        // 2024-02-29T23:59:58.250000Z
        let t = UtcTime::from_unix_us(1_709_251_198_250_000);
        assert_eq!((t.year, t.month, t.day, t.hour, t.minute, t.second, t.micros), (2024, 2, 29, 23, 59, 58, 250_000));
        let t = UtcTime::from_unix_us(0);
        assert_eq!((t.year, t.month, t.day), (1970, 1, 1));
    }

    #[test]
    fn ellipse_of_rotated_covariance() {
        // σ1 = 2 along 30°, σ2 = 1.
        let th = 30f64.to_radians();
        let (c, s) = (th.cos(), th.sin());
        let cov = [[4.0 * c * c + s * s, 3.0 * c * s], [3.0 * c * s, 4.0 * s * s + c * c]];
        let (major, minor, angle) = error_ellipse(&cov);
        assert!((major - 2.0).abs() < 1e-12 && (minor - 1.0).abs() < 1e-12 && (angle - th).abs() < 1e-12);
        assert!((drms_m(&cov) - 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
