//! A latency histogram with fixed bucket bounds, in the shape Prometheus exposes (cumulative buckets, sum,
//! count). The coordinator's rendezvous observes every exchange's wait into one; `/metrics` prints it.

use std::sync::Mutex;
use std::time::Duration;

/// Counts of observations per bucket (`value ≤ bound`), their sum and their number.
pub struct Histogram {
    bounds: Vec<f64>,
    state: Mutex<Counts>,
}

#[derive(Clone)]
struct Counts {
    /// Per bucket, not cumulative; one more than `bounds` (the +Inf bucket).
    per_bucket: Vec<u64>,
    sum: f64,
    count: u64,
}

/// A histogram as it stood at one moment.
#[derive(Clone, Debug, PartialEq)]
pub struct HistogramSnapshot {
    /// (upper bound, observations ≤ bound), ascending, cumulative; the last bound is +∞.
    pub buckets: Vec<(f64, u64)>,
    pub sum: f64,
    pub count: u64,
}

impl Histogram {
    /// Buckets with these upper bounds (finite, strictly increasing; +∞ is added).
    pub fn new(bounds: Vec<f64>) -> Histogram {
        assert!(
            bounds.iter().all(|b| b.is_finite()) && bounds.windows(2).all(|w| w[0] < w[1]),
            "histogram bounds must be finite and strictly increasing: {bounds:?}"
        );
        let n = bounds.len() + 1;
        Histogram {
            bounds,
            state: Mutex::new(Counts {
                per_bucket: vec![0; n],
                sum: 0.0,
                count: 0,
            }),
        }
    }

    /// Bounds in seconds for exchange waits: 1 ms to about 2 min, doubling.
    pub fn for_exchange_seconds() -> Histogram {
        Histogram::new((0..18).map(|i| 0.001 * f64::from(1u32 << i)).collect())
    }

    /// Add one observation in seconds (a non-finite or negative value counts as 0).
    pub fn observe(&self, seconds: f64) {
        let v = if seconds.is_finite() && seconds > 0.0 {
            seconds
        } else {
            0.0
        };
        let i = self.bounds.partition_point(|b| *b < v);
        let mut s = self.state.lock().expect("histogram lock");
        s.per_bucket[i] += 1;
        s.sum += v;
        s.count += 1;
    }

    pub fn observe_duration(&self, d: Duration) {
        self.observe(d.as_secs_f64());
    }

    pub fn snapshot(&self) -> HistogramSnapshot {
        let s = self.state.lock().expect("histogram lock").clone();
        let mut running = 0;
        let buckets = self
            .bounds
            .iter()
            .copied()
            .chain(std::iter::once(f64::INFINITY))
            .zip(s.per_bucket)
            .map(|(le, n)| {
                running += n;
                (le, running)
            })
            .collect();
        HistogramSnapshot {
            buckets,
            sum: s.sum,
            count: s.count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_cumulative_and_bounds_inclusive() {
        let h = Histogram::new(vec![0.1, 1.0]);
        for v in [0.05, 0.1, 0.5, 3.0, -1.0] {
            h.observe(v);
        }
        let s = h.snapshot();
        // ≤ 0.1: 0.05, 0.1 and the negative (as 0); ≤ 1: also 0.5; +Inf: also 3.
        assert_eq!(s.buckets, vec![(0.1, 3), (1.0, 4), (f64::INFINITY, 5)]);
        assert_eq!(s.count, 5);
        assert!((s.sum - 3.65).abs() < 1e-12, "{}", s.sum);
    }

    #[test]
    fn exchange_bounds_double_from_a_millisecond() {
        let s = Histogram::for_exchange_seconds().snapshot();
        assert_eq!(s.buckets.len(), 19);
        assert_eq!(s.buckets[0].0, 0.001);
        assert_eq!(s.buckets[10].0, 1.024);
        assert!(s.buckets.iter().all(|(_, n)| *n == 0));
    }
}
