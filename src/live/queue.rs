//! A bounded queue between two pipeline stages that keeps the newest items: when full, pushing
//! drops the oldest item (and counts it) instead of blocking the producer.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::Duration;

struct State<T> {
    items: VecDeque<T>,
    closed: bool,
    dropped: u64,
}

/// Drop-oldest queue with a fixed capacity.
pub(crate) struct LatestQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    capacity: usize,
}

impl<T> LatestQueue<T> {
    /// A queue holding at most `capacity` (>= 1) items.
    pub(crate) fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        LatestQueue {
            state: Mutex::new(State { items: VecDeque::with_capacity(capacity + 1), closed: false, dropped: 0 }),
            ready: Condvar::new(),
            capacity,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Add an item; returns the item dropped to make room, if any.
    pub(crate) fn push(&self, item: T) -> Option<T> {
        let mut s = self.lock();
        s.items.push_back(item);
        let dropped = if s.items.len() > self.capacity {
            s.dropped += 1;
            s.items.pop_front()
        } else {
            None
        };
        drop(s);
        self.ready.notify_one();
        dropped
    }

    /// Wait up to `timeout` for an item; `Err(())` once the queue is closed and empty.
    #[allow(clippy::result_unit_err)]
    pub(crate) fn pop_timeout(&self, timeout: Duration) -> Result<Option<T>, ()> {
        let mut s = self.lock();
        loop {
            if let Some(item) = s.items.pop_front() {
                return Ok(Some(item));
            }
            if s.closed {
                return Err(());
            }
            let (guard, result) = self.ready.wait_timeout(s, timeout).unwrap_or_else(|p| p.into_inner());
            s = guard;
            if result.timed_out() && s.items.is_empty() {
                return if s.closed { Err(()) } else { Ok(None) };
            }
        }
    }

    /// No more items will come; consumers drain what is left, then see the end.
    pub(crate) fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Items dropped so far.
    pub(crate) fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_newest_and_counts_drops() {
        let q = LatestQueue::new(2);
        assert_eq!(q.push(1), None);
        assert_eq!(q.push(2), None);
        assert_eq!(q.push(3), Some(1));
        assert_eq!(q.dropped(), 1);
        assert_eq!(q.pop_timeout(Duration::ZERO), Ok(Some(2)));
        q.close();
        assert_eq!(q.pop_timeout(Duration::ZERO), Ok(Some(3)));
        assert_eq!(q.pop_timeout(Duration::from_millis(1)), Err(()));
    }
}
