//! The per-client request-rate limit of the gRPC server: a token bucket for each client IP address (the
//! remote address tonic puts in every request's extensions, plain or TLS, without its port), so one noisy
//! client is throttled however many connections it opens, and the others are not. Every clone of the
//! interceptor (tonic may make one per connection, or share one) sees the same table. Buckets that have
//! refilled completely are the same as fresh ones and are dropped in a periodic sweep, so clients that left do
//! not pile up. Refusals are counted and logged in aggregate ([`Refusals`]).

use crate::grpc::token_bucket::{Rate, TokenBucket};
use crate::state::refusals::{Reason, Refusals};
use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::{Request, Status};

/// Defaults of `coordinator serve --max-rps / --max-burst`: a mutual job's workers make a few calls per step
/// each, far below this.
pub const DEFAULT_MAX_RPS: u32 = 500;
pub const DEFAULT_MAX_BURST: u32 = 1000;

/// How often idle buckets are looked for.
const SWEEP_EVERY: Duration = Duration::from_secs(10);

/// The limit every client (IP address) gets.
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

struct Table {
    clients: HashMap<IpAddr, TokenBucket>,
    last_sweep: Instant,
}

/// The server-side limit, as a tonic interceptor.
#[derive(Clone)]
pub struct PerClientLimit {
    limit: RateLimit,
    table: Arc<Mutex<Table>>,
    refusals: Arc<Refusals>,
}

impl PerClientLimit {
    pub fn new(limit: RateLimit) -> PerClientLimit {
        PerClientLimit::with_refusals(limit, Arc::new(Refusals::default()))
    }

    /// Count and log refusals in `refusals` (the coordinator's, exported in `/metrics`).
    pub fn with_refusals(limit: RateLimit, refusals: Arc<Refusals>) -> PerClientLimit {
        PerClientLimit {
            limit,
            table: Arc::new(Mutex::new(Table {
                clients: HashMap::new(),
                last_sweep: Instant::now(),
            })),
            refusals,
        }
    }

    /// Requests refused so far.
    pub fn refused(&self) -> u64 {
        self.refusals.count(Reason::RateLimited)
    }

    /// Clients with a bucket right now (ones that made a request recently).
    pub fn tracked(&self) -> usize {
        self.lock().clients.len()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Table> {
        // A panic while holding the lock leaves only counters behind: keep using them.
        self.table.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether a request from `peer` at `now` is within the limit.
    pub fn admit(&self, peer: IpAddr, now: Instant) -> Result<(), Status> {
        let rate = self.limit.rate();
        let mut table = self.lock();
        if now.saturating_duration_since(table.last_sweep) >= SWEEP_EVERY {
            table.clients.retain(|_, b| !b.is_full(rate, now));
            table.last_sweep = now;
        }
        let bucket = table
            .clients
            .entry(peer)
            .or_insert_with(|| TokenBucket::full(rate, now));
        if bucket.try_take(rate, now) {
            return Ok(());
        }
        drop(table);
        self.refusals.refuse(
            Reason::RateLimited,
            "over the request-rate limit",
            Some(peer),
            now,
        );
        Err(Status::resource_exhausted(format!(
            "request-rate limit of this client exceeded: at most {} requests per second (bursts of {}); \
             slow down, or ask the operator to raise the coordinator's --max-rps / --max-burst",
            self.limit.max_rps, self.limit.max_burst
        )))
    }
}

impl tonic::service::Interceptor for PerClientLimit {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        // Every request through the server has its connection's address; one without (an in-process call)
        // has no connection to limit.
        match req.remote_addr() {
            Some(peer) => self.admit(peer.ip(), Instant::now()).map(|()| req),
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

    fn addr(last: u8) -> IpAddr {
        IpAddr::from([127, 0, 0, last])
    }

    #[test]
    fn a_noisy_client_is_refused_and_the_others_are_not() {
        let limit = PerClientLimit::new(LIMIT);
        let t0 = Instant::now();
        let (noisy, quiet) = (addr(1), addr(2));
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
        // Another client has its own bucket.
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
    fn a_new_connection_of_the_same_client_gets_no_fresh_bucket() {
        // Through the interceptor, as tonic calls it: two connections (ports) of one host share a bucket.
        use tonic::service::Interceptor;
        let mut limit = PerClientLimit::new(LIMIT);
        let call = |limit: &mut PerClientLimit, port: u16| {
            let mut req = Request::new(());
            req.extensions_mut()
                .insert(tonic::transport::server::TcpConnectInfo {
                    local_addr: None,
                    remote_addr: Some(std::net::SocketAddr::from(([127, 0, 0, 1], port))),
                });
            limit.call(req).is_ok()
        };
        let passed = (0..5).filter(|_| call(&mut limit, 4000)).count();
        assert_eq!(passed, 5);
        assert!(!call(&mut limit, 4001), "a fresh port got a fresh bucket");
        assert_eq!(limit.tracked(), 1);
    }

    #[test]
    fn idle_buckets_are_dropped_and_busy_ones_kept() {
        let limit = PerClientLimit::new(LIMIT);
        let t0 = Instant::now();
        for last in 0..100 {
            limit.admit(addr(last), t0).unwrap();
        }
        assert_eq!(limit.tracked(), 100);
        // Just before the sweep a busy client drains its bucket, so it is not full when the sweep runs.
        let busy = addr(200);
        let before = t0 + SWEEP_EVERY - Duration::from_millis(1);
        for _ in 0..5 {
            limit.admit(busy, before).unwrap();
        }
        limit.admit(addr(201), t0 + SWEEP_EVERY).unwrap();
        // The 100 idle ones refilled long ago and are gone; the busy one and the new one stay.
        assert_eq!(limit.tracked(), 2);
        assert!(limit.admit(busy, t0 + SWEEP_EVERY).is_err());
    }
}
