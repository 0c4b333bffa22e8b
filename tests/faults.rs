//! Faults injected on loopback: the coordinator killed and restarted on its data dir, a worker that hangs
//! (frozen with SIGSTOP: its connection stays, its heartbeats stop), and a corrupted checkpoint blob. Each
//! time the job finishes and nothing stored is lost.

use common::pb;
use mdd_e2e::{tiny_spec, wait_for, Cluster};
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
    let id = cluster
        .submit(&tiny_spec("e2e-coord-crash", STEPS, 2))
        .unwrap();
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
    let id = cluster.submit(&tiny_spec("e2e-corrupt", STEPS, 2)).unwrap();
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
