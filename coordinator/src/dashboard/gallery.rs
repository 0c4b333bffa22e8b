//! Sample rows over training, in memory: per job the latest row and at most [`ROWS_PER_JOB`] rows spread over
//! the job's steps (the live convergence figure). Rows are due every `stride` steps, where the stride spreads
//! the capacity over the job's planned steps; the last step is always kept; when more rows arrive than fit,
//! every other one goes and the stride doubles. At most [`JOBS`] jobs keep galleries, holding at most
//! [`BUDGET_BYTES`] of pictures in all (the least recently updated jobs are dropped first); the store keeps
//! the rows across restarts (`gallery_store.rs`).

use super::sample_row::SampleRow;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

pub const ROWS_PER_JOB: usize = 12;
pub const JOBS: usize = 64;
/// Bytes of pictures all galleries hold at most.
pub const BUDGET_BYTES: usize = 256 << 20;

fn row_bytes(row: &SampleRow) -> usize {
    row.images.iter().map(|(_, p)| p.png.len()).sum()
}

/// One job's rows.
#[derive(Clone, Debug)]
pub struct Gallery {
    latest: Option<Arc<SampleRow>>,
    kept: Vec<Arc<SampleRow>>,
    stride: u64,
    steps_total: u64,
    capacity: usize,
}

impl Gallery {
    pub fn new(steps_total: u64, capacity: usize) -> Gallery {
        let capacity = capacity.max(2);
        let span = steps_total.saturating_sub(1);
        Gallery {
            latest: None,
            kept: Vec::new(),
            stride: span.div_ceil(capacity as u64 - 1).max(1),
            steps_total,
            capacity,
        }
    }

    /// Take a new row: it becomes the latest, and joins the kept rows when due. A row of a step at or before
    /// kept ones (a resumed run repeating steps) replaces them.
    pub fn offer(&mut self, row: Arc<SampleRow>) {
        self.kept.retain(|r| r.step < row.step);
        let last = row.step + 1 >= self.steps_total;
        let due = match self.kept.last() {
            None => true,
            Some(prev) => row.step >= prev.step + self.stride,
        };
        if due || last {
            self.kept.push(row.clone());
        }
        while self.kept.len() > self.capacity {
            let newest = self.kept.last().cloned();
            let mut i = 0;
            self.kept.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            if let Some(newest) = newest {
                if self.kept.last().map(|r| r.step) != Some(newest.step) {
                    if self.kept.len() == self.capacity {
                        self.kept.pop();
                    }
                    self.kept.push(newest);
                }
            }
            self.stride *= 2;
        }
        self.latest = Some(row);
    }

    pub fn latest(&self) -> Option<&Arc<SampleRow>> {
        self.latest.as_ref()
    }

    /// Kept rows, oldest first.
    pub fn rows(&self) -> &[Arc<SampleRow>] {
        &self.kept
    }

    /// Bytes of the pictures this gallery holds (the latest row counted once when it is also kept).
    pub fn bytes(&self) -> usize {
        let kept: usize = self.kept.iter().map(|r| row_bytes(r)).sum();
        let latest = self
            .latest
            .as_ref()
            .filter(|l| !self.kept.iter().any(|k| Arc::ptr_eq(k, l)))
            .map_or(0, |l| row_bytes(l));
        kept + latest
    }

    /// The latest row or a kept one of `step`.
    pub fn row(&self, step: u64) -> Option<&Arc<SampleRow>> {
        self.latest
            .iter()
            .chain(self.kept.iter())
            .find(|r| r.step == step)
    }
}

struct Entry {
    gallery: Gallery,
    touched: u64,
}

/// Every job's gallery.
pub struct Galleries {
    inner: Mutex<(HashMap<String, Entry>, u64)>,
    budget: usize,
}

impl Default for Galleries {
    fn default() -> Galleries {
        Galleries::with_budget(BUDGET_BYTES)
    }
}

impl Galleries {
    /// Galleries holding at most `budget` bytes of pictures in all.
    pub fn with_budget(budget: usize) -> Galleries {
        Galleries {
            inner: Mutex::new((HashMap::new(), 0)),
            budget,
        }
    }

    /// Add a row to a job's gallery (made for `steps_total` planned steps when new).
    pub fn offer(&self, job_id: &str, steps_total: u64, row: SampleRow) {
        let mut guard = self.inner.lock().expect("gallery lock");
        let (map, clock) = &mut *guard;
        *clock += 1;
        let now = *clock;
        if !map.contains_key(job_id) && map.len() >= JOBS {
            if let Some(oldest) = map
                .iter()
                .min_by_key(|(_, e)| e.touched)
                .map(|(k, _)| k.clone())
            {
                map.remove(&oldest);
            }
        }
        let entry = map.entry(job_id.to_string()).or_insert_with(|| Entry {
            gallery: Gallery::new(steps_total, ROWS_PER_JOB),
            touched: now,
        });
        entry.touched = now;
        entry.gallery.offer(Arc::new(row));
        // Over the budget: the stalest other jobs go first; the job just updated keeps its gallery.
        while map.values().map(|e| e.gallery.bytes()).sum::<usize>() > self.budget {
            let Some(oldest) = map
                .iter()
                .filter(|(k, _)| k.as_str() != job_id)
                .min_by_key(|(_, e)| e.touched)
                .map(|(k, _)| k.clone())
            else {
                break;
            };
            map.remove(&oldest);
        }
    }

