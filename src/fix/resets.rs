//! The reset counter of a stream of fixes: it counts the jumps of the estimate, which consumers such
//! as an autopilot's filter must not fuse as motion.

use super::Fix;

/// A global fix farther than this from the last fix is a jump (m).
const JUMP_M: f64 = 5.0;

/// Counts the jumps of one run's fixes. A tracked fix jumps when the tracker re-localised (its
/// `resets` changed); any other fix when it is more than 5 m from the last fix. The first fix after
/// none is a jump too.
#[derive(Debug, Clone, Default)]
pub(crate) struct ResetCounter {
    last: Option<[f64; 2]>,
    last_resets: Option<u8>,
    count: u8,
}

impl ResetCounter {
    /// The counter after `fix` (a no-fix ends the current estimate).
    pub(crate) fn update<E>(&mut self, fix: &Result<Fix, E>) -> u8 {
        let Ok(f) = fix else {
            self.last = None;
            return self.count;
        };
        let resets = f.track.map(|t| t.resets);
        let jumped = match (self.last, resets, self.last_resets) {
            (None, _, _) => true,
            (Some(_), Some(now), Some(before)) => now != before,
            (Some(p), _, _) => (p[0] - f.position[0]).hypot(p[1] - f.position[1]) > JUMP_M,
        };
        if jumped {
            self.count = self.count.wrapping_add(1);
        }
        self.last_resets = resets;
        self.last = Some(f.position);
        self.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fix::testing;
    use crate::fix::FixQuality;

    fn fix(position: [f64; 2], resets: Option<u8>) -> Result<Fix, ()> {
        Ok(match resets {
            Some(r) => testing::tracked(position, [1.0, 0.0], r),
            None => testing::fix(position, [[1.0, 0.0], [0.0, 1.0]], None, FixQuality::Registered),
        })
    }

    #[test]
    fn jumps_are_counted() {
        let mut c = ResetCounter::default();
        assert_eq!(c.update(&fix([0.0, 0.0], None)), 1, "the first fix starts an estimate");
        assert_eq!(c.update(&fix([3.0, 4.0], None)), 1, "5 m is no jump");
        assert_eq!(c.update(&fix([3.0, 10.0], None)), 2);
        assert_eq!(c.update(&fix([3.0, 10.0], Some(0))), 2, "tracking from where the global fix was");
        assert_eq!(c.update(&fix([30.0, 10.0], Some(0))), 2, "a tracked fix moves without jumping");
        assert_eq!(c.update(&fix([30.0, 10.0], Some(1))), 3, "the tracker re-localised");
        assert_eq!(c.update::<()>(&Err(())), 3);
        assert_eq!(c.update(&fix([30.0, 10.0], Some(1))), 4, "after a no-fix");
    }
}
