//! Translation between the gRPC messages and the coordinator's own types (store records, job views,
//! assignments, what workers report), and from domain errors to gRPC status codes. Conversions of the domain
//! types of `mdd-common` (branches, predictions) are the API crate's (`mdd_api::conversions`).

use crate::error::CoordError;
use crate::state::checkpoints::UploadHeader;
use crate::state::jobs::JobView;
use crate::state::registry::Assignment;
use crate::state::rendezvous::ExchangeError;
use crate::state::workers::{EvalResult, HeartbeatAnswer, StepMetrics, WorkerInfo};
use crate::store::records::{
    CheckpointPair, CheckpointRecord, EvalRecord, EvalSplit, JobState, MetricRecord,
};
use mdd_api::conversions::branch_field;
use mdd_api::pb;
use tonic::Status;

impl From<CoordError> for Status {
    fn from(e: CoordError) -> Status {
        let msg = e.to_string();
        match e {
            CoordError::InvalidSpec(_) | CoordError::Invalid(_) => Status::invalid_argument(msg),
            CoordError::NotFound(_) => Status::not_found(msg),
            CoordError::Stale(_) => Status::failed_precondition(msg),
            CoordError::Quota(_) => Status::resource_exhausted(msg),
            CoordError::Exchange(x) => match x {
                ExchangeError::Timeout { .. } => Status::deadline_exceeded(msg),
                ExchangeError::Mismatch { .. } | ExchangeError::Invalid { .. } => {
                    Status::invalid_argument(msg)
                }
                ExchangeError::Duplicate { .. } => Status::already_exists(msg),
                ExchangeError::Aborted(_) => Status::aborted(msg),
            },
            CoordError::Blob(crate::store::blobs::BlobError::Checksum { .. }) => {
                Status::data_loss(msg)
            }
            CoordError::Store(_) | CoordError::Blob(_) => {
                tracing::error!("internal error: {msg}");
                Status::internal(msg)
            }
        }
    }
}

/// A message field that must be present.
pub fn required<T>(v: Option<T>, field: &str) -> Result<T, Status> {
    v.ok_or_else(|| Status::invalid_argument(format!("{field}: missing")))
}

impl From<JobState> for pb::JobState {
    fn from(s: JobState) -> pb::JobState {
        match s {
            JobState::Queued => pb::JobState::Queued,
            JobState::Running => pb::JobState::Running,
            JobState::Paused => pb::JobState::Paused,
            JobState::Succeeded => pb::JobState::Succeeded,
            JobState::Failed => pb::JobState::Failed,
            JobState::Cancelled => pb::JobState::Cancelled,
        }
    }
}

impl From<&MetricRecord> for pb::MetricPoint {
    fn from(m: &MetricRecord) -> pb::MetricPoint {
        pb::MetricPoint {
            branch: pb::Branch::from(m.branch).into(),
            step: m.step,
            losses: m.losses.clone().into_iter().collect(),
            lr: m.lr,
            step_ms: m.step_ms,
            exchange_ms: m.exchange_ms,
            data_wait_ms: m.data_wait_ms,
            non_finite: m.non_finite,
            at_unix_ms: m.at_ms,
        }
    }
}

impl From<&EvalRecord> for pb::EvalPoint {
    fn from(e: &EvalRecord) -> pb::EvalPoint {
        pb::EvalPoint {
            branch: pb::Branch::from(e.branch).into(),
            step: e.step,
            split: e.split.as_str().to_string(),
            metrics: e.metrics.clone().into_iter().collect(),
            images: e.images,
            at_unix_ms: e.at_ms,
        }
    }
}

impl From<&CheckpointRecord> for pb::CheckpointInfo {
    fn from(c: &CheckpointRecord) -> pb::CheckpointInfo {
        pb::CheckpointInfo {
            checkpoint_id: c.id.clone(),
            job_id: c.job_id.clone(),
            branch: pb::Branch::from(c.branch).into(),
            step: c.step,
            generation: c.generation,
            size_bytes: c.size_bytes,
            sha256: c.sha256.clone(),
            at_unix_ms: c.at_ms,
        }
    }
}

impl From<&CheckpointPair> for pb::CheckpointPair {
    fn from(p: &CheckpointPair) -> pb::CheckpointPair {
        pb::CheckpointPair {
            step: p.step,
            generation: p.generation,
            checkpoints: p.checkpoints.iter().map(Into::into).collect(),
        }
    }
}

