//! A token bucket: holds up to `burst` tokens, refills at `per_second`, and each request takes one. A request
//! that finds less than one token is over the rate.

use std::time::Instant;

/// The allowed rate: `per_second` sustained, `burst` at once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rate {
    pub per_second: f64,
    pub burst: f64,
}

#[derive(Clone, Debug)]
pub struct TokenBucket {
    tokens: f64,
    at: Instant,
}

impl TokenBucket {
    /// A bucket with all `rate.burst` tokens, as a fresh connection gets.
    pub fn full(rate: Rate, now: Instant) -> TokenBucket {
        TokenBucket {
            tokens: rate.burst,
            at: now,
        }
    }

    fn refill(&mut self, rate: Rate, now: Instant) {
        // A clock reading older than the last one (two threads racing) adds nothing.
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.tokens = (self.tokens + dt * rate.per_second).min(rate.burst);
        self.at = self.at.max(now);
    }

    /// Take one token if there is one; false = over the rate.
    pub fn try_take(&mut self, rate: Rate, now: Instant) -> bool {
        self.refill(rate, now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    /// Tokens held at `now` (after refilling).
    pub fn tokens(&self, rate: Rate, now: Instant) -> f64 {
        let mut b = self.clone();
        b.refill(rate, now);
        b.tokens
    }

    /// Whether the bucket has refilled completely by `now`: it is then the same as a fresh one and can be
    /// dropped.
    pub fn is_full(&self, rate: Rate, now: Instant) -> bool {
        self.tokens(rate, now) >= rate.burst
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const RATE: Rate = Rate {
        per_second: 4.0,
        burst: 3.0,
    };

    #[test]
    fn a_burst_then_the_sustained_rate() {
        let t0 = Instant::now();
        let mut b = TokenBucket::full(RATE, t0);
        // 3 at once, the 4th is refused.
        assert!(b.try_take(RATE, t0));
        assert!(b.try_take(RATE, t0));
        assert!(b.try_take(RATE, t0));
        assert!(!b.try_take(RATE, t0));
        // 4/s: after 0.2 s there are 0.8 tokens (refused), after 0.25 s exactly one.
        assert!(!b.try_take(RATE, t0 + Duration::from_millis(200)));
        assert!((b.tokens(RATE, t0 + Duration::from_millis(200)) - 0.8).abs() < 1e-9);
        assert!(b.try_take(RATE, t0 + Duration::from_millis(250)));
        assert!(b.tokens(RATE, t0 + Duration::from_millis(250)).abs() < 1e-9);
        // Asked 8 times a second for 10 s, burst + 10 s * rate = 43 of the 81 requests pass.
        let mut b = TokenBucket::full(RATE, t0);
        let passed = (0..=80)
            .filter(|i| b.try_take(RATE, t0 + Duration::from_millis(125 * i)))
            .count();
        assert_eq!(passed, 3 + 40);
    }

    #[test]
    fn refilling_stops_at_the_burst_and_ignores_a_clock_going_back() {
        let t0 = Instant::now();
        let mut b = TokenBucket::full(RATE, t0);
        assert!(b.try_take(RATE, t0));
        assert!(!b.is_full(RATE, t0));
        // One token back after 0.25 s: full again, and an hour later still only 3.
        assert!(b.is_full(RATE, t0 + Duration::from_millis(250)));
        assert_eq!(b.tokens(RATE, t0 + Duration::from_secs(3600)), 3.0);
        // An older reading than the last one adds nothing and does not move the clock back.
        let later = t0 + Duration::from_secs(1);
        for _ in 0..3 {
            assert!(b.try_take(RATE, later));
        }
        assert!(!b.try_take(RATE, t0));
        assert!((b.tokens(RATE, later + Duration::from_millis(500)) - 2.0).abs() < 1e-9);
    }
}
