//! Translation between the gRPC messages and the coordinator's domain types, and from domain errors to
//! gRPC status codes.

use crate::error::CoordError;
use crate::state::jobs::JobView;
use crate::state::registry::Assignment;
use crate::state::rendezvous::{ExchangeError, MapDType, Maps};
use crate::store::records::{CheckpointPair, CheckpointRecord, EvalRecord, JobState, MetricRecord};
use mdd_api::pb;
use mdd_common::spec::Branch;
use tonic::Status;

impl From<CoordError> for Status {
    fn from(e: CoordError) -> Status {
        let msg = e.to_string();
        match e {
            CoordError::InvalidSpec(_) | CoordError::Invalid(_) => Status::invalid_argument(msg),
            CoordError::NotFound(_) => Status::not_found(msg),
            CoordError::Stale(_) => Status::failed_precondition(msg),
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

pub fn branch_to_pb(b: Branch) -> i32 {
    match b {
        Branch::Sup => pb::Branch::Sup as i32,
        Branch::Unsup => pb::Branch::Unsup as i32,
    }
}

pub fn branch_from_pb(v: i32, field: &str) -> Result<Branch, Status> {
    match pb::Branch::try_from(v) {
        Ok(pb::Branch::Sup) => Ok(Branch::Sup),
        Ok(pb::Branch::Unsup) => Ok(Branch::Unsup),
        _ => Err(Status::invalid_argument(format!(
            "{field}: branch must be BRANCH_SUP or BRANCH_UNSUP (got {v})"
        ))),
    }
}

pub fn state_to_pb(s: JobState) -> i32 {
    (match s {
        JobState::Queued => pb::JobState::Queued,
        JobState::Running => pb::JobState::Running,
        JobState::Paused => pb::JobState::Paused,
        JobState::Succeeded => pb::JobState::Succeeded,
        JobState::Failed => pb::JobState::Failed,
        JobState::Cancelled => pb::JobState::Cancelled,
    }) as i32
}

pub fn maps_from_pb(p: Option<pb::Prediction>) -> Result<Maps, Status> {
    let p = p.ok_or_else(|| Status::invalid_argument("prediction: missing"))?;
    let dtype = match pb::Dtype::try_from(p.dtype) {
        Ok(pb::Dtype::F16) => MapDType::F16,
        _ => {
            return Err(Status::invalid_argument(format!(
                "prediction.dtype: only DTYPE_F16 is accepted (got {})",
                p.dtype
            )))
        }
    };
    Ok(Maps {
        step: p.step,
        sample_ids: p.sample_ids,
        batch: p.batch,
        height: p.height,
        width: p.width,
        dtype,
        depth: p.depth,
        log_sigma: p.log_sigma,
    })
}

pub fn maps_to_pb(m: Maps) -> pb::Prediction {
    pb::Prediction {
        step: m.step,
        sample_ids: m.sample_ids,
        batch: m.batch,
        height: m.height,
        width: m.width,
        dtype: match m.dtype {
            MapDType::F16 => pb::Dtype::F16 as i32,
        },
        depth: m.depth,
        log_sigma: m.log_sigma,
    }
}

pub fn metric_to_pb(m: &MetricRecord) -> pb::MetricPoint {
    pb::MetricPoint {
        branch: branch_to_pb(m.branch),
        step: m.step,
        losses: m.losses.clone().into_iter().collect(),
        lr: m.lr,
        step_ms: m.step_ms,
        exchange_ms: m.exchange_ms,
        non_finite: m.non_finite,
        at_unix_ms: m.at_ms,
    }
}

pub fn eval_to_pb(e: &EvalRecord) -> pb::EvalPoint {
    pb::EvalPoint {
        branch: branch_to_pb(e.branch),
        step: e.step,
        split: e.split.as_str().to_string(),
        metrics: e.metrics.clone().into_iter().collect(),
        images: e.images,
        at_unix_ms: e.at_ms,
    }
}

pub fn checkpoint_to_pb(c: &CheckpointRecord) -> pb::CheckpointInfo {
    pb::CheckpointInfo {
        checkpoint_id: c.id.clone(),
        job_id: c.job_id.clone(),
        branch: branch_to_pb(c.branch),
        step: c.step,
        generation: c.generation,
        size_bytes: c.size_bytes,
        sha256: c.sha256.clone(),
        at_unix_ms: c.at_ms,
    }
}

fn pair_to_pb(p: &CheckpointPair) -> pb::CheckpointPair {
    pb::CheckpointPair {
        step: p.step,
        generation: p.generation,
        checkpoints: p.checkpoints.iter().map(checkpoint_to_pb).collect(),
    }
}

pub fn job_status(v: &JobView) -> pb::JobStatus {
    let r = &v.record;
    pb::JobStatus {
        job_id: r.id.clone(),
        name: r.name.clone(),
        kind: r.kind.as_str().to_string(),
        state: state_to_pb(r.state),
        steps_total: r.steps_total,
        branches: r
            .branches()
            .iter()
            .map(|&b| {
                let p = r.progress.get(b).cloned().unwrap_or_default();
                pb::BranchStatus {
                    branch: branch_to_pb(b),
                    worker_id: v.workers.get(b).cloned().unwrap_or_default(),
                    step: p.step,
                    finished: p.finished,
                    last_val: r.last_val.get(b).map(eval_to_pb),
                    test: r.test.get(b).map(eval_to_pb),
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
        latest_pair: v.latest_pair.as_ref().map(pair_to_pb),
        checkpoints: v.checkpoints.iter().map(checkpoint_to_pb).collect(),
        spec_toml: r.spec_toml.clone(),
        sweep: r.sweep.as_ref().map(|m| pb::SweepMember {
            sweep: m.sweep.clone(),
            row: m.row.clone(),
            seed: m.seed,
        }),
    }
}

pub fn assignment_to_pb(a: &Assignment, spec_toml: &str) -> pb::Assignment {
    pb::Assignment {
        assignment_id: a.id.clone(),
        job_id: a.job_id.clone(),
        generation: a.generation,
        branch: branch_to_pb(a.branch),
        spec_toml: spec_toml.to_string(),
        start_step: a.start_step,
        checkpoint_id: a.checkpoint_id.clone().unwrap_or_default(),
    }
}

/// A checkpoint as a stream of messages: the header, then the bytes in chunks.
pub fn checkpoint_chunks(record: &CheckpointRecord, bytes: Vec<u8>) -> Vec<pb::CheckpointChunk> {
    let bytes = bytes::Bytes::from(bytes);
    let mut out = vec![pb::CheckpointChunk {
        part: Some(pb::checkpoint_chunk::Part::Header(pb::CheckpointHeader {
            info: Some(checkpoint_to_pb(record)),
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
