//! What the coordinator persists: jobs, workers, metrics history, evaluations and the checkpoint index.
//!
//! Records are plain serde structs stored as JSON by a [`crate::store::Store`]; they hold no live state
//! (connections, timers), so any store can keep them and a dashboard can read them.

use crate::sweep::spec::SweepMember;
use mdd_common::spec::{Branch, JobKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Where a job is in its life.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waiting for idle workers of every branch it needs.
    Queued,
    /// Every branch has a worker.
    Running,
    /// A worker stopped heartbeating; waiting for a replacement.
    Paused,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    /// No further work will happen.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
    /// Waiting for the scheduler to give it workers.
    pub fn is_waiting(self) -> bool {
        matches!(self, JobState::Queued | JobState::Paused)
    }
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Paused => "paused",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

/// One value per branch (either may be absent).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct PerBranch<T> {
    pub sup: Option<T>,
    pub unsup: Option<T>,
}

impl<T> Default for PerBranch<T> {
    fn default() -> Self {
        PerBranch {
            sup: None,
            unsup: None,
        }
    }
}

impl<T> PerBranch<T> {
    pub fn get(&self, b: Branch) -> Option<&T> {
        match b {
            Branch::Sup => self.sup.as_ref(),
            Branch::Unsup => self.unsup.as_ref(),
        }
    }
    pub fn slot(&mut self, b: Branch) -> &mut Option<T> {
        match b {
            Branch::Sup => &mut self.sup,
            Branch::Unsup => &mut self.unsup,
        }
    }
    pub fn set(&mut self, b: Branch, v: T) {
        *self.slot(b) = Some(v);
    }
    /// The present values, sup first.
    pub fn iter(&self) -> impl Iterator<Item = (Branch, &T)> {
        [
            (Branch::Sup, self.sup.as_ref()),
            (Branch::Unsup, self.unsup.as_ref()),
        ]
        .into_iter()
        .filter_map(|(b, v)| v.map(|v| (b, v)))
    }
}

/// One start (or resume) of a job on a set of workers.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct RunRecord {
    pub generation: u64,
    pub start_step: u64,
    pub started_ms: i64,
    /// Worker per branch.
    pub workers: PerBranch<String>,
    /// Why it started.
    pub reason: String,
}

/// How far one branch got.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct BranchProgress {
    /// Steps completed (as last reported).
    pub step: u64,
    /// The branch finished every step of the current run.
    pub finished: bool,
}

/// A submitted job and everything the coordinator knows about its course.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct JobRecord {
    pub id: String,
    pub name: String,
    pub kind: JobKind,
    /// The spec exactly as the workers get it (normalised TOML with every default filled in).
    pub spec_toml: String,
    pub steps_total: u64,
    pub state: JobState,
    /// Why it failed, was paused or cancelled; empty otherwise.
    pub message: String,
    pub created_ms: i64,
    pub updated_ms: i64,
    /// The newest run's generation (0 = never started).
    pub generation: u64,
    pub runs: Vec<RunRecord>,
    /// Successful prediction exchanges, over all runs.
    pub exchanges: u64,
    pub progress: PerBranch<BranchProgress>,
    /// Newest validation evaluation per branch.
    pub last_val: PerBranch<EvalRecord>,
    /// The final test evaluation per branch.
    pub test: PerBranch<EvalRecord>,
    /// The sweep, row and seed this job was queued by; `None` for a job submitted alone.
    #[serde(default)]
    pub sweep: Option<SweepMember>,
}

impl JobRecord {
    /// The branches this job trains.
    pub fn branches(&self) -> &'static [Branch] {
        self.kind.branches()
    }
}

/// A registered worker.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct WorkerRecord {
    pub id: String,
    pub branch: Branch,
    pub device: String,
    pub version: String,
    pub hostname: String,
    pub threads: u32,
    pub registered_ms: i64,
    /// Last heartbeat seen when the record was written.
    pub last_seen_ms: i64,
    /// It stopped heartbeating for longer than the timeout.
    pub lost: bool,
}

/// Scalars of one training step of one branch.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct MetricRecord {
    pub job_id: String,
    pub branch: Branch,
    pub step: u64,
    pub generation: u64,
    pub losses: BTreeMap<String, f64>,
    pub lr: f64,
    pub step_ms: f64,
    pub exchange_ms: f64,
    /// Time the step waited for its batch (absent in records stored before it was reported).
    #[serde(default)]
    pub data_wait_ms: f64,
    pub non_finite: bool,
    pub at_ms: i64,
}

