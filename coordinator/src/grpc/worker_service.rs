//! The gRPC worker service: handlers translate between the wire and the coordinator's worker, exchange and
//! checkpoint operations.

use crate::grpc::conversions;
use crate::state::checkpoints::UploadHeader;
use crate::state::workers::{EvalResult, HeartbeatAnswer, StepMetrics, WorkerInfo};
use crate::state::Coordinator;
use crate::store::records::EvalSplit;
use mdd_api::pb;
use mdd_api::pb::worker_service_server::WorkerService;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

type ChunkStream = Pin<Box<dyn Stream<Item = Result<pb::CheckpointChunk, Status>> + Send>>;

pub struct WorkerApi {
    core: Arc<Coordinator>,
}

impl WorkerApi {
    pub fn new(core: Arc<Coordinator>) -> WorkerApi {
        WorkerApi { core }
    }
}

fn required<T>(v: Option<T>, field: &str) -> Result<T, Status> {
    v.ok_or_else(|| Status::invalid_argument(format!("{field}: missing")))
}

#[tonic::async_trait]
impl WorkerService for WorkerApi {
    async fn register(
        &self,
        req: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let r = req.into_inner();
        let info = WorkerInfo {
            branch: conversions::branch_from_pb(r.branch, "branch")?,
            device: r.device,
            version: r.version,
            hostname: r.hostname,
            threads: r.threads,
        };
        let worker_id = self.core.register(info, Instant::now())?;
        Ok(Response::new(pb::RegisterResponse {
            worker_id,
            heartbeat_interval_ms: self.core.config.heartbeat_interval().as_millis() as u32,
        }))
    }

    async fn heartbeat(
        &self,
        req: Request<pb::HeartbeatRequest>,
    ) -> Result<Response<pb::HeartbeatResponse>, Status> {
        let r = req.into_inner();
        let answer = self
            .core
            .heartbeat(&r.worker_id, &r.assignment_id, r.step, Instant::now())?;
        use pb::heartbeat_response::Action;
        let action = match answer {
            HeartbeatAnswer::Idle => Action::Idle(pb::Idle {}),
            HeartbeatAnswer::Proceed => Action::Proceed(pb::Proceed {}),
            HeartbeatAnswer::Assign {
                assignment,
                spec_toml,
            } => Action::Assign(conversions::assignment_to_pb(&assignment, &spec_toml)),
            HeartbeatAnswer::Cancel {
                assignment_id,
                reason,
            } => Action::Cancel(pb::Cancel {
                assignment_id,
                reason,
            }),
        };
        Ok(Response::new(pb::HeartbeatResponse {
            action: Some(action),
        }))
    }

    async fn exchange(
        &self,
        req: Request<pb::ExchangeRequest>,
    ) -> Result<Response<pb::ExchangeResponse>, Status> {
        let r = req.into_inner();
        let branch = conversions::branch_from_pb(r.branch, "branch")?;
        let maps = conversions::maps_from_pb(r.prediction)?;
        let peer = self
            .core
            .exchange(&r.job_id, &r.assignment_id, branch, maps)
            .await?;
        Ok(Response::new(pb::ExchangeResponse {
            peer: Some(conversions::maps_to_pb(peer)),
        }))
    }

    async fn report_metrics(
        &self,
        req: Request<pb::ReportMetricsRequest>,
    ) -> Result<Response<pb::ReportAck>, Status> {
        let r = req.into_inner();
        let p = required(r.point, "point")?;
        let m = StepMetrics {
            step: p.step,
            losses: p.losses.into_iter().collect(),
            lr: p.lr,
            step_ms: p.step_ms,
            exchange_ms: p.exchange_ms,
            non_finite: p.non_finite,
        };
        let thumb = (!r.thumbnail_png.is_empty()).then_some(r.thumbnail_png);
        let preview = r
            .preview
            .map(|p| conversions::maps_from_pb(Some(p)))
            .transpose()?;
        self.core
            .record_metrics(&r.job_id, &r.assignment_id, m, thumb, preview)?;
        Ok(Response::new(pb::ReportAck {}))
    }

    async fn report_eval(
        &self,
        req: Request<pb::ReportEvalRequest>,
    ) -> Result<Response<pb::ReportAck>, Status> {
        let r = req.into_inner();
        let p = required(r.point, "point")?;
        let split: EvalSplit = p
            .split
            .parse()
            .map_err(|e: String| Status::invalid_argument(format!("point.split: {e}")))?;
        let e = EvalResult {
            step: p.step,
            split,
            metrics: p.metrics.into_iter().collect(),
            images: p.images,
        };
        self.core.record_eval(&r.job_id, &r.assignment_id, e)?;
        Ok(Response::new(pb::ReportAck {}))
    }

    async fn finish_assignment(
        &self,
        req: Request<pb::FinishAssignmentRequest>,
    ) -> Result<Response<pb::ReportAck>, Status> {
        let r = req.into_inner();
        let error = (!r.error.is_empty()).then_some(r.error.as_str());
        self.core
            .finish_assignment(&r.job_id, &r.assignment_id, r.step, error)?;
        Ok(Response::new(pb::ReportAck {}))
    }

    async fn upload_checkpoint(
        &self,
        req: Request<Streaming<pb::UploadCheckpointRequest>>,
    ) -> Result<Response<pb::CheckpointInfo>, Status> {
        use pb::upload_checkpoint_request::Part;
        let mut stream = req.into_inner();
        let header = match stream.next().await {
            Some(Ok(pb::UploadCheckpointRequest {
                part: Some(Part::Header(h)),
            })) => h,
            Some(Err(s)) => return Err(s),
            _ => {
                return Err(Status::invalid_argument(
                    "checkpoint upload: the first message must be the header",
                ))
            }
        };
        let mut upload = self.core.begin_upload(UploadHeader {
            job_id: header.job_id,
            assignment_id: header.assignment_id,
            branch: conversions::branch_from_pb(header.branch, "header.branch")?,
            step: header.step,
            size_bytes: header.size_bytes,
            sha256: header.sha256,
        })?;
        while let Some(msg) = stream.next().await {
            match msg?.part {
                Some(Part::Data(bytes)) => upload.write(&bytes)?,
                _ => {
                    return Err(Status::invalid_argument(
                        "checkpoint upload: only data may follow the header",
                    ))
                }
            }
        }
        let record = self.core.finish_upload(upload).await?;
        Ok(Response::new(conversions::checkpoint_to_pb(&record)))
    }

    type FetchCheckpointStream = ChunkStream;

    async fn fetch_checkpoint(
        &self,
        req: Request<pb::FetchCheckpointRequest>,
    ) -> Result<Response<ChunkStream>, Status> {
        let id = req.into_inner().checkpoint_id;
        let (record, bytes) = self.core.read_checkpoint(&id).await?;
        let chunks = conversions::checkpoint_chunks(&record, bytes);
        Ok(Response::new(Box::pin(tokio_stream::iter(
            chunks.into_iter().map(Ok),
        ))))
    }
}
