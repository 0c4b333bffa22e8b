//! Recent metric points of each (job, branch), in memory: the latest point (its losses, learning rate and step
//! time for `/metrics`) and the training speed in steps per second (for ETAs and the workers table), measured
//! on the wall clock between the reports of the current run.

use crate::store::records::MetricRecord;
use mdd_common::spec::Branch;
use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;

/// Points kept per (job, branch) for the speed estimate.
const WINDOW: usize = 32;

struct Track {
    latest: MetricRecord,
    /// (reported at ms, step) of the newest points of `latest.generation`, oldest first.
    recent: VecDeque<(i64, u64)>,
}

#[derive(Default)]
pub struct ProgressTracker {
    tracks: Mutex<HashMap<(String, Branch), Track>>,
}

impl ProgressTracker {
    /// Take in one reported point. A point of a newer run starts the speed window again; points of older runs
    /// and repeats of steps already seen are ignored.
    pub fn observe(&self, m: &MetricRecord) {
        let mut tracks = self.tracks.lock().expect("progress lock");
        let key = (m.job_id.clone(), m.branch);
        match tracks.get_mut(&key) {
            Some(t) if m.generation < t.latest.generation => {}
            Some(t) if m.generation == t.latest.generation && m.step <= t.latest.step => {}
            Some(t) => {
                if m.generation > t.latest.generation {
                    t.recent.clear();
                }
                t.recent.push_back((m.at_ms, m.step));
                while t.recent.len() > WINDOW {
                    t.recent.pop_front();
                }
                t.latest = m.clone();
            }
            None => {
                tracks.insert(
                    key,
                    Track {
                        latest: m.clone(),
                        recent: VecDeque::from([(m.at_ms, m.step)]),
                    },
                );
            }
        }
    }

    /// The newest point of a job's branch.
    pub fn latest(&self, job_id: &str, branch: Branch) -> Option<MetricRecord> {
        self.tracks
            .lock()
            .expect("progress lock")
            .get(&(job_id.to_string(), branch))
            .map(|t| t.latest.clone())
    }

    /// The newest point of every (job, branch), ordered by job then branch.
    pub fn all_latest(&self) -> Vec<MetricRecord> {
        let mut out: Vec<MetricRecord> = self
            .tracks
            .lock()
            .expect("progress lock")
            .values()
            .map(|t| t.latest.clone())
            .collect();
        out.sort_by(|a, b| (&a.job_id, a.branch.index()).cmp(&(&b.job_id, b.branch.index())));
        out
    }

    /// Steps per second over the window of the current run; `None` with fewer than two points or no time
    /// between them.
    pub fn steps_per_second(&self, job_id: &str, branch: Branch) -> Option<f64> {
        let tracks = self.tracks.lock().expect("progress lock");
        let t = tracks.get(&(job_id.to_string(), branch))?;
        let (&(t0, s0), &(t1, s1)) = (t.recent.front()?, t.recent.back()?);
        let dt = (t1 - t0) as f64 / 1e3;
        (s1 > s0 && dt > 0.0).then(|| (s1 - s0) as f64 / dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn point(step: u64, generation: u64, at_ms: i64) -> MetricRecord {
        MetricRecord {
            job_id: "job-1".into(),
            branch: Branch::Unsup,
            step,
            generation,
            losses: BTreeMap::from([("total".to_string(), step as f64)]),
            lr: 1e-4,
            step_ms: 100.0,
            exchange_ms: 5.0,
            data_wait_ms: 2.0,
            non_finite: false,
            at_ms,
        }
    }

    #[test]
    fn speed_is_steps_over_wall_clock_of_the_current_run() {
        let p = ProgressTracker::default();
        p.observe(&point(0, 1, 1_000));
        assert_eq!(p.steps_per_second("job-1", Branch::Unsup), None);
        // Steps 0 → 10 in 4 s: 2.5 steps/s.
        p.observe(&point(5, 1, 3_000));
        p.observe(&point(10, 1, 5_000));
        assert_eq!(p.steps_per_second("job-1", Branch::Unsup), Some(2.5));
        // A repeat and an older run change nothing.
        p.observe(&point(10, 1, 9_000));
        p.observe(&point(40, 0, 9_000));
        assert_eq!(p.latest("job-1", Branch::Unsup).unwrap().step, 10);
        // A resume (generation 2) from step 4 starts the window again.
        p.observe(&point(4, 2, 60_000));
        assert_eq!(p.steps_per_second("job-1", Branch::Unsup), None);
        p.observe(&point(6, 2, 61_000));
        assert_eq!(p.steps_per_second("job-1", Branch::Unsup), Some(2.0));
        assert_eq!(p.all_latest().len(), 1);
        assert_eq!(p.steps_per_second("job-1", Branch::Sup), None);
    }

    #[test]
    fn the_window_keeps_the_newest_points() {
        let p = ProgressTracker::default();
        // One step per second for 40 s, then 10 steps in the last second: the window (32 points) sees the
        // last 31 s: 40 steps in 31 s.
        for i in 0..40 {
            p.observe(&point(i, 1, i as i64 * 1000));
        }
        p.observe(&point(49, 1, 40_000));
        let v = p.steps_per_second("job-1", Branch::Unsup).unwrap();
        assert!((v - 40.0 / 31.0).abs() < 1e-12, "{v}");
    }
}
