//! Checkpoint retention: when a pair completes, a job keeps its newest `schedule.keep_checkpoints` complete
//! pairs and the pair with the best value of the validation metric `schedule.keep_best` (among the pairs
//! whose step was evaluated; the metric of the job's last branch, the unsup one when it trains it), and
//! deletes every other checkpoint at or before its newest pair. Halves newer than the newest pair stay (the
//! other half may be on its way). Each deletion removes the index entry first, durably, then the blob, so an
//! index entry never names a missing blob (a crash in between leaves an unnamed blob, swept at the next
//! start).
//!
//! The newest pair is always kept, and retention runs only when an upload of the current run completes a
//! pair: a paused job's newest pair, the one it resumes from, is never deleted.

use crate::error::CoordError;
use crate::state::Coordinator;
use crate::store::records::{CheckpointPair, CheckpointRecord, EvalRecord, EvalSplit};
use mdd_common::metrics::{DEPTH_METRIC_LOWER_IS_BETTER, DEPTH_METRIC_NAMES};
use mdd_common::spec::{Branch, JobSpec};
use std::collections::BTreeSet;

/// What a job keeps.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    /// Newest complete pairs kept (at least 1).
    pub keep_last: usize,
    /// The validation metric whose best pair is kept too, and whether lower is better.
    pub best: Option<(String, bool)>,
}

/// Whether a lower value of an evaluation metric is better; None for a name that is not a metric.
pub fn lower_is_better(metric: &str) -> Option<bool> {
    DEPTH_METRIC_NAMES
        .into_iter()
        .zip(DEPTH_METRIC_LOWER_IS_BETTER)
        .chain([("ause", true), ("aurg", false)])
        .find(|(n, _)| *n == metric)
        .map(|(_, lower)| lower)
}

impl Policy {
    pub fn of(spec: &JobSpec) -> Policy {
        let s = &spec.schedule;
        Policy {
            keep_last: (s.keep_checkpoints as usize).max(1),
            best: lower_is_better(&s.keep_best).map(|lower| (s.keep_best.clone(), lower)),
        }
    }
}

/// The step of the best evaluated pair among `pairs`: the best value of the policy's metric in the
/// validation evaluations of `branch` at a pair's step (the newest of equal values).
fn best_step(
    pairs: &[CheckpointPair],
    evals: &[EvalRecord],
    branch: Branch,
    policy: &Policy,
) -> Option<u64> {
    let (metric, lower) = policy.best.as_ref()?;
    let steps: BTreeSet<u64> = pairs.iter().map(|p| p.step).collect();
    let mut best: Option<(u64, f64)> = None;
    for e in evals
        .iter()
        .filter(|e| e.branch == branch && e.split == EvalSplit::Val && steps.contains(&e.step))
    {
        let Some(&v) = e.metrics.get(metric) else {
            continue;
        };
        if !v.is_finite() {
            continue;
        }
        let better = match best {
            None => true,
            Some((s, b)) => {
                if v == b {
                    e.step > s
                } else {
                    (v < b) == *lower
                }
            }
        };
        if better {
            best = Some((e.step, v));
        }
    }
    best.map(|(s, _)| s)
}

/// The checkpoints to delete from `records` (one job's index) under `policy`.
pub fn to_delete(
    branches: &[Branch],
    records: &[CheckpointRecord],
    evals: &[EvalRecord],
    policy: &Policy,
) -> Vec<CheckpointRecord> {
    let pairs = CheckpointPair::candidates(branches, records);
    let Some(newest) = pairs.first() else {
        return Vec::new();
    };
    let mut kept: BTreeSet<(u64, u64)> = pairs
        .iter()
        .take(policy.keep_last.max(1))
        .map(|p| (p.step, p.generation))
        .collect();
    let last = *branches.last().expect("a job trains at least one branch");
    if let Some(step) = best_step(&pairs, evals, last, policy) {
        if let Some(p) = pairs.iter().find(|p| p.step == step) {
            kept.insert((p.step, p.generation));
        }
    }
    let kept_ids: BTreeSet<&str> = pairs
        .iter()
        .filter(|p| kept.contains(&(p.step, p.generation)))
        .flat_map(|p| p.checkpoints.iter().map(|c| c.id.as_str()))
        .collect();
    records
        .iter()
        .filter(|r| r.step <= newest.step && !kept_ids.contains(r.id.as_str()))
        .cloned()
        .collect()
}

