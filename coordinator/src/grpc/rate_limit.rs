//! The per-connection request-rate limit of the gRPC server: a token bucket for each client connection, keyed
//! on the connection's remote socket address (which tonic puts in every request's extensions, plain or TLS),
//! so one noisy connection is throttled and the others are not. Every clone of the interceptor (tonic may make
//! one per connection, or share one) sees the same table. Buckets that have refilled completely are the same
//! as fresh ones and are dropped in a periodic sweep, so closed connections do not pile up.

use crate::grpc::token_bucket::{Rate, TokenBucket};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::{Request, Status};

/// Defaults of `coordinator serve --max-rps / --max-burst`: a mutual job's workers make a few calls per step
/// each, far below this.
pub const DEFAULT_MAX_RPS: u32 = 500;
pub const DEFAULT_MAX_BURST: u32 = 1000;

/// How often idle buckets are looked for.
const SWEEP_EVERY: Duration = Duration::from_secs(10);

/// The limit every connection gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RateLimit {
    pub max_rps: u32,
    pub max_burst: u32,
}

impl Default for RateLimit {
    fn default() -> RateLimit {
        RateLimit {
            max_rps: DEFAULT_MAX_RPS,
            max_burst: DEFAULT_MAX_BURST,
        }
    }
}

impl RateLimit {
    fn rate(self) -> Rate {
        Rate {
            per_second: f64::from(self.max_rps.max(1)),
            burst: f64::from(self.max_burst.max(1)),
        }
    }
}

struct Connection {
    bucket: TokenBucket,
    /// Refused since the last request that passed (only the first of a run is logged).
    refused_in_a_row: u64,
}

struct Table {
    connections: HashMap<SocketAddr, Connection>,
    last_sweep: Instant,
}

/// The server-side limit, as a tonic interceptor.
#[derive(Clone)]
pub struct PerConnectionLimit {
    limit: RateLimit,
    table: Arc<Mutex<Table>>,
    refused: Arc<AtomicU64>,
}

impl PerConnectionLimit {
    pub fn new(limit: RateLimit) -> PerConnectionLimit {
        PerConnectionLimit {
            limit,
            table: Arc::new(Mutex::new(Table {
                connections: HashMap::new(),
                last_sweep: Instant::now(),
            })),
            refused: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Requests refused so far.
    pub fn refused(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }

    /// Connections with a bucket right now (ones that made a request recently).
    pub fn tracked(&self) -> usize {
        self.lock().connections.len()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Table> {
        // A panic while holding the lock leaves only counters behind: keep using them.
        self.table.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether a request from `peer` at `now` is within the limit.
    pub fn admit(&self, peer: SocketAddr, now: Instant) -> Result<(), Status> {
        let rate = self.limit.rate();
        let mut table = self.lock();
        if now.saturating_duration_since(table.last_sweep) >= SWEEP_EVERY {
            table
                .connections
                .retain(|_, c| !c.bucket.is_full(rate, now));
            table.last_sweep = now;
        }
        let c = table.connections.entry(peer).or_insert_with(|| Connection {
            bucket: TokenBucket::full(rate, now),
            refused_in_a_row: 0,
        });
        if c.bucket.try_take(rate, now) {
            c.refused_in_a_row = 0;
            return Ok(());
        }
        c.refused_in_a_row += 1;
        let first = c.refused_in_a_row == 1;
        drop(table);
        self.refused.fetch_add(1, Ordering::Relaxed);
        if first {
            tracing::warn!(%peer, max_rps = self.limit.max_rps, max_burst = self.limit.max_burst, "a connection is over the request-rate limit; refusing its calls until it slows down");
        }
        Err(Status::resource_exhausted(format!(
            "request-rate limit of this connection exceeded: at most {} requests per second (bursts of {}); \
             slow down, or ask the operator to raise the coordinator's --max-rps / --max-burst",
            self.limit.max_rps, self.limit.max_burst
        )))
    }
}

impl tonic::service::Interceptor for PerConnectionLimit {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        // Every request through the server has its connection's address; one without (an in-process call)
        // has no connection to limit.
        match req.remote_addr() {
            Some(peer) => self.admit(peer, Instant::now()).map(|()| req),
            None => Ok(req),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT: RateLimit = RateLimit {
        max_rps: 10,
        max_burst: 5,
    };

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn a_noisy_connection_is_refused_and_the_others_are_not() {
        let limit = PerConnectionLimit::new(LIMIT);
        let t0 = Instant::now();
        let (noisy, quiet) = (addr(4000), addr(4001));
        for _ in 0..5 {
            limit.admit(noisy, t0).unwrap();
        }
        let refused = limit.admit(noisy, t0).unwrap_err();
        assert_eq!(refused.code(), tonic::Code::ResourceExhausted);
        assert!(
            refused.message().contains("10 requests per second")
                && refused.message().contains("--max-rps"),
            "{}",
            refused.message()
        );
        // Another connection (another port of the same host) has its own bucket.
        for _ in 0..5 {
            limit.admit(quiet, t0).unwrap();
        }
        // A clone, as tonic may make per connection, shares the table: still refused.
        let clone = limit.clone();
        assert!(clone.admit(noisy, t0).is_err());
        assert_eq!(limit.refused(), 2);
        // 10/s: one more call every 100 ms.
        assert!(limit.admit(noisy, t0 + Duration::from_millis(100)).is_ok());
        assert!(limit.admit(noisy, t0 + Duration::from_millis(100)).is_err());
    }

    #[test]
    fn idle_buckets_are_dropped_and_busy_ones_kept() {
        let limit = PerConnectionLimit::new(LIMIT);
        let t0 = Instant::now();
        for port in 0..100 {
            limit.admit(addr(5000 + port), t0).unwrap();
        }
        assert_eq!(limit.tracked(), 100);
        // Just before the sweep a busy connection drains its bucket, so it is not full when the sweep runs.
        let busy = addr(6000);
        let before = t0 + SWEEP_EVERY - Duration::from_millis(1);
        for _ in 0..5 {
            limit.admit(busy, before).unwrap();
        }
        limit.admit(addr(7000), t0 + SWEEP_EVERY).unwrap();
        // The 100 idle ones refilled long ago and are gone; the busy one and the new one stay.
        assert_eq!(limit.tracked(), 2);
        assert!(limit.admit(busy, t0 + SWEEP_EVERY).is_err());
    }
}
