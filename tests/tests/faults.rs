//! Faults injected on loopback: the coordinator killed and restarted on its data dir, a worker that hangs
//! (frozen with SIGSTOP: its connection stays, its heartbeats stop), a corrupted checkpoint blob, a worker
//! that dies in the middle of a checkpoint upload, the coordinator dying in the middle of writing a blob
//! (the `MDD_FAULT_ABORT_IN_BLOB_WRITE` hook), and a client flooding the server past its per-client (IP
//! address) rate limit. Each time the job finishes and nothing stored is lost.

use mdd_api::pb;
use mdd_e2e::{tiny_spec, wait_for, Cluster, Setup};
use std::path::{Path, PathBuf};
use std::time::Duration;

const LONG: Duration = Duration::from_secs(600);

fn pair_step(cluster: &Cluster, id: &str) -> Option<u64> {
    cluster.status(id).ok()?.latest_pair.map(|p| p.step)
}

#[test]
fn a_coordinator_killed_mid_job_restarts_with_everything_and_workers_reconnect() {
    const STEPS: u64 = 14;
    let mut cluster = Cluster::start("3s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    // Every pair is kept, so the pairs stored before the crash can all be found after it.
    let spec = tiny_spec("e2e-coord-crash", STEPS, 2)
        .replace("[schedule]\n", "[schedule]\nkeep_checkpoints = 100\n");
    assert!(spec.contains("keep_checkpoints = 100"));
    let id = cluster.submit(&spec).unwrap();
    let first = wait_for("a checkpoint pair", LONG, || {
        pair_step(&cluster, &id).filter(|&s| s >= 2)
    })
    .unwrap();
    assert!(first < STEPS, "the job ended before the crash");
    let before = cluster.history(&id).unwrap();
    let before_status = cluster.status(&id).unwrap();

    cluster.restart_coordinator().unwrap();

    // Everything stored is still there: the job, its metrics history and its checkpoints.
    let after = cluster.status(&id).unwrap();
    assert_eq!(after.spec_toml, before_status.spec_toml);
    let history = cluster.history(&id).unwrap();
    for m in &before.metrics {
        assert!(
            history
                .metrics
                .iter()
                .any(|h| h.branch == m.branch && h.step == m.step),
            "metric point {} of branch {} lost; before {:?} after {:?}",
            m.step,
            m.branch,
            before
                .metrics
                .iter()
                .map(|m| (m.branch, m.step))
                .collect::<Vec<_>>(),
            history
                .metrics
                .iter()
                .map(|m| (m.branch, m.step))
                .collect::<Vec<_>>()
        );
    }
    for ck in &before_status.checkpoints {
        assert!(
            after
                .checkpoints
                .iter()
                .any(|c| c.checkpoint_id == ck.checkpoint_id && c.sha256 == ck.sha256),
            "checkpoint {} lost",
            ck.checkpoint_id
        );
    }
    let pair = after.latest_pair.expect("the pair survived the crash");
    assert!(pair.step >= first);

    // The same worker processes find the new coordinator by themselves and the job resumes and finishes.
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], LONG)
        .unwrap();
    assert!(done.runs.len() >= 2, "{:?}", done.runs);
    let resumed = &done.runs[1];
    assert!(
        resumed.start_step >= pair.step.min(first),
        "{:?}",
        done.runs
    );
    assert_eq!(done.latest_pair.unwrap().step, STEPS);
    assert!(done.branches.iter().all(|b| b.finished && b.test.is_some()));
    assert_eq!(cluster.workers.len(), 2, "no worker was added by hand");
    for (w, _) in &mut cluster.workers {
        assert!(w.is_running(), "{} exited", w.name);
    }
}

