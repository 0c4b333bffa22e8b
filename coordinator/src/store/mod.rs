//! The coordinator's storage: a small trait over records, so that the sled store could be replaced by a
//! maintained one (redb) without touching its callers.

pub mod blobs;
pub mod fault_hook;
pub mod records;
pub mod sample_rows;
pub mod sled_store;

use crate::store::records::{CheckpointRecord, EvalRecord, JobRecord, MetricRecord, WorkerRecord};
use crate::store::sample_rows::SampleRowStore;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store {path}: cannot open: {source}")]
    Open { path: String, source: sled::Error },
    #[error("store: {op}: {source}")]
    Backend { op: String, source: sled::Error },
    #[error("store: record {key} is corrupt ({source}); the data directory may have been edited by hand")]
    Corrupt {
        key: String,
        source: serde_json::Error,
    },
    #[error("store: {0}")]
    Schema(String),
}

/// The kinds of numbered ids the coordinator hands out; each counts on its own (`job-000001`, `w-000001`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdKind {
    Job,
    Worker,
}

impl IdKind {
    pub fn as_str(self) -> &'static str {
        match self {
            IdKind::Job => "job",
            IdKind::Worker => "worker",
        }
    }
}

/// Jobs, workers, metrics history, evaluations and the checkpoint index. Writes replace a record with the same
/// key; reads return records in key order (jobs and workers by id, metrics and checkpoints by branch then step).
/// The dashboard's sample rows are a record kind of their own ([`SampleRowStore`]).
pub trait Store: SampleRowStore + Send + Sync + 'static {
    /// The next number of a kind of id (1, 2, 3, ... per kind), never handed out twice, across restarts too.
    fn next_id(&self, kind: IdKind) -> Result<u64, StoreError>;
    /// The store answers reads (for readiness probes).
    fn check(&self) -> Result<(), StoreError>;
    /// Write everything to disk.
    fn flush(&self) -> Result<(), StoreError>;

    fn put_job(&self, job: &JobRecord) -> Result<(), StoreError>;
    /// Like `put_job` but without waiting for the disk: for counters rewritten every step (the exchange
    /// count), which the next durable write or the periodic flush carries.
    fn put_job_progress(&self, job: &JobRecord) -> Result<(), StoreError>;
    fn job(&self, id: &str) -> Result<Option<JobRecord>, StoreError>;
    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError>;

    fn put_worker(&self, worker: &WorkerRecord) -> Result<(), StoreError>;
    fn workers(&self) -> Result<Vec<WorkerRecord>, StoreError>;

    /// One point per (job, branch, step): a step re-run after a resume replaces the earlier point.
    fn put_metric(&self, point: &MetricRecord) -> Result<(), StoreError>;
    fn metrics(&self, job_id: &str) -> Result<Vec<MetricRecord>, StoreError>;

    /// One evaluation per (job, branch, split, step).
    fn put_eval(&self, eval: &EvalRecord) -> Result<(), StoreError>;
    fn evals(&self, job_id: &str) -> Result<Vec<EvalRecord>, StoreError>;

    /// Index a checkpoint blob; returns the record it replaced (same job, branch and step), if any.
    fn put_checkpoint(
        &self,
        record: &CheckpointRecord,
    ) -> Result<Option<CheckpointRecord>, StoreError>;
    fn checkpoint(&self, id: &str) -> Result<Option<CheckpointRecord>, StoreError>;
    fn checkpoints(&self, job_id: &str) -> Result<Vec<CheckpointRecord>, StoreError>;
    /// Remove a checkpoint's index entry, durably, before its blob goes (a missing entry is not an error).
    fn delete_checkpoint(&self, id: &str) -> Result<(), StoreError>;
    /// Every checkpoint record of every job, for the sweep of blobs no record names.
    fn all_checkpoints(&self) -> Result<Vec<CheckpointRecord>, StoreError>;

    /// Remove a job's metrics, evaluations and checkpoint records, then its record, durably; idempotent.
    fn delete_job(&self, id: &str) -> Result<(), StoreError>;
}
