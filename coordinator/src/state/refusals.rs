//! What the service refused, counted and logged in aggregate: calls without the token, calls over the rate
//! limit, connections over the cap or silent past the handshake timeout, live streams over their cap. Every
//! refusal is counted (exported in `/metrics`); the log gets the first refusal of each kind at once and then
//! one line per interval with how many followed, so a flood of refusals cannot flood the log.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How often a kind of refusal that keeps happening is logged.
pub const LOG_EVERY: Duration = Duration::from_secs(10);

/// What was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Reason {
    /// A gRPC call without the right token.
    Unauthenticated,
    /// A gRPC call over its client's request-rate limit.
    RateLimited,
    /// A connection beyond `--max-connections`.
    ConnectionLimit,
    /// A connection that sent nothing within `--handshake-timeout`.
    HandshakeTimeout,
    /// A dashboard event stream beyond the cap.
    EventStreams,
}

impl Reason {
    pub const ALL: [Reason; 5] = [
        Reason::Unauthenticated,
        Reason::RateLimited,
        Reason::ConnectionLimit,
        Reason::HandshakeTimeout,
        Reason::EventStreams,
    ];

    /// The `reason` label of `mdd_refused_total`.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Unauthenticated => "unauthenticated",
            Reason::RateLimited => "rate_limited",
            Reason::ConnectionLimit => "connection_limit",
            Reason::HandshakeTimeout => "handshake_timeout",
            Reason::EventStreams => "event_streams",
        }
    }

    fn index(self) -> usize {
        Reason::ALL
            .iter()
            .position(|r| *r == self)
            .expect("every reason is listed")
    }

    /// The log line of the first refusal of a quiet period.
    fn first_line(self) -> &'static str {
        match self {
            Reason::Unauthenticated => "refused an unauthenticated gRPC call",
            Reason::RateLimited => {
                "a client is over the request-rate limit; refusing its calls until it slows down"
            }
            Reason::ConnectionLimit => {
                "refused a gRPC connection: the coordinator holds --max-connections already"
            }
            Reason::HandshakeTimeout => {
                "closed a gRPC connection that sent nothing within --handshake-timeout"
            }
            Reason::EventStreams => "refused a dashboard event stream: too many are open",
        }
    }
}

/// One (reason, detail)'s log state.
#[derive(Default)]
struct Quiet {
    last_logged: Option<Instant>,
    pending: u64,
    last_peer: Option<IpAddr>,
}

pub struct Refusals {
    counts: [AtomicU64; 5],
    log: Mutex<HashMap<(Reason, &'static str), Quiet>>,
    every: Duration,
}

impl Default for Refusals {
    fn default() -> Refusals {
        Refusals::new(LOG_EVERY)
    }
}

impl Refusals {
    pub fn new(every: Duration) -> Refusals {
        Refusals {
            counts: Default::default(),
            log: Mutex::new(HashMap::new()),
            every,
        }
    }

    /// Refusals of `reason` so far.
    pub fn count(&self, reason: Reason) -> u64 {
        self.counts[reason.index()].load(Ordering::Relaxed)
    }

    /// Count a refusal, and log it when it is the first of its kind (`reason` and `detail`) for a while.
    pub fn refuse(&self, reason: Reason, detail: &'static str, peer: Option<IpAddr>, now: Instant) {
        self.counts[reason.index()].fetch_add(1, Ordering::Relaxed);
        let mut log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        let q = log.entry((reason, detail)).or_default();
        let quiet = q
            .last_logged
            .is_none_or(|t| now.saturating_duration_since(t) >= self.every);
        if quiet && q.pending == 0 {
            q.last_logged = Some(now);
            let peer = peer.map_or_else(|| "unknown".to_string(), |p| p.to_string());
            tracing::warn!(%peer, reason = detail, "{}; more of these are counted and logged every {:.0} s", reason.first_line(), self.every.as_secs_f64());
            return;
        }
        q.pending += 1;
        q.last_peer = peer.or(q.last_peer);
        if quiet {
            Self::summary(reason, detail, q, now, self.every);
        }
    }

    /// Log the refusals counted but not logged for longer than the interval (called periodically, so that
    /// the last burst of a flood is logged too).
    pub fn flush_due(&self, now: Instant) {
        let mut log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        for ((reason, detail), q) in log.iter_mut() {
            let due = q
                .last_logged
                .is_none_or(|t| now.saturating_duration_since(t) >= self.every);
            if due && q.pending > 0 {
                Self::summary(*reason, detail, q, now, self.every);
            }
        }
    }

    fn summary(reason: Reason, detail: &str, q: &mut Quiet, now: Instant, every: Duration) {
        let since = q
            .last_logged
            .map_or(every, |t| now.saturating_duration_since(t));
        let peer = q
            .last_peer
            .map_or_else(|| "unknown".to_string(), |p| p.to_string());
        tracing::warn!(
            count = q.pending,
            reason = detail,
            last_peer = %peer,
            "{} more refusals ({}: {detail}) in the last {:.1} s",
            q.pending,
            reason.as_str(),
            since.as_secs_f64()
        );
        q.pending = 0;
        q.last_logged = Some(now);
        q.last_peer = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_is_counted_in_full_and_logged_in_a_few_lines() {
        let r = Refusals::new(Duration::from_secs(10));
        let t0 = Instant::now();
        let peer = Some(IpAddr::from([127, 0, 0, 1]));
        for i in 0..2400u32 {
            r.refuse(
                Reason::Unauthenticated,
                "no authorization header",
                peer,
                t0 + Duration::from_micros(u64::from(i) * 300),
            );
        }
        assert_eq!(r.count(Reason::Unauthenticated), 2400);
        assert_eq!(r.count(Reason::RateLimited), 0);
        {
            let log = r.log.lock().unwrap();
            let q = &log[&(Reason::Unauthenticated, "no authorization header")];
            // The first was logged; the other 2399 wait for the interval.
            assert_eq!(q.pending, 2399);
        }
        // Not yet due: nothing changes.
        r.flush_due(t0 + Duration::from_secs(5));
        assert_eq!(
            r.log.lock().unwrap()[&(Reason::Unauthenticated, "no authorization header")].pending,
            2399
        );
        r.flush_due(t0 + Duration::from_secs(11));
        assert_eq!(
            r.log.lock().unwrap()[&(Reason::Unauthenticated, "no authorization header")].pending,
            0
        );
        // Another detail of the same reason has its own first line.
        r.refuse(Reason::Unauthenticated, "wrong token", peer, t0);
        assert_eq!(
            r.log.lock().unwrap()[&(Reason::Unauthenticated, "wrong token")].pending,
            0
        );
        assert_eq!(r.count(Reason::Unauthenticated), 2401);
    }
}