#[test]
fn a_hung_worker_pauses_the_job_until_a_replacement_resumes_it() {
    const STEPS: u64 = 12;
    let mut cluster = Cluster::start("2s").unwrap();
    cluster.add_worker("sup").unwrap();
    let unsup = cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(&tiny_spec("e2e-hang", STEPS, 2)).unwrap();
    wait_for("a checkpoint pair", LONG, || {
        pair_step(&cluster, &id).filter(|&s| s >= 2)
    })
    .unwrap();

    // Frozen, not dead: the TCP connection stays open but nothing is sent.
    cluster.workers[unsup].0.signal("STOP").unwrap();
    let paused = cluster
        .wait_state(&id, &[pb::JobState::Paused], Duration::from_secs(60))
        .unwrap();
    assert!(
        paused.message.contains("stopped heartbeating"),
        "{}",
        paused.message
    );
    let pair = paused.latest_pair.expect("a pair to resume from").step;

    cluster.add_worker("unsup").unwrap();
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], LONG)
        .unwrap();
    assert_eq!(done.runs.len(), 2, "{:?}", done.runs);
    assert_eq!(done.runs[1].start_step, pair);

    // The hung worker wakes up later: its stale assignment is refused and the finished job stays finished.
    cluster.workers[unsup].0.signal("CONT").unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let later = cluster.status(&id).unwrap();
    assert_eq!(later.state, pb::JobState::Succeeded as i32);
    assert_eq!(later.latest_pair.unwrap().step, STEPS);
}

#[test]
fn a_corrupted_checkpoint_is_reported_and_the_previous_pair_is_used() {
    const STEPS: u64 = 12;
    let mut cluster = Cluster::start("2s").unwrap();
    // This time the sup worker is the one that dies (the other tests kill or freeze the unsup one).
    let sup = cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    // Every pair is kept, so the rerun's fresh checkpoint of the corrupt pair's step can be downloaded at the end.
    let spec = tiny_spec("e2e-corrupt", STEPS, 2)
        .replace("[schedule]\n", "[schedule]\nkeep_checkpoints = 100\n");
    assert!(spec.contains("keep_checkpoints = 100"));
    let id = cluster.submit(&spec).unwrap();
    wait_for("two checkpoint pairs", LONG, || {
        pair_step(&cluster, &id).filter(|&s| s >= 4)
    })
    .unwrap();
    cluster.workers[sup].0.kill();
    let paused = cluster
        .wait_state(&id, &[pb::JobState::Paused], Duration::from_secs(60))
        .unwrap();
    let newest = paused.latest_pair.expect("a pair").step;
    assert!(newest >= 4);

    // Flip bytes in the middle of the newest pair's unsup blob, as a failing disk would.
    let blob = cluster.dir.path().join(format!(
        "data/checkpoints/{id}/unsup-{newest:010}-g1.safetensors"
    ));
    let mut bytes = std::fs::read(&blob).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&blob, &bytes).unwrap();

    cluster.add_worker("sup").unwrap();
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], LONG)
        .unwrap();
    let start = done.runs[1].start_step;
    assert!(
        start < newest && start >= 2,
        "resumed at {start}, corrupt pair at {newest}"
    );
    let log = cluster.coordinator.log();
    assert!(log.contains("checkpoint pair unusable"), "{log}");
    // The rerun wrote a fresh checkpoint for that step (generation 2): what is served now verifies.
    let (info, bytes) = cluster
        .download(&id, pb::Branch::Unsup, Some(newest))
        .unwrap();
    assert_eq!(info.generation, 2, "{info:?}");
    use sha2::Digest;
    assert_eq!(hex::encode(sha2::Sha256::digest(&bytes)), info.sha256);
}

/// Half-written blob temp files (`.tmp-*`) anywhere under the blob directory.
fn temp_blobs(cluster: &Cluster) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if e.file_name().to_string_lossy().starts_with(".tmp-") {
                out.push(p);
            }
        }
    }
    let mut out = vec![];
    walk(&cluster.dir.path().join("data/checkpoints"), &mut out);
    out
}

fn checkpoint_ids(s: &pb::JobStatus) -> Vec<(String, String)> {
    let mut v: Vec<_> = s
        .checkpoints
        .iter()
        .map(|c| (c.checkpoint_id.clone(), c.sha256.clone()))
        .collect();
    v.sort();
    v
}

