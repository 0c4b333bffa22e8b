//! A fake worker speaking the worker service directly, for tests that need a worker's messages without its
//! training: register, heartbeat until a job is assigned, then heartbeat in the background until told to
//! stop (a worker that goes silent is lost after the coordinator's heartbeat timeout).

use anyhow::bail;
use mdd_api::auth::AuthChannel;
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use std::time::Duration;

/// A worker-service client as the tests hold it.
pub type WorkerClient = WorkerServiceClient<AuthChannel>;

/// How often a fake worker heartbeats.
const BEAT: Duration = Duration::from_millis(20);

/// The registration of a fake worker of `branch`.
pub fn registration(branch: pb::Branch) -> pb::RegisterRequest {
    pb::RegisterRequest {
        branch: branch as i32,
        device: "fake".into(),
        version: "test".into(),
        hostname: "localhost".into(),
        threads: 1,
    }
}

/// Registers `request` and heartbeats until a job is assigned to the worker, up to 30 s (a loaded machine may
/// take a while to schedule). Returns the worker's id and its assignment.
pub async fn register_until_assigned(
    client: &mut WorkerClient,
    request: pb::RegisterRequest,
) -> anyhow::Result<(String, pb::Assignment)> {
    let worker_id = client.register(request).await?.into_inner().worker_id;
    for _ in 0..1500 {
        let r = client
            .heartbeat(pb::HeartbeatRequest {
                worker_id: worker_id.clone(),
                assignment_id: String::new(),
                step: 0,
            })
            .await?
            .into_inner();
        if let Some(pb::heartbeat_response::Action::Assign(a)) = r.action {
            return Ok((worker_id, a));
        }
        tokio::time::sleep(BEAT).await;
    }
    bail!("worker {worker_id} was never assigned a job within 30 s")
}

/// Heartbeats for `assignment` at step 0 in the background, on the caller's runtime, until the returned task
/// is aborted: from then on the worker is silent.
pub fn keep_heartbeating(
    mut client: WorkerClient,
    worker_id: String,
    assignment: &pb::Assignment,
) -> tokio::task::JoinHandle<()> {
    let assignment_id = assignment.assignment_id.clone();
    tokio::spawn(async move {
        loop {
            // An answer (or a refused call once the job ended) changes nothing for a fake worker.
            let _ = client
                .heartbeat(pb::HeartbeatRequest {
                    worker_id: worker_id.clone(),
                    assignment_id: assignment_id.clone(),
                    step: 0,
                })
                .await;
            tokio::time::sleep(BEAT).await;
        }
    })
}
