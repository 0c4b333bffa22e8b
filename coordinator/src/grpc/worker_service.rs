//! The gRPC worker service: handlers translate between the wire and the coordinator's worker, exchange and
//! checkpoint operations.

use crate::grpc::conversions::{self, required};
use crate::state::Coordinator;
use mdd_api::conversions::branch_field;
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

#[tonic::async_trait]
impl WorkerService for WorkerApi {
    async fn register(
        &self,
        req: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        let info = req.into_inner().try_into()?;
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
        Ok(Response::new(answer.into()))
    }

    async fn exchange(
        &self,
        req: Request<pb::ExchangeRequest>,
    ) -> Result<Response<pb::ExchangeResponse>, Status> {
        let r = req.into_inner();
        let branch = branch_field(r.branch, "branch")?;
        // Checked in the rendezvous, where a bad second arrival fails its waiting peer too.
        let maps = required(r.prediction, "prediction")?;
        let peer = self
            .core
            .exchange(&r.job_id, &r.assignment_id, branch, maps)
            .await?;
        Ok(Response::new(pb::ExchangeResponse {
            peer: Some(peer.into()),
        }))
    }

    async fn report_metrics(
        &self,
        req: Request<pb::ReportMetricsRequest>,
    ) -> Result<Response<pb::ReportAck>, Status> {
        let r = req.into_inner();
        let m = required(r.point, "point")?.into();
        let thumb = (!r.thumbnail_png.is_empty()).then_some(r.thumbnail_png);
        // Checked when recorded, after the metrics it came with.
        let preview = r.preview;
        self.core
            .record_metrics(&r.job_id, &r.assignment_id, m, thumb, preview)?;
        Ok(Response::new(pb::ReportAck {}))
    }

    async fn report_eval(
        &self,
        req: Request<pb::ReportEvalRequest>,
    ) -> Result<Response<pb::ReportAck>, Status> {
        let r = req.into_inner();
        let e = required(r.point, "point")?.try_into()?;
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
        let mut upload = self.core.begin_upload(header.try_into()?)?;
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
        Ok(Response::new((&record).into()))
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
