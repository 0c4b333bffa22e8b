//! [`Peer`] over the coordinator's exchange RPC: our f32 maps go out as f16 little-endian bytes, the other
//! branch's come back and are checked and decoded (the API crate's codec and check). The trainer's thread
//! blocks on the tokio runtime for the call (never call it from inside the runtime).

use crate::train::client::{ClientError, CoordinatorClient};
use mdd_api::pb;
use mdd_api::prediction::CheckedPrediction;
use mdd_common::peer::{Peer, PeerError, Prediction};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::runtime::Handle;
use tokio::sync::watch;
use tonic::Code;

/// How a failed exchange call reads to the trainer.
fn peer_error(e: ClientError, timeout: Duration) -> PeerError {
    match e.code() {
        Some(Code::DeadlineExceeded) => PeerError::Timeout(timeout),
        Some(Code::InvalidArgument) => PeerError::Mismatch(e.to_string()),
        Some(Code::Unavailable) => PeerError::Disconnected(e.to_string()),
        _ => PeerError::Refused(e.to_string()),
    }
}

/// Which assignment's exchange this is.
#[derive(Clone, Debug)]
pub struct ExchangeTag {
    pub job_id: String,
    pub assignment_id: String,
    pub branch: pb::Branch,
}

/// How an assignment learns it must stop: the worker's cancel signal, and a flag this peer raises when the
/// coordinator aborts the exchange (the job was paused, cancelled or failed elsewhere).
#[derive(Clone)]
pub struct Stop {
    pub cancel: watch::Receiver<bool>,
    pub aborted: Arc<AtomicBool>,
}

impl Stop {
    /// The assignment was ended from outside (not by an error of its own).
    pub fn requested(&self) -> bool {
        *self.cancel.borrow() || self.aborted.load(Ordering::SeqCst)
    }
}

/// One branch's end of a mutual job's exchange.
pub struct GrpcPeer {
    client: CoordinatorClient,
    runtime: Handle,
    tag: ExchangeTag,
    timeout: Duration,
    stop: Stop,
}

impl GrpcPeer {
    pub fn new(
        client: CoordinatorClient,
        runtime: Handle,
        tag: ExchangeTag,
        timeout: Duration,
        stop: Stop,
    ) -> GrpcPeer {
        GrpcPeer {
            client,
            runtime,
            tag,
            timeout,
            stop,
        }
    }
}

