//! What the coordinator keeps in memory for the dashboard: each job's latest exchanged pair of predictions
//! (its first sample only) and each branch's latest input thumbnail and own prediction preview. Nothing here
//! is persisted. The whole view holds at most a byte budget: when an update goes over it, the jobs updated
//! least recently are dropped first (the one just updated stays).

use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::Branch;
use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

/// Default byte budget of the live view.
pub const LIVE_BUDGET_BYTES: usize = 256 << 20;

/// Both branches' maps of the newest completed exchange of a job.
#[derive(Clone, Debug)]
pub struct LatestPair {
    pub step: u64,
    pub generation: u64,
    pub sup: CheckedPrediction,
    pub unsup: CheckedPrediction,
    pub at_ms: i64,
}

/// A small PNG of a branch's input, sent with its metrics.
#[derive(Clone, Debug)]
pub struct Thumbnail {
    pub step: u64,
    pub png: bytes::Bytes,
    pub at_ms: i64,
}

/// A branch's own maps of one sample, sent with its metrics.
#[derive(Clone, Debug)]
pub struct Preview {
    pub maps: CheckedPrediction,
    pub at_ms: i64,
}

fn maps_bytes(p: &CheckedPrediction) -> usize {
    p.depth().len() + p.log_sigma().len()
}

#[derive(Default)]
struct JobLive {
    pair: Option<LatestPair>,
    thumbnails: HashMap<Branch, Thumbnail>,
    previews: HashMap<Branch, Preview>,
    touched: u64,
}

impl JobLive {
    fn bytes(&self) -> usize {
        self.pair
            .as_ref()
            .map_or(0, |p| maps_bytes(&p.sup) + maps_bytes(&p.unsup))
            + self.thumbnails.values().map(|t| t.png.len()).sum::<usize>()
            + self
                .previews
                .values()
                .map(|p| maps_bytes(&p.maps))
                .sum::<usize>()
    }
}

#[derive(Default)]
struct Inner {
    jobs: HashMap<String, JobLive>,
    clock: u64,
}

pub struct LiveView {
    inner: Mutex<Inner>,
    budget: usize,
}

impl Default for LiveView {
    fn default() -> LiveView {
        LiveView::with_budget(LIVE_BUDGET_BYTES)
    }
}

impl LiveView {
    pub fn with_budget(budget: usize) -> LiveView {
        LiveView {
            inner: Mutex::new(Inner::default()),
            budget,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().expect("live view lock")
    }

    /// Change a job's entry, then drop the least recently updated other jobs while over the budget.
    fn update(&self, job_id: &str, f: impl FnOnce(&mut JobLive)) {
        let mut inner = self.lock();
        inner.clock += 1;
        let now = inner.clock;
        let entry = inner.jobs.entry(job_id.to_string()).or_default();
        f(entry);
        entry.touched = now;
        loop {
            let total: usize = inner.jobs.values().map(JobLive::bytes).sum();
            if total <= self.budget {
                break;
            }
            let oldest = inner
                .jobs
                .iter()
                .filter(|(id, _)| id.as_str() != job_id)
                .min_by_key(|(_, e)| e.touched)
                .map(|(id, _)| id.clone());
            match oldest {
                Some(id) => {
                    inner.jobs.remove(&id);
                }
                None => break,
            }
        }
    }

    /// Bytes of maps and thumbnails held now.
    pub fn bytes(&self) -> usize {
        self.lock().jobs.values().map(JobLive::bytes).sum()
    }

    /// Forget a job (deleted).
    pub fn remove_job(&self, job_id: &str) {
        self.lock().jobs.remove(job_id);
    }

    pub fn set_pair(&self, job_id: &str, pair: LatestPair) {
        self.update(job_id, |e| e.pair = Some(pair));
    }

    pub fn latest_pair(&self, job_id: &str) -> Option<LatestPair> {
        self.lock().jobs.get(job_id).and_then(|e| e.pair.clone())
    }

    pub fn set_thumbnail(&self, job_id: &str, branch: Branch, thumbnail: Thumbnail) {
        self.update(job_id, |e| {
            e.thumbnails.insert(branch, thumbnail);
        });
    }

    pub fn thumbnail(&self, job_id: &str, branch: Branch) -> Option<Thumbnail> {
        self.lock()
            .jobs
            .get(job_id)
            .and_then(|e| e.thumbnails.get(&branch).cloned())
    }

    pub fn set_preview(&self, job_id: &str, branch: Branch, preview: Preview) {
        self.update(job_id, |e| {
            e.previews.insert(branch, preview);
        });
    }

    pub fn preview(&self, job_id: &str, branch: Branch) -> Option<Preview> {
        self.lock()
            .jobs
            .get(job_id)
            .and_then(|e| e.previews.get(&branch).cloned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mdd_api::codec::encode_f16;
    use mdd_api::pb;

    fn maps(step: u64, h: u32, w: u32) -> CheckedPrediction {
        let n = (h * w) as usize;
        CheckedPrediction::check(pb::Prediction {
            step,
            sample_ids: vec!["s".into()],
            batch: 1,
            height: h,
            width: w,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&vec![2.0; n]),
            log_sigma: encode_f16(&vec![0.0; n]),
            signal: Default::default(),
        })
        .unwrap()
    }

    #[test]
    fn the_view_stays_within_its_budget_dropping_the_stalest_jobs() {
        // Each preview: 8 × 8 × 2 maps × 2 bytes = 256 bytes; budget 1000 bytes = 3 previews.
        let live = LiveView::with_budget(1000);
        for j in 0..5 {
            live.set_preview(
                &format!("job-{j}"),
                Branch::Sup,
                Preview {
                    maps: maps(j, 8, 8),
                    at_ms: 0,
                },
            );
            assert!(live.bytes() <= 1000, "{}", live.bytes());
        }
        assert!(live.preview("job-0", Branch::Sup).is_none());
        assert!(live.preview("job-1", Branch::Sup).is_none());
        assert!(live.preview("job-4", Branch::Sup).is_some());
        // Updating job-2 makes it the freshest and goes over the budget: job-3 is the stalest and goes.
        live.set_thumbnail(
            "job-2",
            Branch::Unsup,
            Thumbnail {
                step: 1,
                png: vec![0u8; 300].into(),
                at_ms: 0,
            },
        );
        assert!(live.preview("job-2", Branch::Sup).is_some());
        assert!(live.preview("job-3", Branch::Sup).is_none());
        assert_eq!(live.bytes(), 256 * 2 + 300);
        live.remove_job("job-2");
        assert_eq!(live.bytes(), 256);
        // A single job larger than the budget keeps its newest entry.
        live.set_preview(
            "big",
            Branch::Sup,
            Preview {
                maps: maps(1, 32, 32),
                at_ms: 0,
            },
        );
        assert!(live.preview("big", Branch::Sup).is_some());
        assert!(live.preview("job-4", Branch::Sup).is_none());
    }
}