impl From<&JobView> for pb::JobStatus {
    fn from(v: &JobView) -> pb::JobStatus {
        let r = &v.record;
        pb::JobStatus {
            job_id: r.id.clone(),
            name: r.name.clone(),
            kind: r.kind.as_str().to_string(),
            state: pb::JobState::from(r.state).into(),
            steps_total: r.steps_total,
            branches: r
                .branches()
                .iter()
                .map(|&b| {
                    let p = r.progress.get(b).cloned().unwrap_or_default();
                    pb::BranchStatus {
                        branch: pb::Branch::from(b).into(),
                        worker_id: v.workers.get(b).cloned().unwrap_or_default(),
                        step: p.step,
                        finished: p.finished,
                        last_val: r.last_val.get(b).map(Into::into),
                        test: r.test.get(b).map(Into::into),
                    }
                })
                .collect(),
            exchanges: r.exchanges,
            message: r.message.clone(),
            created_unix_ms: r.created_ms,
            updated_unix_ms: r.updated_ms,
            runs: r
                .runs
                .iter()
                .map(|run| pb::JobRun {
                    generation: run.generation,
                    start_step: run.start_step,
                    started_unix_ms: run.started_ms,
                    reason: run.reason.clone(),
                })
                .collect(),
            latest_pair: v.latest_pair.as_ref().map(Into::into),
            checkpoints: v.checkpoints.iter().map(Into::into).collect(),
            spec_toml: r.spec_toml.clone(),
            sweep: r.sweep.as_ref().map(|m| pb::SweepMember {
                sweep: m.sweep.clone(),
                row: m.row.clone(),
                seed: m.seed,
            }),
        }
    }
}

/// An assignment as a worker receives it: with the job's spec, which the assignment does not hold.
pub fn assignment_to_pb(a: &Assignment, spec_toml: String) -> pb::Assignment {
    pb::Assignment {
        assignment_id: a.id.clone(),
        job_id: a.job_id.clone(),
        generation: a.generation,
        branch: pb::Branch::from(a.branch).into(),
        spec_toml,
        start_step: a.start_step,
        checkpoint_id: a.checkpoint_id.clone().unwrap_or_default(),
    }
}

impl From<HeartbeatAnswer> for pb::HeartbeatResponse {
    fn from(answer: HeartbeatAnswer) -> pb::HeartbeatResponse {
        use pb::heartbeat_response::Action;
        let action = match answer {
            HeartbeatAnswer::Idle => Action::Idle(pb::Idle {}),
            HeartbeatAnswer::Proceed => Action::Proceed(pb::Proceed {}),
            HeartbeatAnswer::Assign {
                assignment,
                spec_toml,
            } => Action::Assign(assignment_to_pb(&assignment, spec_toml)),
            HeartbeatAnswer::Cancel {
                assignment_id,
                reason,
            } => Action::Cancel(pb::Cancel {
                assignment_id,
                reason,
            }),
        };
        pb::HeartbeatResponse {
            action: Some(action),
        }
    }
}

impl TryFrom<pb::RegisterRequest> for WorkerInfo {
    type Error = Status;

    fn try_from(r: pb::RegisterRequest) -> Result<WorkerInfo, Status> {
        Ok(WorkerInfo {
            branch: branch_field(r.branch, "branch")?,
            device: r.device,
            version: r.version,
            hostname: r.hostname,
            threads: r.threads,
        })
    }
}

impl From<pb::MetricPoint> for StepMetrics {
    fn from(p: pb::MetricPoint) -> StepMetrics {
        StepMetrics {
            step: p.step,
            losses: p.losses.into_iter().collect(),
            lr: p.lr,
            step_ms: p.step_ms,
            exchange_ms: p.exchange_ms,
            data_wait_ms: p.data_wait_ms,
            non_finite: p.non_finite,
        }
    }
}

impl TryFrom<pb::EvalPoint> for EvalResult {
    type Error = Status;

    fn try_from(p: pb::EvalPoint) -> Result<EvalResult, Status> {
        let split: EvalSplit = p
            .split
            .parse()
            .map_err(|e: String| Status::invalid_argument(format!("point.split: {e}")))?;
        Ok(EvalResult {
            step: p.step,
            split,
            metrics: p.metrics.into_iter().collect(),
            images: p.images,
        })
    }
}

impl TryFrom<pb::UploadHeader> for UploadHeader {
    type Error = Status;

    fn try_from(h: pb::UploadHeader) -> Result<UploadHeader, Status> {
        Ok(UploadHeader {
            branch: branch_field(h.branch, "header.branch")?,
            job_id: h.job_id,
            assignment_id: h.assignment_id,
            step: h.step,
            size_bytes: h.size_bytes,
            sha256: h.sha256,
        })
    }
}

/// A checkpoint as a stream of messages: the header, then the bytes in chunks.
pub fn checkpoint_chunks(record: &CheckpointRecord, bytes: Vec<u8>) -> Vec<pb::CheckpointChunk> {
    let bytes = bytes::Bytes::from(bytes);
    let mut out = vec![pb::CheckpointChunk {
        part: Some(pb::checkpoint_chunk::Part::Header(pb::CheckpointHeader {
            info: Some(record.into()),
        })),
    }];
    let mut at = 0;
    while at < bytes.len() {
        let end = (at + pb::CHUNK_BYTES).min(bytes.len());
        out.push(pb::CheckpointChunk {
            part: Some(pb::checkpoint_chunk::Part::Data(bytes.slice(at..end))),
        });
        at = end;
    }
    out
}
