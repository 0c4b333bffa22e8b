//! Kill the unsup worker in the middle of a mutual job, start a new one, and see the job resume from the
//! newest checkpoint pair and finish.

use mdd_api::pb;
use mdd_e2e::{tiny_spec, wait_for, Cluster};
use std::time::Duration;

const STEPS: u64 = 12;

#[test]
fn a_killed_worker_is_replaced_and_the_job_resumes_from_the_newest_pair() {
    let mut cluster = Cluster::start("2s").unwrap();
    cluster.add_worker("sup").unwrap();
    let unsup = cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(&tiny_spec("e2e-resume", STEPS, 2)).unwrap();

    // Wait for a first complete pair, then kill the unsup worker (SIGKILL, like a crash).
    let first_pair = wait_for("a checkpoint pair", Duration::from_secs(600), || {
        let s = cluster.status(&id).ok()?;
        s.latest_pair
            .as_ref()
            .map(|p| p.step)
            .filter(|&step| step >= 2)
    })
    .unwrap();
    assert!(first_pair < STEPS, "the job finished before the kill");
    cluster.workers[unsup].0.kill();

    let paused = cluster
        .wait_state(&id, &[pb::JobState::Paused], Duration::from_secs(60))
        .unwrap();
    assert!(
        paused.message.contains("stopped heartbeating"),
        "{}",
        paused.message
    );
    let pair = paused
        .latest_pair
        .expect("the pair seen before the kill is still there");
    assert!(
        pair.step >= first_pair && pair.step < STEPS,
        "pair at {}",
        pair.step
    );

    cluster.add_worker("unsup").unwrap();
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], Duration::from_secs(600))
        .unwrap();
    assert_eq!(done.runs.len(), 2, "{:?}", done.runs);
    assert_eq!(done.runs[1].start_step, pair.step, "{:?}", done.runs);
    assert!(done.runs[1].reason.contains("resumed"), "{:?}", done.runs);
    assert!(done.exchanges >= STEPS, "{} exchanges", done.exchanges);
    let last = done.latest_pair.expect("a final pair");
    assert_eq!((last.step, last.generation), (STEPS, 2));
    assert!(done.branches.iter().all(|b| b.finished && b.test.is_some()));
    let logs = cluster.logs();
    assert!(logs.contains("resumed from checkpoint"), "{logs}");
}
