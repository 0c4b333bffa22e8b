//! What the coordinator keeps in memory for the dashboard: each job's latest exchanged pair of predictions
//! and each branch's latest input thumbnail and own prediction preview. Nothing here is persisted.

use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::Branch;
use std::collections::HashMap;
use std::sync::Mutex;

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

#[derive(Default)]
pub struct LiveView {
    pairs: Mutex<HashMap<String, LatestPair>>,
    thumbnails: Mutex<HashMap<(String, Branch), Thumbnail>>,
    previews: Mutex<HashMap<(String, Branch), Preview>>,
}

impl LiveView {
    pub fn set_pair(&self, job_id: &str, pair: LatestPair) {
        self.pairs
            .lock()
            .expect("live view lock")
            .insert(job_id.to_string(), pair);
    }

    pub fn latest_pair(&self, job_id: &str) -> Option<LatestPair> {
        self.pairs
            .lock()
            .expect("live view lock")
            .get(job_id)
            .cloned()
    }

    pub fn set_thumbnail(&self, job_id: &str, branch: Branch, thumbnail: Thumbnail) {
        self.thumbnails
            .lock()
            .expect("live view lock")
            .insert((job_id.to_string(), branch), thumbnail);
    }

    pub fn thumbnail(&self, job_id: &str, branch: Branch) -> Option<Thumbnail> {
        self.thumbnails
            .lock()
            .expect("live view lock")
            .get(&(job_id.to_string(), branch))
            .cloned()
    }

    pub fn set_preview(&self, job_id: &str, branch: Branch, preview: Preview) {
        self.previews
            .lock()
            .expect("live view lock")
            .insert((job_id.to_string(), branch), preview);
    }

    pub fn preview(&self, job_id: &str, branch: Branch) -> Option<Preview> {
        self.previews
            .lock()
            .expect("live view lock")
            .get(&(job_id.to_string(), branch))
            .cloned()
    }
}