/// Which list an evaluation ran on.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum EvalSplit {
    Val,
    Test,
}

impl EvalSplit {
    pub fn as_str(self) -> &'static str {
        match self {
            EvalSplit::Val => "val",
            EvalSplit::Test => "test",
        }
    }
}

impl std::str::FromStr for EvalSplit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "val" => Ok(EvalSplit::Val),
            "test" => Ok(EvalSplit::Test),
            other => Err(format!(
                "unknown evaluation split '{other}': expected 'val' or 'test'"
            )),
        }
    }
}

/// An evaluation of one branch.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct EvalRecord {
    pub job_id: String,
    pub branch: Branch,
    /// Steps completed when it ran.
    pub step: u64,
    pub split: EvalSplit,
    pub metrics: BTreeMap<String, f64>,
    pub images: u32,
    pub at_ms: i64,
}

/// A stored checkpoint blob of one branch.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct CheckpointRecord {
    /// `JOB/BRANCH/STEP` with the step zero-padded, so ids sort by step.
    pub id: String,
    pub job_id: String,
    pub branch: Branch,
    /// Steps completed when it was saved: the step a trainer that loads it runs next.
    pub step: u64,
    pub generation: u64,
    pub size_bytes: u64,
    /// Hex SHA-256 of the blob.
    pub sha256: String,
    /// File name inside the blob directory.
    pub file: String,
    pub at_ms: i64,
}

impl CheckpointRecord {
    pub fn make_id(job_id: &str, branch: Branch, step: u64) -> String {
        format!("{job_id}/{}/{step:020}", branch.as_str())
    }
}

/// Checkpoints of every branch of a job at one step of one run: the unit of resume.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointPair {
    pub step: u64,
    pub generation: u64,
    /// One per branch of the job, in branch order.
    pub checkpoints: Vec<CheckpointRecord>,
}

impl CheckpointPair {
    /// The newest step at which every branch has a checkpoint of the same run, among `records` (any order).
    /// Candidates come newest first; the caller verifies the blobs and moves on when one fails.
    pub fn candidates(branches: &[Branch], records: &[CheckpointRecord]) -> Vec<CheckpointPair> {
        let mut by_step: BTreeMap<(u64, u64), Vec<&CheckpointRecord>> = BTreeMap::new();
        for r in records {
            by_step.entry((r.step, r.generation)).or_default().push(r);
        }
        let mut out = Vec::new();
        for ((step, generation), recs) in by_step.into_iter().rev() {
            let picked: Option<Vec<CheckpointRecord>> = branches
                .iter()
                .map(|b| recs.iter().find(|r| r.branch == *b).map(|r| (*r).clone()))
                .collect();
            if let Some(checkpoints) = picked {
                out.push(CheckpointPair {
                    step,
                    generation,
                    checkpoints,
                });
            }
        }
        out
    }
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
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
            size_bytes: 1,
            sha256: String::new(),
            file: String::new(),
            at_ms: 0,
        }
    }

    #[test]
    fn pairs_need_every_branch_at_one_step_of_one_run() {
        let both = [Branch::Sup, Branch::Unsup];
        let records = vec![
            ck(Branch::Sup, 2, 1),
            ck(Branch::Unsup, 2, 1),
            ck(Branch::Sup, 4, 1),
            // the unsup half of step 4 was never stored; step 6 mixes two runs
            ck(Branch::Sup, 6, 1),
            ck(Branch::Unsup, 6, 2),
        ];
        let pairs = CheckpointPair::candidates(&both, &records);
        assert_eq!(pairs.len(), 1);
        assert_eq!((pairs[0].step, pairs[0].generation), (2, 1));
        assert_eq!(pairs[0].checkpoints[0].branch, Branch::Sup);
        assert_eq!(pairs[0].checkpoints[1].branch, Branch::Unsup);
        // a single-branch job pairs with itself, newest first
        let sup = CheckpointPair::candidates(&[Branch::Sup], &records);
        let steps: Vec<u64> = sup.iter().map(|p| p.step).collect();
        assert_eq!(steps, vec![6, 4, 2]);
    }

    #[test]
    fn checkpoint_ids_sort_by_step() {
        let a = CheckpointRecord::make_id("job-1", Branch::Sup, 9);
        let b = CheckpointRecord::make_id("job-1", Branch::Sup, 10);
        assert!(a < b, "{a} {b}");
    }
}