#[test]
fn a_worker_dying_mid_upload_leaves_nothing_and_the_job_resumes_from_the_previous_pair() {
    use pb::upload_checkpoint_request::Part;
    const STEPS: u64 = 10;
    let mut cluster = Cluster::start("2s").unwrap();
    let sup = cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster
        .submit(&tiny_spec("e2e-mid-upload", STEPS, 2))
        .unwrap();
    wait_for("a checkpoint pair", LONG, || {
        pair_step(&cluster, &id).filter(|&s| s >= 2)
    })
    .unwrap();
    cluster.workers[sup].0.kill();
    let paused = cluster
        .wait_state(&id, &[pb::JobState::Paused], Duration::from_secs(60))
        .unwrap();
    let pair = paused.latest_pair.as_ref().expect("a pair").step;
    assert!(pair + 2 <= STEPS, "the job got too far before the kill");
    let before = checkpoint_ids(&paused);

    // A stand-in sup worker on its own runtime (its own process, as far as the coordinator can tell) takes
    // the resumed assignment, starts uploading a checkpoint and dies with the upload half sent.
    let worker_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let endpoint = cluster.endpoint().unwrap();
    let token = mdd_e2e::test_token();
    let assignment = worker_rt
        .block_on(async {
            let ch = endpoint.connect().await?;
            let mut w = pb::worker_service_client::WorkerServiceClient::new(
                mdd_api::auth::with_token(ch, Some(token)),
            );
            let (_, assignment) = mdd_e2e::fake_worker::register_until_assigned(
                &mut w,
                mdd_e2e::fake_worker::registration(pb::Branch::Sup),
            )
            .await?;
            let (tx, rx) = tokio::sync::mpsc::channel(4);
            const SIZE: usize = 4 << 20;
            tx.send(pb::UploadCheckpointRequest {
                part: Some(Part::Header(pb::UploadHeader {
                    job_id: assignment.job_id.clone(),
                    assignment_id: assignment.assignment_id.clone(),
                    branch: pb::Branch::Sup as i32,
                    step: assignment.start_step + 2,
                    size_bytes: SIZE as u64,
                    sha256: "ab".repeat(32),
                })),
            })
            .await?;
            tx.send(pb::UploadCheckpointRequest {
                part: Some(Part::Data(vec![7u8; SIZE / 4].into())),
            })
            .await?;
            // The call runs, its stream open (the sender lives in the task), until the runtime goes below.
            tokio::spawn(async move {
                let _open = tx;
                let _r = w
                    .upload_checkpoint(tokio_stream::wrappers::ReceiverStream::new(rx))
                    .await;
            });
            anyhow::Ok(assignment)
        })
        .unwrap();
    assert_eq!(assignment.start_step, pair);
    // The coordinator has the partial bytes in a temp file, and nothing under a final name.
    let partial = wait_for(
        "the partial upload's temp file",
        Duration::from_secs(30),
        || {
            let t = temp_blobs(&cluster);
            (!t.is_empty()).then_some(t)
        },
    )
    .unwrap();
    // The stand-in dies: its runtime goes, and with it the connection.
    worker_rt.shutdown_background();
    wait_for(
        "the partial blob to be removed",
        Duration::from_secs(30),
        || temp_blobs(&cluster).is_empty().then_some(()),
    )
    .unwrap_or_else(|e| panic!("{e}: {partial:?} still there\n{}", cluster.logs()));
    let after = cluster.status(&id).unwrap();
    assert_eq!(
        checkpoint_ids(&after),
        before,
        "the partial upload was indexed"
    );
    assert_eq!(after.latest_pair.unwrap().step, pair);

    // The stand-in stops heartbeating; a real sup worker replaces it and the job resumes from the same pair.
    cluster.add_worker("sup").unwrap();
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], LONG)
        .unwrap();
    let last = done.runs.last().unwrap();
    assert_eq!(last.start_step, pair, "{:?}", done.runs);
    assert_eq!(done.latest_pair.unwrap().step, STEPS);
    assert!(temp_blobs(&cluster).is_empty());
}

