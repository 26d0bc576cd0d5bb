//! Per-output rate limiting that never delays a change between fix and no fix.

/// Lets a message through at most once per `min_interval_us`, except that a change of validity (fix lost
/// or regained) always goes through at once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RateLimiter {
    min_interval_us: u64,
    last_sent_us: Option<u64>,
    last_valid: Option<bool>,
}

impl RateLimiter {
    /// A limiter with the given minimum interval in microseconds (0 lets everything through).
    pub fn new(min_interval_us: u64) -> Self {
        RateLimiter { min_interval_us, last_sent_us: None, last_valid: None }
    }

    /// A limiter for at most `hz` messages per second.
    pub fn from_hz(hz: f64) -> Self {
        let interval = if hz > 0.0 { (1e6 / hz).round() as u64 } else { 0 };
        RateLimiter::new(interval)
    }

    /// Whether to send a message for a fix of validity `valid` at monotonic time `now_us`; records the send.
    /// A clock that goes backwards lets the message through and restarts the interval.
    pub fn allow(&mut self, now_us: u64, valid: bool) -> bool {
        let due = match self.last_sent_us {
            None => true,
            Some(last) => now_us < last || now_us - last >= self.min_interval_us,
        };
        let changed = self.last_valid != Some(valid);
        if due || changed {
            self.last_sent_us = Some(now_us);
            self.last_valid = Some(valid);
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_but_passes_transitions() {
        let mut r = RateLimiter::from_hz(10.0);
        assert!(r.allow(0, true));
        assert!(!r.allow(50_000, true));
        assert!(r.allow(60_000, false), "losing the fix is never delayed");
        assert!(!r.allow(70_000, false));
        assert!(r.allow(80_000, true), "regaining it neither");
        assert!(!r.allow(179_999, true));
        assert!(r.allow(180_000, true));
        assert!(r.allow(10, true), "clock went backwards");
    }
}