impl Peer for GrpcPeer {
    fn exchange(&mut self, ours: &Prediction) -> Result<Prediction, PeerError> {
        // Ours pass the check the coordinator makes before they leave (f16 as they travel).
        let wire = CheckedPrediction::check(ours.into())
            .map_err(|e| PeerError::Mismatch(format!("our own maps: {e}")))?;
        let req = pb::ExchangeRequest {
            job_id: self.tag.job_id.clone(),
            assignment_id: self.tag.assignment_id.clone(),
            branch: self.tag.branch as i32,
            prediction: Some(wire.into()),
        };
        let mut cancel = self.stop.cancel.clone();
        let call = self.client.exchange(req, self.timeout);
        let answer = self.runtime.block_on(async {
            tokio::select! {
                r = call => Some(r),
                _ = cancel.wait_for(|c| *c) => None,
            }
        });
        let answer = match answer {
            None => return Err(PeerError::Refused("the assignment was cancelled".into())),
            Some(r) => r.map_err(|e| {
                if e.code() == Some(Code::Aborted) {
                    self.stop.aborted.store(true, Ordering::SeqCst);
                }
                peer_error(e, self.timeout)
            })?,
        };
        let theirs = answer.peer.ok_or_else(|| {
            PeerError::Refused("the coordinator answered without the peer's maps".into())
        })?;
        let theirs = CheckedPrediction::check(theirs)
            .map_err(|e| PeerError::Mismatch(format!("the peer's maps: {e}")))?;
        theirs
            .header()
            .check_pair(&ours.header(), ["peer", "ours"])?;
        Ok(theirs.decode())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mdd_api::pb::worker_service_server::{WorkerService, WorkerServiceServer};
    use std::pin::Pin;
    use tonic::{Request, Response, Status, Streaming};

    /// A coordinator stand-in whose exchange answers with our maps at twice the depth (and times out at
    /// step 99); every other call is refused.
    struct Mirror;

    type Chunks =
        Pin<Box<dyn tokio_stream::Stream<Item = Result<pb::CheckpointChunk, Status>> + Send>>;

    #[tonic::async_trait]
    impl WorkerService for Mirror {
        async fn register(
            &self,
            _: Request<pb::RegisterRequest>,
        ) -> Result<Response<pb::RegisterResponse>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        async fn heartbeat(
            &self,
            _: Request<pb::HeartbeatRequest>,
        ) -> Result<Response<pb::HeartbeatResponse>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        async fn exchange(
            &self,
            req: Request<pb::ExchangeRequest>,
        ) -> Result<Response<pb::ExchangeResponse>, Status> {
            let mut p: Prediction = req
                .into_inner()
                .prediction
                .ok_or_else(|| Status::invalid_argument("none"))?
                .try_into()?;
            if p.step == 99 {
                return Err(Status::deadline_exceeded("the unsup branch did not answer"));
            }
            if p.step == 98 {
                return Err(Status::aborted("job job-1 is paused"));
            }
            if p.step == 97 {
                p.step = 96;
            }
            p.depth.iter_mut().for_each(|d| *d *= 2.0);
            Ok(Response::new(pb::ExchangeResponse {
                peer: Some((&p).into()),
            }))
        }
        async fn report_metrics(
            &self,
            _: Request<pb::ReportMetricsRequest>,
        ) -> Result<Response<pb::ReportAck>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        async fn report_eval(
            &self,
            _: Request<pb::ReportEvalRequest>,
        ) -> Result<Response<pb::ReportAck>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        async fn finish_assignment(
            &self,
            _: Request<pb::FinishAssignmentRequest>,
        ) -> Result<Response<pb::ReportAck>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        async fn upload_checkpoint(
            &self,
            _: Request<Streaming<pb::UploadCheckpointRequest>>,
        ) -> Result<Response<pb::CheckpointInfo>, Status> {
            Err(Status::unimplemented("mirror"))
        }
        type FetchCheckpointStream = Chunks;
        async fn fetch_checkpoint(
            &self,
            _: Request<pb::FetchCheckpointRequest>,
        ) -> Result<Response<Chunks>, Status> {
            Err(Status::unimplemented("mirror"))
        }
    }

    #[test]
    fn the_trainer_thread_exchanges_through_the_runtime() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let listener = rt
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .unwrap();
        let addr = listener.local_addr().unwrap();
        rt.spawn(
            tonic::transport::Server::builder()
                .add_service(WorkerServiceServer::new(Mirror))
                .serve_with_incoming(tonic::transport::server::TcpIncoming::from(listener)),
        );
        let client = {
            let _in_runtime = rt.enter();
            CoordinatorClient::new(&format!("http://{addr}"), None, None).unwrap()
        };
        let (_cancel_tx, cancel_rx) = watch::channel(false);
        let stop = Stop {
            cancel: cancel_rx,
            aborted: Arc::default(),
        };
        let mut peer = GrpcPeer::new(
            client,
            rt.handle().clone(),
            tag(),
            Duration::from_secs(5),
            stop.clone(),
        );
        // called from a plain thread, as the trainer does
        let ours = Prediction {
            step: 3,
            sample_ids: vec!["a 1 l".into()],
            batch: 1,
            height: 2,
            width: 2,
            depth: vec![1.0, 2.0, 3.0, 4.0],
            log_sigma: vec![0.0, -1.0, 0.5, 0.25],
            signal: vec![0b0101],
        };
        let got = std::thread::spawn(move || {
            let got = peer.exchange(&ours);
            let mut late = ours.clone();
            late.step = 99;
            let timed_out = peer.exchange(&late);
            assert!(
                !stop.requested(),
                "a timeout is the step's failure, not a stop"
            );
            late.step = 97;
            let behind = peer.exchange(&late);
            late.step = 98;
            assert!(matches!(peer.exchange(&late), Err(PeerError::Refused(_))));
            assert!(stop.requested(), "an aborted exchange stops the assignment");
            (got, timed_out, behind)
        })
        .join()
        .unwrap();
        let theirs = got.0.unwrap();
        assert_eq!(theirs.depth, vec![2.0, 4.0, 6.0, 8.0]);
        assert_eq!(theirs.log_sigma, vec![0.0, -1.0, 0.5, 0.25]);
        assert_eq!(
            theirs.signal,
            vec![0b0101],
            "the signal mask comes back with the maps"
        );
        assert!(matches!(got.1, Err(PeerError::Timeout(_))), "{:?}", got.1);
        let e = got.2.unwrap_err().to_string();
        assert!(e.contains("steps differ: peer 96, ours 97"), "{e}");
    }

    fn tag() -> ExchangeTag {
        ExchangeTag {
            job_id: "job-1".into(),
            assignment_id: "job-1.g1.sup".into(),
            branch: pb::Branch::Sup,
        }
    }

    #[test]
    fn invalid_predictions_never_leave_the_worker() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let client = {
            let _in_runtime = rt.enter();
            CoordinatorClient::new("http://127.0.0.1:9", None, None).unwrap()
        };
        let (_tx, rx) = watch::channel(false);
        let stop = Stop {
            cancel: rx,
            aborted: Arc::default(),
        };
        let mut peer = GrpcPeer::new(
            client,
            rt.handle().clone(),
            tag(),
            Duration::from_millis(50),
            stop,
        );
        let bad = Prediction {
            step: 0,
            sample_ids: vec!["a".into()],
            batch: 1,
            height: 1,
            width: 2,
            depth: vec![1.0, f32::NAN],
            log_sigma: vec![0.0, 0.0],
            signal: Vec::new(),
        };
        let e = peer.exchange(&bad).unwrap_err();
        assert!(matches!(e, PeerError::Mismatch(_)), "{e}");
        assert!(
            e.to_string()
                .contains("our own maps: depth value NaN at index 1"),
            "{e}"
        );
    }
}
