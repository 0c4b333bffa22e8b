//! The worker's gRPC client of the coordinator: register, heartbeat, exchange, reports and checkpoint
//! transfer. While the coordinator is away (restarting, unreachable) calls are retried with exponential
//! backoff; the channel reconnects by itself.

use mdd_api::auth::{with_token, AuthChannel, Token};
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use sha2::{Digest, Sha256};
use std::future::Future;
use std::path::Path;
use std::time::{Duration, Instant};
use tokio_stream::StreamExt;
use tonic::{Code, Status};

/// First retry delay; doubled after each failure up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_millis(100);
const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// How long reports and checkpoint transfers keep retrying before the assignment gives up.
pub const REPORT_BUDGET: Duration = Duration::from_secs(300);

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The URL, the TLS files, or how they go together.
    #[error(transparent)]
    Endpoint(#[from] mdd_api::tls::TlsError),
    #[error("{what}: {} ({:?})", .status.message(), .status.code())]
    Rpc { what: String, status: Status },
    #[error("{0}")]
    Integrity(String),
}

impl ClientError {
    pub fn code(&self) -> Option<Code> {
        match self {
            ClientError::Rpc { status, .. } => Some(status.code()),
            _ => None,
        }
    }
}

/// Errors worth retrying: the coordinator cannot be reached right now.
fn transient(s: &Status) -> bool {
    s.code() == Code::Unavailable
}

#[derive(Clone)]
pub struct CoordinatorClient {
    inner: WorkerServiceClient<AuthChannel>,
    url: String,
}

