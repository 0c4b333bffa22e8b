//! A sweep through real processes: one `coordinator submit` of a sweep file queues rows × seeds jobs that run
//! side by side on two worker pairs; `coordinator report` and the dashboard's comparison page summarise them
//! per row over seeds; a second submission of the same sweep, and a sweep with a bad row, store nothing.

use mdd_api::pb;
use mdd_common::spec::JobSpec;
use mdd_e2e::{http_get, Cluster};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

const STEPS: u64 = 4;

fn sweep_file(name: &str, second_variant: &str) -> String {
    format!(
        r#"[sweep]
name = "{name}"
seeds = [1, 2]

[base]
kind = "mutual"

[base.dataset]
source = "synthetic"
width = 96
height = 64
drives = 4
test_drives = 2
frames_per_drive = 6
val_limit = 2

[base.model]
encoder_width = 0.125
decoder_width = 0.25

[base.schedule]
steps = {STEPS}
batch_size = 2
lr = 1e-3
metrics_every = 1
checkpoint_every = {STEPS}
eval_every = {STEPS}
exchange_timeout_s = 60.0

[[row]]
name = "D"
set = {{ "loss.unprojected_filtering" = false, "sup.augment.instance_noise" = false }}

[[row]]
name = "UT"
set = {{ "loss.distill_variant" = "{second_variant}" }}
"#
    )
}

fn list(cluster: &Cluster) -> Vec<pb::JobStatus> {
    let mut c = cluster.jobs().unwrap();
    cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs
}

/// One job with its spec (the list leaves specs out).
fn get(cluster: &Cluster, job_id: &str) -> pb::JobStatus {
    let mut c = cluster.jobs().unwrap();
    cluster
        .rt
        .block_on(c.get_job(pb::GetJobRequest {
            job_id: job_id.to_string(),
        }))
        .unwrap()
        .into_inner()
}

fn job_count(cluster: &Cluster) -> usize {
    list(cluster).len()
}