impl Coordinator {
    /// Apply a job's retention policy to its stored checkpoints (after an upload completed a pair).
    pub fn apply_retention(&self, job_id: &str) -> Result<usize, CoordError> {
        let (branches, spec_toml) = {
            let reg = self.registry();
            let job = reg.job(job_id)?;
            (job.branches(), job.spec_toml.clone())
        };
        let policy = Policy::of(&JobSpec::from_toml(&spec_toml)?);
        let records = self.store.checkpoints(job_id)?;
        let evals = if policy.best.is_some() {
            self.store.evals(job_id)?
        } else {
            Vec::new()
        };
        let doomed = to_delete(branches, &records, &evals, &policy);
        for c in &doomed {
            self.store.delete_checkpoint(&c.id)?;
            self.blobs.remove(&c.file)?;
            tracing::info!(job = %job_id, branch = %c.branch, step = c.step, "checkpoint deleted by the retention policy");
        }
        Ok(doomed.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ck(branch: Branch, step: u64, generation: u64) -> CheckpointRecord {
        CheckpointRecord {
            id: CheckpointRecord::make_id("job-1", branch, step),
            job_id: "job-1".into(),
            branch,
            step,
            generation,
            size_bytes: 10,
            sha256: String::new(),
            file: format!("job-1/{branch}-{step}"),
            at_ms: 0,
        }
    }

    fn val(branch: Branch, step: u64, abs_rel: f64) -> EvalRecord {
        EvalRecord {
            job_id: "job-1".into(),
            branch,
            step,
            split: EvalSplit::Val,
            metrics: [
                ("abs_rel".to_string(), abs_rel),
                ("a1".to_string(), 1.0 - abs_rel),
            ]
            .into(),
            images: 2,
            at_ms: 0,
        }
    }

    fn steps(v: &[CheckpointRecord]) -> Vec<(Branch, u64)> {
        let mut s: Vec<(Branch, u64)> = v.iter().map(|c| (c.branch, c.step)).collect();
        s.sort_by_key(|(b, st)| (*st, b.index()));
        s
    }

    const BOTH: &[Branch] = &[Branch::Sup, Branch::Unsup];

    #[test]
    fn the_newest_pairs_and_the_best_evaluated_one_stay() {
        // Pairs at 2..=10, the sup half of 12 on its way; unsup validations at 4 (0.30), 8 (0.20) and 10 (0.25).
        let mut records = Vec::new();
        for s in [2, 4, 6, 8, 10] {
            records.push(ck(Branch::Sup, s, 1));
            records.push(ck(Branch::Unsup, s, 1));
        }
        records.push(ck(Branch::Sup, 12, 1));
        let evals = [
            val(Branch::Unsup, 4, 0.30),
            val(Branch::Unsup, 8, 0.20),
            val(Branch::Unsup, 10, 0.25),
            // The sup branch's better value does not count: the unsup branch is the job's last.
            val(Branch::Sup, 2, 0.01),
        ];
        let policy = Policy {
            keep_last: 2,
            best: Some(("abs_rel".into(), true)),
        };
        // Kept: 10 and 8 (newest two; 8 is also the best), 12's lone half. Deleted: 2, 4, 6.
        let gone = to_delete(BOTH, &records, &evals, &policy);
        assert_eq!(
            steps(&gone),
            vec![
                (Branch::Sup, 2),
                (Branch::Unsup, 2),
                (Branch::Sup, 4),
                (Branch::Unsup, 4),
                (Branch::Sup, 6),
                (Branch::Unsup, 6)
            ]
        );
        // Keeping one pair: 10, and the best (8).
        let one = Policy {
            keep_last: 1,
            ..policy.clone()
        };
        let gone = to_delete(BOTH, &records, &evals, &one);
        assert!(!gone
            .iter()
            .any(|c| c.step == 8 || c.step == 10 || c.step == 12));
        assert_eq!(gone.len(), 6);
        // Higher is better for a1: 1 − 0.20 at step 8 is still the best.
        let a1 = Policy {
            keep_last: 1,
            best: Some(("a1".into(), false)),
        };
        assert!(!to_delete(BOTH, &records, &evals, &a1)
            .iter()
            .any(|c| c.step == 8));
        // Without a best metric, only the newest pair stays.
        let plain = Policy {
            keep_last: 1,
            best: None,
        };
        assert_eq!(to_delete(BOTH, &records, &evals, &plain).len(), 8);
    }

    #[test]
    fn halves_of_older_runs_go_and_nothing_goes_without_a_pair() {
        // A lone sup half at 6 of run 1 (its unsup half never came), the pair at 8 of run 2.
        let records = vec![
            ck(Branch::Sup, 4, 1),
            ck(Branch::Unsup, 4, 1),
            ck(Branch::Sup, 6, 1),
            ck(Branch::Sup, 8, 2),
            ck(Branch::Unsup, 8, 2),
        ];
        let policy = Policy {
            keep_last: 1,
            best: Some(("abs_rel".into(), true)),
        };
        let gone = to_delete(BOTH, &records, &[], &policy);
        assert_eq!(
            steps(&gone),
            vec![(Branch::Sup, 4), (Branch::Unsup, 4), (Branch::Sup, 6)]
        );
        // No complete pair yet: nothing is deleted.
        assert!(to_delete(BOTH, &records[2..4], &[], &policy).is_empty());
        // A single-branch job pairs with itself; its own branch's evaluations choose the best.
        let sup: Vec<CheckpointRecord> = [2, 4, 6].map(|s| ck(Branch::Sup, s, 1)).into();
        let gone = to_delete(&[Branch::Sup], &sup, &[val(Branch::Sup, 2, 0.1)], &policy);
        assert_eq!(steps(&gone), vec![(Branch::Sup, 4)]);
    }

    #[test]
    fn metric_directions() {
        assert_eq!(lower_is_better("abs_rel"), Some(true));
        assert_eq!(lower_is_better("a3"), Some(false));
        assert_eq!(lower_is_better("ause"), Some(true));
        assert_eq!(lower_is_better("aurg"), Some(false));
        assert_eq!(lower_is_better(""), None);
    }
}
