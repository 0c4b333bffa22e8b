//! A bound on wrong dashboard credentials (login form or bearer header): at most so many per second over
//! all clients, beyond which attempts are refused unchecked, and the refusals are logged as a count every
//! few seconds instead of one line each.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Wrong tokens accepted for checking per second.
pub const MAX_FAILURES_PER_SECOND: u32 = 20;
/// How often the count of refusals is logged.
const LOG_EVERY: Duration = Duration::from_secs(10);

struct State {
    window_start: Instant,
    in_window: u32,
    /// Wrong or unchecked attempts since the last log line.
    unlogged: u64,
    logged_at: Option<Instant>,
}

pub struct FailureThrottle {
    state: Mutex<State>,
    per_second: u32,
}

impl Default for FailureThrottle {
    fn default() -> Self {
        FailureThrottle::new(MAX_FAILURES_PER_SECOND)
    }
}

impl FailureThrottle {
    pub fn new(per_second: u32) -> FailureThrottle {
        FailureThrottle {
            state: Mutex::new(State {
                window_start: Instant::now(),
                in_window: 0,
                unlogged: 0,
                logged_at: None,
            }),
            per_second: per_second.max(1),
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether a presented token may be checked now (false: too many wrong ones this second).
    pub fn allow(&self, now: Instant) -> bool {
        let mut s = self.state();
        if now.duration_since(s.window_start) >= Duration::from_secs(1) {
            s.window_start = now;
            s.in_window = 0;
        }
        if s.in_window >= self.per_second {
            s.unlogged += 1;
            self.maybe_log(&mut s, now);
            return false;
        }
        true
    }

    /// A presented token was wrong.
    pub fn record(&self, now: Instant) {
        let mut s = self.state();
        s.in_window = s.in_window.saturating_add(1);
        s.unlogged += 1;
        self.maybe_log(&mut s, now);
    }

    fn maybe_log(&self, s: &mut State, now: Instant) {
        if s.logged_at
            .is_some_and(|t| now.duration_since(t) < LOG_EVERY)
        {
            return;
        }
        tracing::warn!(
            refused = s.unlogged,
            "refused dashboard credentials (wrong or unchecked token) since the last report"
        );
        s.unlogged = 0;
        s.logged_at = Some(now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_tokens_beyond_the_rate_are_not_checked_until_the_next_second() {
        let t = FailureThrottle::new(3);
        let t0 = Instant::now();
        for _ in 0..3 {
            assert!(t.allow(t0));
            t.record(t0);
        }
        assert!(!t.allow(t0 + Duration::from_millis(500)));
        assert!(t.allow(t0 + Duration::from_millis(1000)));
    }

    #[test]
    fn right_tokens_do_not_use_up_the_allowance() {
        let t = FailureThrottle::new(1);
        let t0 = Instant::now();
        for _ in 0..10 {
            assert!(t.allow(t0));
        }
    }
}