impl CoordinatorClient {
    /// A client that connects on first use and reconnects after failures, over TLS trusting `tls_ca` for an
    /// `https://` URL. Call it inside the tokio runtime (the channel's connection task is spawned on it).
    pub fn new(
        url: &str,
        token: Option<Token>,
        tls_ca: Option<&Path>,
    ) -> Result<CoordinatorClient, ClientError> {
        let endpoint = mdd_api::tls::endpoint(url, tls_ca)?
            .tcp_nodelay(true)
            .connect_timeout(Duration::from_secs(5))
            // Large HTTP/2 windows: a 640x192 batch-12 exchange is ~6 MB each way.
            .initial_stream_window_size(8 << 20)
            .initial_connection_window_size(32 << 20)
            .max_frame_size(1 << 20);
        let channel = endpoint.connect_lazy();
        Ok(CoordinatorClient {
            inner: WorkerServiceClient::new(with_token(channel, token))
                .max_decoding_message_size(pb::MAX_MESSAGE_BYTES)
                .max_encoding_message_size(pb::MAX_MESSAGE_BYTES),
            url: url.to_string(),
        })
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// Run `call` until it succeeds, fails for a reason other than the coordinator being away, or `budget`
    /// (None = forever) runs out.
    async fn retry<T, F, Fut>(
        &self,
        what: &str,
        budget: Option<Duration>,
        mut call: F,
    ) -> Result<T, ClientError>
    where
        F: FnMut(WorkerServiceClient<AuthChannel>) -> Fut,
        Fut: Future<Output = Result<tonic::Response<T>, Status>>,
    {
        let start = Instant::now();
        let mut delay = FIRST_BACKOFF;
        let mut warned = false;
        loop {
            match call(self.inner.clone()).await {
                Ok(r) => {
                    if warned {
                        tracing::info!(coordinator = %self.url, "{what}: coordinator reachable again");
                    }
                    return Ok(r.into_inner());
                }
                Err(status) if transient(&status) => {
                    if budget.is_some_and(|b| start.elapsed() + delay > b) {
                        return Err(ClientError::Rpc {
                            what: format!(
                                "{what} (gave up after {:.0} s)",
                                start.elapsed().as_secs_f64()
                            ),
                            status,
                        });
                    }
                    if !warned {
                        let hint = if self.url.starts_with("https://") {
                            "is the coordinator up, serving TLS, with a certificate signed by --tls-ca?"
                        } else {
                            "is the coordinator up? (if it serves TLS, use an https:// URL and --tls-ca)"
                        };
                        tracing::warn!(coordinator = %self.url, error = %status.message(), "{what}: coordinator unreachable; retrying with backoff ({hint})");
                        warned = true;
                    }
                    tokio::time::sleep(delay).await;
                    delay = (delay * 2).min(MAX_BACKOFF);
                }
                Err(status) => {
                    return Err(ClientError::Rpc {
                        what: what.to_string(),
                        status,
                    })
                }
            }
        }
    }

    pub async fn register(
        &self,
        req: pb::RegisterRequest,
    ) -> Result<pb::RegisterResponse, ClientError> {
        self.retry("register", None, |mut c| {
            let req = req.clone();
            async move { c.register(req).await }
        })
        .await
    }

    pub async fn heartbeat(
        &self,
        req: pb::HeartbeatRequest,
    ) -> Result<pb::HeartbeatResponse, ClientError> {
        self.retry("heartbeat", None, |mut c| {
            let req = req.clone();
            async move { c.heartbeat(req).await }
        })
        .await
    }

    /// Swap predictions; waits up to `timeout` for the other branch.
    pub async fn exchange(
        &self,
        req: pb::ExchangeRequest,
        timeout: Duration,
    ) -> Result<pb::ExchangeResponse, ClientError> {
        self.retry("exchange", Some(timeout), |mut c| {
            let mut r = tonic::Request::new(req.clone());
            // The coordinator answers a timeout itself; this deadline is the backstop for a lost connection.
            r.set_timeout(timeout + Duration::from_secs(5));
            async move { c.exchange(r).await }
        })
        .await
    }

    pub async fn report_metrics(&self, req: pb::ReportMetricsRequest) -> Result<(), ClientError> {
        self.retry("report metrics", Some(REPORT_BUDGET), |mut c| {
            let req = req.clone();
            async move { c.report_metrics(req).await }
        })
        .await
        .map(|_| ())
    }

    pub async fn report_eval(&self, req: pb::ReportEvalRequest) -> Result<(), ClientError> {
        self.retry("report evaluation", Some(REPORT_BUDGET), |mut c| {
            let req = req.clone();
            async move { c.report_eval(req).await }
        })
        .await
        .map(|_| ())
    }

    pub async fn finish(&self, req: pb::FinishAssignmentRequest) -> Result<(), ClientError> {
        self.retry("finish assignment", Some(REPORT_BUDGET), |mut c| {
            let req = req.clone();
            async move { c.finish_assignment(req).await }
        })
        .await
        .map(|_| ())
    }

    /// Upload a checkpoint: header (with the bytes' SHA-256), then the bytes in chunks.
    pub async fn upload_checkpoint(
        &self,
        job_id: &str,
        assignment_id: &str,
        branch: pb::Branch,
        step: u64,
        bytes: bytes::Bytes,
    ) -> Result<pb::CheckpointInfo, ClientError> {
        use pb::upload_checkpoint_request::Part;
        let header = pb::UploadHeader {
            job_id: job_id.to_string(),
            assignment_id: assignment_id.to_string(),
            branch: branch as i32,
            step,
            size_bytes: bytes.len() as u64,
            sha256: hex::encode(Sha256::digest(&bytes)),
        };
        self.retry("upload checkpoint", Some(REPORT_BUDGET), |mut c| {
            let mut msgs = vec![pb::UploadCheckpointRequest {
                part: Some(Part::Header(header.clone())),
            }];
            let mut at = 0;
            while at < bytes.len() {
                let end = (at + pb::CHUNK_BYTES).min(bytes.len());
                msgs.push(pb::UploadCheckpointRequest {
                    part: Some(Part::Data(bytes.slice(at..end))),
                });
                at = end;
            }
            async move { c.upload_checkpoint(tokio_stream::iter(msgs)).await }
        })
        .await
    }

    /// Download a checkpoint and check it against the size and checksum in its header.
    pub async fn fetch_checkpoint(&self, checkpoint_id: &str) -> Result<Vec<u8>, ClientError> {
        let what = format!("fetch checkpoint {checkpoint_id}");
        let mut stream = self
            .retry(&what, Some(REPORT_BUDGET), |mut c| {
                let req = pb::FetchCheckpointRequest {
                    checkpoint_id: checkpoint_id.to_string(),
                };
                async move { c.fetch_checkpoint(req).await }
            })
            .await?;
        let mut info = None;
        let mut bytes = Vec::new();
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.map_err(|status| ClientError::Rpc {
                what: what.clone(),
                status,
            })?;
            match chunk.part {
                Some(pb::checkpoint_chunk::Part::Header(h)) => info = h.info,
                Some(pb::checkpoint_chunk::Part::Data(d)) => bytes.extend_from_slice(&d),
                None => {}
            }
        }
        let info = info.ok_or_else(|| ClientError::Integrity(format!("{what}: no header")))?;
        let sha = hex::encode(Sha256::digest(&bytes));
        if bytes.len() as u64 != info.size_bytes || sha != info.sha256 {
            return Err(ClientError::Integrity(format!(
                "{what}: received {} bytes with sha256 {sha}, the header says {} bytes, {}",
                bytes.len(),
                info.size_bytes,
                info.sha256
            )));
        }
        Ok(bytes)
    }
}