#[test]
fn one_submission_queues_a_sweep_spread_over_the_pool_and_summarised_per_row() {
    let mut cluster = Cluster::start("10s").unwrap();
    for _ in 0..2 {
        cluster.add_worker("sup").unwrap();
        cluster.add_worker("unsup").unwrap();
    }
    let dir = cluster.dir.path().to_path_buf();
    let file = dir.join("sweep.toml");
    std::fs::write(&file, sweep_file("e2e-abl", "ut")).unwrap();
    let out = cluster.cli(&["submit", file.to_str().unwrap()]).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ids: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(ids.len(), 4, "2 rows × 2 seeds: {ids:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("e2e-abl"));

    // Follow the jobs: with two pairs, two of them train at the same time.
    let mut most_running = 0;
    let started = Instant::now();
    let jobs = loop {
        let jobs = list(&cluster);
        let running = jobs
            .iter()
            .filter(|j| j.state == pb::JobState::Running as i32)
            .count();
        most_running = most_running.max(running);
        if jobs
            .iter()
            .all(|j| j.state == pb::JobState::Succeeded as i32)
        {
            break jobs;
        }
        assert!(
            !jobs.iter().any(|j| matches!(
                pb::JobState::try_from(j.state),
                Ok(pb::JobState::Failed | pb::JobState::Cancelled)
            )),
            "a sweep job ended badly: {jobs:?}\n{}",
            cluster.logs()
        );
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "the sweep did not finish: {jobs:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(most_running, 2, "the sweep's jobs did not run side by side");

    // Each job carries its row and seed, and differs from its row's other seed only in name and seed.
    let mut members = BTreeSet::new();
    let mut specs = std::collections::BTreeMap::new();
    for j in &jobs {
        let m = j.sweep.as_ref().expect("a sweep member");
        assert_eq!(m.sweep, "e2e-abl");
        assert_eq!(j.name, format!("e2e-abl.{}.s{}", m.row, m.seed));
        members.insert((m.row.clone(), m.seed));
        let spec = JobSpec::from_toml(&get(&cluster, &j.job_id).spec_toml).unwrap();
        assert_eq!(spec.seed, m.seed);
        match m.row.as_str() {
            "D" => {
                assert!(!spec.loss.unprojected_filtering);
                assert!(!spec.sup.augment.instance_noise);
                assert_eq!(
                    spec.loss.distill_variant,
                    mdd_common::spec::DistillVariant::Uw
                );
            }
            "UT" => {
                assert!(spec.loss.unprojected_filtering);
                assert!(spec.sup.augment.instance_noise);
                assert_eq!(
                    spec.loss.distill_variant,
                    mdd_common::spec::DistillVariant::Ut
                );
            }
            other => panic!("unexpected row {other}"),
        }
        for b in &j.branches {
            assert!(b.test.is_some(), "{}: no test evaluation", j.job_id);
        }
        specs.insert((m.row.clone(), m.seed), spec);
    }
    let expected: BTreeSet<(String, u64)> = [("D", 1), ("D", 2), ("UT", 1), ("UT", 2)]
        .into_iter()
        .map(|(r, s)| (r.to_string(), s))
        .collect();
    assert_eq!(members, expected);
    let mut d1 = specs[&("D".to_string(), 1)].clone();
    let d2 = &specs[&("D".to_string(), 2)];
    d1.seed = d2.seed;
    d1.name = d2.name.clone();
    assert_eq!(&d1, d2);

    // The report: per row and branch, two seeds each, as JSON and as a Markdown table.
    let out = cluster.cli(&["report", "e2e-abl", "--json"]).unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let lines = report["lines"].as_array().unwrap();
    assert_eq!(lines.len(), 4, "{report}");
    for l in lines {
        assert_eq!(l["seeds"].as_array().unwrap().len(), 2, "{l}");
        let abs_rel = &l["stats"]["abs_rel"];
        assert_eq!(abs_rel["n"], 2);
        let (mean, min, max) = (
            abs_rel["mean"].as_f64().unwrap(),
            abs_rel["min"].as_f64().unwrap(),
            abs_rel["max"].as_f64().unwrap(),
        );
        assert!(min <= mean && mean <= max && mean > 0.0, "{l}");
    }
    assert_eq!(report["states"]["succeeded"], 4);
    let out = cluster.cli(&["report", "e2e-abl"]).unwrap();
    let md = String::from_utf8(out.stdout).unwrap();
    assert!(md.contains("| row | branch | seeds | abs_rel ↓"), "{md}");
    assert!(
        md.contains("| D | sup | 2 |") && md.contains("| UT | unsup | 2 |"),
        "{md}"
    );
    let out = cluster.cli(&["report", "no-such-sweep"]).unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-sweep"));

    // The dashboard groups the sweep: its comparison lists the four jobs and the per-row summary.
    let (code, body) = http_get(cluster.http, "/api/compare?sweep=e2e-abl").unwrap();
    assert_eq!(code, 200, "{body}");
    let c: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(c["rows"].as_array().unwrap().len(), 4);
    assert_eq!(c["summary"].as_array().unwrap().len(), 4);
    assert_eq!(c["sweeps"], serde_json::json!(["e2e-abl"]));
    let (code, _) = http_get(cluster.http, "/api/compare?sweep=nope").unwrap();
    assert_eq!(code, 404);
    let (code, page) = http_get(cluster.http, "/compare?sweep=e2e-abl").unwrap();
    assert_eq!(code, 200);
    assert!(page.contains("id=\"summary\""));

    // In a browser (when chromium is installed; the dashboard test insists on it in CI): the page draws the
    // summary, one line per row and branch, each metric as mean ± sd.
    if let Some(chromium) = mdd_e2e::cdp::find_chromium() {
        let mut b = mdd_e2e::cdp::Browser::launch(&chromium).unwrap();
        b.log_in(cluster.http, mdd_e2e::TEST_TOKEN, "/compare?sweep=e2e-abl")
            .unwrap();
        b.wait_until(
            "the sweep summary",
            Duration::from_secs(30),
            "!document.getElementById('sweep-panel').hidden \
             && document.querySelectorAll('#summary tbody tr').length === 4 \
             && document.querySelectorAll('#table tbody tr').length === 4",
        )
        .unwrap();
        let lines = b
            .eval("[...document.querySelectorAll('#summary tbody tr')].map((r) => r.innerText)")
            .unwrap();
        for l in lines.as_array().unwrap() {
            let text = l.as_str().unwrap();
            assert!(text.contains('±') && text.contains('2'), "{text}");
        }
        let link = b
            .eval("[...document.querySelectorAll('#sweeps a')].map((a) => a.textContent)")
            .unwrap();
        assert_eq!(link, serde_json::json!(["e2e-abl"]));
        assert!(
            b.exceptions.is_empty(),
            "JavaScript exceptions: {:?}",
            b.exceptions
        );
    }

    // The same sweep again, and a sweep with a bad row: refused, nothing stored.
    let before = job_count(&cluster);
    let out = cluster.cli(&["submit", file.to_str().unwrap()]).unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("already submitted"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&file, sweep_file("e2e-bad", "utx")).unwrap();
    let out = cluster.cli(&["submit", file.to_str().unwrap()]).unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("InvalidArgument") && err.contains("row[1] (UT)"),
        "{err}"
    );
    assert_eq!(job_count(&cluster), before);
}