    /// Bytes of pictures held in all.
    pub fn bytes(&self) -> usize {
        self.inner
            .lock()
            .expect("gallery lock")
            .0
            .values()
            .map(|e| e.gallery.bytes())
            .sum()
    }

    /// Forget a job's gallery (the job was deleted).
    pub fn remove(&self, job_id: &str) {
        self.inner.lock().expect("gallery lock").0.remove(job_id);
    }

    /// A copy of a job's gallery (rows are shared, not copied).
    pub fn get(&self, job_id: &str) -> Option<Gallery> {
        self.inner
            .lock()
            .expect("gallery lock")
            .0
            .get(job_id)
            .map(|e| e.gallery.clone())
    }

    /// (generation, step) of a job's latest row.
    pub fn latest_key(&self, job_id: &str) -> Option<(u64, u64)> {
        self.inner
            .lock()
            .expect("gallery lock")
            .0
            .get(job_id)
            .and_then(|e| e.gallery.latest().map(|r| (r.generation, r.step)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64) -> SampleRow {
        SampleRow {
            step,
            generation: 1,
            sample_id: String::new(),
            at_ms: 0,
            images: vec![],
            input_step: None,
        }
    }

    fn steps(g: &Gallery) -> Vec<u64> {
        g.rows().iter().map(|r| r.step).collect()
    }

    #[test]
    fn a_short_job_keeps_every_row() {
        let mut g = Gallery::new(8, 12);
        for s in 0..8 {
            g.offer(Arc::new(row(s)));
        }
        assert_eq!(steps(&g), (0..8).collect::<Vec<_>>());
        assert_eq!(g.latest().unwrap().step, 7);
    }

    #[test]
    fn rows_spread_over_the_planned_steps_and_the_last_step_is_kept() {
        // 100 steps, capacity 5: stride ceil(99 / 4) = 25; rows reported every 10 steps and at step 99.
        let mut g = Gallery::new(100, 5);
        for s in (0..100).step_by(10).chain([99]) {
            g.offer(Arc::new(row(s)));
        }
        assert_eq!(steps(&g), vec![0, 30, 60, 90, 99]);
        assert_eq!(g.row(60).unwrap().step, 60);
        assert!(g.row(10).is_none());
    }

    #[test]
    fn overflowing_rows_are_thinned_and_the_newest_stays() {
        // Planned for 10 steps but reported for 20 (a longer run than planned): capacity 4.
        let mut g = Gallery::new(10, 4);
        for s in 0..20 {
            g.offer(Arc::new(row(s)));
            assert!(g.rows().len() <= 4, "{:?}", steps(&g));
        }
        let kept = steps(&g);
        assert_eq!(kept.first(), Some(&0));
        assert!(kept.windows(2).all(|w| w[0] < w[1]), "{kept:?}");
        assert_eq!(g.latest().unwrap().step, 19);
    }

    #[test]
    fn a_resumed_run_replaces_the_rows_it_repeats() {
        let mut g = Gallery::new(8, 12);
        for s in 0..6 {
            g.offer(Arc::new(row(s)));
        }
        g.offer(Arc::new(row(3)));
        assert_eq!(steps(&g), vec![0, 1, 2, 3]);
    }

    fn row_of(step: u64, bytes: usize) -> SampleRow {
        let picture = super::super::images::Picture {
            png: vec![0u8; bytes].into(),
            width: 1,
            height: 1,
        };
        SampleRow {
            images: vec![(super::super::sample_row::ImageKind::Input, picture)],
            ..row(step)
        }
    }

    #[test]
    fn the_galleries_stay_within_their_byte_budget() {
        // A budget of 10 rows of 100 bytes: three jobs offering 6 rows each keep at most 10 rows in all, the
        // most recently updated job's first.
        let all = Galleries::with_budget(1000);
        for j in 0..3 {
            for s in 0..6 {
                all.offer(&format!("job-{j}"), 6, row_of(s, 100));
                assert!(all.bytes() <= 1000, "{}", all.bytes());
            }
        }
        assert!(all.get("job-0").is_none());
        assert_eq!(all.get("job-2").unwrap().rows().len(), 6);
        assert_eq!(all.get("job-2").unwrap().bytes(), 600);
        all.remove("job-2");
        assert!(all.bytes() <= 400);
        // One job alone over the budget keeps its gallery (its rows are bounded by ROWS_PER_JOB).
        all.offer("big", 6, row_of(0, 5000));
        assert_eq!(all.bytes(), 5000);
    }

    #[test]
    fn the_least_recently_updated_job_is_dropped_beyond_the_bound() {
        let all = Galleries::default();
        for j in 0..=JOBS {
            all.offer(&format!("job-{j}"), 10, row(1));
            if j == 0 {
                // job-0 stays fresh
                continue;
            }
            all.offer("job-0", 10, row(j as u64 + 1));
        }
        assert!(all.get("job-0").is_some());
        assert!(all.get("job-1").is_none());
        assert!(all.get(&format!("job-{JOBS}")).is_some());
        assert_eq!(all.latest_key("job-0"), Some((1, JOBS as u64 + 1)));
    }
}