#[test]
fn a_coordinator_dying_mid_blob_write_never_uses_the_half_written_file() {
    const STEPS: u64 = 8;
    // Blobs 1 and 2 are the pair at step 2; the coordinator aborts half-way through the 3rd (step 4).
    let mut cluster = Cluster::start_with(
        "3s",
        Setup {
            first_env: vec![("MDD_FAULT_ABORT_IN_BLOB_WRITE".to_string(), "3".to_string())],
            ..Setup::default()
        },
    )
    .unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster
        .submit(&tiny_spec("e2e-abort-in-blob", STEPS, 2))
        .unwrap();
    wait_for("the coordinator to abort", LONG, || {
        (!cluster.coordinator.is_running()).then_some(())
    })
    .unwrap();
    let log = cluster.coordinator.log();
    assert!(
        log.contains("aborting in the middle of a blob write"),
        "{log}"
    );
    // On disk: the pair at step 2 under its final names, the half-written step-4 blob only as a temp file.
    let job_dir = cluster.dir.path().join(format!("data/checkpoints/{id}"));
    let mut committed: Vec<String> = std::fs::read_dir(&job_dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    committed.sort();
    assert_eq!(
        committed,
        [
            "sup-0000000002-g1.safetensors",
            "unsup-0000000002-g1.safetensors"
        ]
    );
    let half = temp_blobs(&cluster);
    assert!(!half.is_empty(), "no temp file left by the abort");
    assert!(
        half.iter()
            .all(|p| p.to_string_lossy().contains("0000000004")),
        "{half:?}"
    );
    assert!(half.iter().any(|p| std::fs::metadata(p).unwrap().len() > 0));

    // Restarted on the same data dir (without the hook): the temp file is swept, the step-2 pair loads.
    cluster.restart_coordinator().unwrap();
    for p in &half {
        assert!(!p.exists(), "{} survived the restart", p.display());
    }
    let restarted = cluster.coordinator.log();
    assert!(
        restarted.contains("removing a half-written checkpoint blob"),
        "{restarted}"
    );
    let status = cluster.status(&id).unwrap();
    assert_eq!(status.latest_pair.expect("the previous pair").step, 2);
    assert!(
        status.checkpoints.iter().all(|c| c.step == 2),
        "{:?}",
        status.checkpoints
    );
    use sha2::Digest;
    for branch in [pb::Branch::Sup, pb::Branch::Unsup] {
        let (info, bytes) = cluster.download(&id, branch, Some(2)).unwrap();
        assert_eq!(hex::encode(sha2::Sha256::digest(&bytes)), info.sha256);
    }

    // The same workers reconnect; the job resumes from step 2 and finishes.
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], LONG)
        .unwrap();
    assert_eq!(done.runs[1].start_step, 2, "{:?}", done.runs);
    assert_eq!(done.latest_pair.unwrap().step, STEPS);
    assert!(temp_blobs(&cluster).is_empty());
}

#[test]
fn a_client_over_the_rate_limit_is_refused_on_every_connection_it_opens() {
    const RPS: &str = "2";
    const BURST: &str = "10";
    let cluster = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec![
                "--max-rps".into(),
                RPS.into(),
                "--max-burst".into(),
                BURST.into(),
            ],
            ..Setup::default()
        },
    )
    .unwrap();
    let mut noisy = cluster.jobs().unwrap();
    let mut passed = 0;
    let refused = cluster.rt.block_on(async {
        for _ in 0..200 {
            match noisy.list_jobs(pb::ListJobsRequest::default()).await {
                Ok(_) => passed += 1,
                Err(s) => return Some(s),
            }
        }
        None
    });
    let refused = refused.expect("200 calls in a row were never refused");
    assert_eq!(
        refused.code(),
        tonic::Code::ResourceExhausted,
        "{refused:?}"
    );
    assert!(
        refused.message().contains("2 requests per second")
            && refused.message().contains("bursts of 10"),
        "{}",
        refused.message()
    );
    // The burst (and what refilled meanwhile) passed first.
    assert!(passed >= 10, "{passed}");
    // A new connection of the same client (another port, the same IP) gets no fresh bucket: buckets are
    // keyed by the client's IP address. (Clients of other addresses have their own: a unit test of the
    // rate limit shows it, loopback clients here all share 127.0.0.1.)
    let mut again = cluster.jobs().unwrap();
    let fresh = cluster
        .rt
        .block_on(again.list_jobs(pb::ListJobsRequest::default()));
    assert!(
        matches!(&fresh, Err(s) if s.code() == tonic::Code::ResourceExhausted),
        "{fresh:?}"
    );
    // After a pause the noisy connection's bucket has refilled.
    std::thread::sleep(Duration::from_millis(1200));
    cluster
        .rt
        .block_on(noisy.list_jobs(pb::ListJobsRequest::default()))
        .unwrap();
    let log = cluster.coordinator.log();
    assert!(log.contains("over the request-rate limit"), "{log}");
}
