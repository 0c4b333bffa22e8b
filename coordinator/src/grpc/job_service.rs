//! The gRPC job service: handlers translate between the wire and the coordinator's job operations.

use crate::grpc::conversions;
use crate::state::events::Event;
use crate::state::Coordinator;
use mdd_api::conversions::branch_field;
use mdd_api::pb;
use mdd_api::pb::job_service_server::JobService;
use std::pin::Pin;
use std::sync::Arc;
use tokio::sync::{broadcast, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

type EventStream = Pin<Box<dyn Stream<Item = Result<pb::JobEvent, Status>> + Send>>;
type ChunkStream = Pin<Box<dyn Stream<Item = Result<pb::CheckpointChunk, Status>> + Send>>;

pub struct JobApi {
    core: Arc<Coordinator>,
}

impl JobApi {
    pub fn new(core: Arc<Coordinator>) -> JobApi {
        JobApi { core }
    }
}

fn status_event(core: &Coordinator, job_id: &str) -> Result<(pb::JobEvent, bool), Status> {
    let view = core.job_view(job_id)?;
    let done = view.record.state.is_terminal();
    Ok((
        pb::JobEvent {
            event: Some(pb::job_event::Event::Status((&view).into())),
        },
        done,
    ))
}

/// Forward a job's events to a watcher until the job ends or the watcher leaves.
async fn watch(
    core: Arc<Coordinator>,
    job_id: String,
    mut rx: broadcast::Receiver<Arc<Event>>,
    tx: mpsc::Sender<Result<pb::JobEvent, Status>>,
) {
    let send_status = |core: &Coordinator| status_event(core, &job_id);
    match send_status(&core) {
        Ok((ev, done)) => {
            if tx.send(Ok(ev)).await.is_err() || done {
                return;
            }
        }
        Err(s) => {
            let _ = tx.send(Err(s)).await;
            return;
        }
    }
    loop {
        let ev = match rx.recv().await {
            Ok(ev) => ev,
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::debug!(job = %job_id, missed = n, "watcher lagged; sending the current status");
                Arc::new(Event::Status {
                    job_id: job_id.clone(),
                })
            }
            Err(broadcast::error::RecvError::Closed) => return,
        };
        if ev.job_id() != job_id {
            continue;
        }
        let (msg, done) = match &*ev {
            Event::Status { .. } => match send_status(&core) {
                Ok(x) => x,
                Err(s) => {
                    let _ = tx.send(Err(s)).await;
                    return;
                }
            },
            Event::Metrics(m) => (ok(pb::job_event::Event::Metrics(m.into())), false),
            Event::Eval(e) => (ok(pb::job_event::Event::Eval(e.into())), false),
            Event::Checkpoint(c) => (ok(pb::job_event::Event::Checkpoint(c.into())), false),
        };
        if tx.send(Ok(msg)).await.is_err() || done {
            return;
        }
    }
}

fn ok(event: pb::job_event::Event) -> pb::JobEvent {
    pb::JobEvent { event: Some(event) }
}

#[tonic::async_trait]
impl JobService for JobApi {
    async fn submit_job(
        &self,
        req: Request<pb::SubmitJobRequest>,
    ) -> Result<Response<pb::SubmitJobResponse>, Status> {
        let job_id = self.core.submit(&req.into_inner().spec_toml)?;
        Ok(Response::new(pb::SubmitJobResponse { job_id }))
    }

    async fn submit_sweep(
        &self,
        req: Request<pb::SubmitSweepRequest>,
    ) -> Result<Response<pb::SubmitSweepResponse>, Status> {
        let (sweep, job_ids) = self.core.submit_sweep(&req.into_inner().sweep_toml)?;
        Ok(Response::new(pb::SubmitSweepResponse { sweep, job_ids }))
    }

    async fn get_job(
        &self,
        req: Request<pb::GetJobRequest>,
    ) -> Result<Response<pb::JobStatus>, Status> {
        let view = self.core.job_view(&req.into_inner().job_id)?;
        Ok(Response::new((&view).into()))
    }

    async fn list_jobs(
        &self,
        req: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let r = req.into_inner();
        let (views, next) = self.core.job_page(&r.page_token, r.page_size as usize)?;
        let jobs = views
            .iter()
            .map(|v| {
                let mut s = pb::JobStatus::from(v);
                // A list stays small whatever the specs and checkpoint indexes hold; GetJob has them.
                s.spec_toml.clear();
                s.checkpoints.clear();
                s
            })
            .collect();
        Ok(Response::new(pb::ListJobsResponse {
            jobs,
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn delete_job(
        &self,
        req: Request<pb::DeleteJobRequest>,
    ) -> Result<Response<pb::DeleteJobResponse>, Status> {
        let job_id = req.into_inner().job_id;
        let removed = self.core.delete_job(&job_id)?;
        Ok(Response::new(pb::DeleteJobResponse {
            job_id,
            checkpoints: removed.checkpoints,
            bytes: removed.bytes,
        }))
    }

    async fn prune_jobs(
        &self,
        req: Request<pb::PruneJobsRequest>,
    ) -> Result<Response<pb::PruneJobsResponse>, Status> {
        let s = req.into_inner().older_than_s;
        if !(s.is_finite() && s >= 0.0) {
            return Err(Status::invalid_argument(
                "older_than_s must be a finite number of seconds, at least 0",
            ));
        }
        let ms = (s * 1000.0).min(i64::MAX as f64) as i64;
        let (job_ids, removed) = self.core.prune(ms)?;
        Ok(Response::new(pb::PruneJobsResponse {
            job_ids,
            checkpoints: removed.checkpoints,
            bytes: removed.bytes,
        }))
    }

    async fn cancel_job(
        &self,
        req: Request<pb::CancelJobRequest>,
    ) -> Result<Response<pb::JobStatus>, Status> {
        let job_id = req.into_inner().job_id;
        self.core.cancel(&job_id)?;
        Ok(Response::new((&self.core.job_view(&job_id)?).into()))
    }

    type WatchJobStream = EventStream;

    async fn watch_job(
        &self,
        req: Request<pb::WatchJobRequest>,
    ) -> Result<Response<EventStream>, Status> {
        let job_id = req.into_inner().job_id;
        // Subscribe before reading the first status, so nothing falls between the two.
        let rx = self.core.events.subscribe();
        self.core.job_view(&job_id)?;
        let (tx, out) = mpsc::channel(64);
        tokio::spawn(watch(self.core.clone(), job_id, rx, tx));
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    async fn get_history(
        &self,
        req: Request<pb::GetHistoryRequest>,
    ) -> Result<Response<pb::JobHistory>, Status> {
        let (metrics, evals) = self.core.history(&req.into_inner().job_id)?;
        Ok(Response::new(pb::JobHistory {
            metrics: metrics.iter().map(Into::into).collect(),
            evals: evals.iter().map(Into::into).collect(),
        }))
    }

    type DownloadCheckpointStream = ChunkStream;

    async fn download_checkpoint(
        &self,
        req: Request<pb::DownloadCheckpointRequest>,
    ) -> Result<Response<ChunkStream>, Status> {
        let req = req.into_inner();
        let branch = branch_field(req.branch, "branch")?;
        let record = self.core.find_checkpoint(&req.job_id, branch, req.step)?;
        let (record, bytes) = self.core.read_checkpoint(&record.id).await?;
        let chunks = conversions::checkpoint_chunks(&record, bytes);
        Ok(Response::new(Box::pin(tokio_stream::iter(
            chunks.into_iter().map(Ok),
        ))))
    }
}
