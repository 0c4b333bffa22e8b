//! `GET /metrics`: the coordinator in Prometheus text format — jobs by state, each job's steps, latest losses,
//! learning rate, step time, exchange wait and validation metrics, the exchange latency histogram, workers
//! by branch and state, and what the service refused.

use super::exposition::Exposition;
use super::progress::ProgressTracker;
use super::views::{self, JobSummary};
use crate::error::CoordError;
use crate::state::Coordinator;
use crate::store::records::{JobState, MetricRecord};

const JOB_STATES: [JobState; 6] = [
    JobState::Queued,
    JobState::Running,
    JobState::Paused,
    JobState::Succeeded,
    JobState::Failed,
    JobState::Cancelled,
];
const WORKER_STATES: [&str; 3] = ["idle", "training", "lost"];

pub fn render(core: &Coordinator, progress: &ProgressTracker) -> Result<String, CoordError> {
    let jobs = views::job_summaries(core, progress)?;
    let workers = views::worker_summaries(core, progress);
    let mut e = Exposition::default();

    e.family("mdd_jobs", "gauge", "Jobs by state.");
    for s in JOB_STATES {
        let n = jobs.iter().filter(|j| j.state == s.as_str()).count();
        e.sample("mdd_jobs", &[("state", s.as_str())], n as f64);
    }
    e.family(
        "mdd_job_info",
        "gauge",
        "One series per job naming it (value 1).",
    );
    for j in &jobs {
        e.sample(
            "mdd_job_info",
            &[
                ("job", &j.id),
                ("name", &j.name),
                ("kind", j.kind),
                ("state", j.state),
            ],
            1.0,
        );
    }
    e.family(
        "mdd_job_steps_planned",
        "gauge",
        "Training steps a job runs in all.",
    );
    for j in &jobs {
        e.sample(
            "mdd_job_steps_planned",
            &[("job", &j.id)],
            j.steps_total as f64,
        );
    }
    e.family(
        "mdd_job_step",
        "gauge",
        "Training steps a job's branch has completed.",
    );
    for j in &jobs {
        for b in &j.branches {
            e.sample(
                "mdd_job_step",
                &[("job", &j.id), ("branch", b.branch.as_str())],
                b.step as f64,
            );
        }
    }
    e.family(
        "mdd_job_exchanges_total",
        "counter",
        "Completed prediction exchanges of a job, over all its runs.",
    );
    for j in &jobs {
        e.sample(
            "mdd_job_exchanges_total",
            &[("job", &j.id)],
            j.exchanges as f64,
        );
    }
    write_latest_points(&mut e, progress);
    write_validation(&mut e, &jobs);

    e.family(
        "mdd_exchange_latency_seconds",
        "histogram",
        "How long each successful exchange arrival waited in the coordinator for its answer.",
    );
    e.histogram(
        "mdd_exchange_latency_seconds",
        &[],
        &core.rendezvous.latency.snapshot(),
    );
    e.family(
        "mdd_exchanges_waiting",
        "gauge",
        "Exchange arrivals waiting for their peer now.",
    );
    e.sample(
        "mdd_exchanges_waiting",
        &[],
        core.rendezvous.waiting() as f64,
    );

    e.family(
        "mdd_workers",
        "gauge",
        "Registered workers by branch and state.",
    );
    for b in ["sup", "unsup"] {
        for s in WORKER_STATES {
            let n = workers
                .iter()
                .filter(|w| w.branch.as_str() == b && w.state == s)
                .count();
            e.sample("mdd_workers", &[("branch", b), ("state", s)], n as f64);
        }
    }
    e.family(
        "mdd_worker_heartbeat_age_seconds",
        "gauge",
        "Seconds since a worker's last heartbeat.",
    );
    for w in &workers {
        e.sample(
            "mdd_worker_heartbeat_age_seconds",
            &[("worker", &w.id), ("branch", w.branch.as_str())],
            w.heartbeat_age_s,
        );
    }
    write_refusals(&mut e, core);
    Ok(e.finish())
}

/// What the service refused, and the connections it holds.
fn write_refusals(e: &mut Exposition, core: &Coordinator) {
    use crate::state::refusals::Reason;
    e.family(
        "mdd_refused_total",
        "counter",
        "Refused gRPC calls (unauthenticated, rate_limited), gRPC connections (connection_limit, handshake_timeout) and dashboard event streams (event_streams).",
    );
    for r in Reason::ALL {
        e.sample(
            "mdd_refused_total",
            &[("reason", r.as_str())],
            core.refusals.count(r) as f64,
        );
    }
    e.family(
        "mdd_grpc_connections",
        "gauge",
        "gRPC connections held now.",
    );
    e.sample("mdd_grpc_connections", &[], core.connections.count() as f64);
}

/// A gauge family of one scalar of a metric point: (name, help, the value).
type Scalar = (&'static str, &'static str, fn(&MetricRecord) -> f64);

/// The newest reported point of each (job, branch): every loss term, learning rate, step time, exchange wait,
/// data wait.
fn write_latest_points(e: &mut Exposition, progress: &ProgressTracker) {
    let latest = progress.all_latest();
    e.family(
        "mdd_job_loss",
        "gauge",
        "Latest reported value of each loss term of a job's branch.",
    );
    for m in &latest {
        for (term, v) in &m.losses {
            e.sample(
                "mdd_job_loss",
                &[
                    ("job", &m.job_id),
                    ("branch", m.branch.as_str()),
                    ("term", term),
                ],
                *v,
            );
        }
    }
    let scalars: [Scalar; 4] = [
        (
            "mdd_job_learning_rate",
            "Latest learning rate of a job's branch.",
            |m| m.lr,
        ),
        (
            "mdd_job_step_seconds",
            "Duration of the latest reported training step of a job's branch.",
            |m| m.step_ms / 1e3,
        ),
        (
            "mdd_job_exchange_wait_seconds",
            "Time the latest reported step of a job's branch waited for its peer's predictions.",
            |m| m.exchange_ms / 1e3,
        ),
        (
            "mdd_job_data_wait_seconds",
            "Time the latest reported step of a job's branch waited for its training batch.",
            |m| m.data_wait_ms / 1e3,
        ),
    ];
    for (name, help, get) in scalars {
        e.family(name, "gauge", help);
        for m in &latest {
            e.sample(
                name,
                &[("job", &m.job_id), ("branch", m.branch.as_str())],
                get(m),
            );
        }
    }
}

fn write_validation(e: &mut Exposition, jobs: &[JobSummary]) {
    e.family(
        "mdd_job_val_metric",
        "gauge",
        "Newest validation metrics of a job's branch (the 7 depth metrics, AUSE/AURG when present).",
    );
    for j in jobs {
        for b in &j.branches {
            let Some(v) = &b.last_val else { continue };
            for (metric, value) in &v.metrics {
                e.sample(
                    "mdd_job_val_metric",
                    &[
                        ("job", &j.id),
                        ("branch", b.branch.as_str()),
                        ("metric", metric),
                    ],
                    *value,
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::testing::coordinator;
    use crate::state::workers::{EvalResult, HeartbeatAnswer, StepMetrics, WorkerInfo};
    use crate::store::records::EvalSplit;
    use mdd_common::spec::Branch;
    use prom_text_format_parser::{Scrape, Type};
    use std::collections::BTreeMap;
    use std::time::{Duration, Instant};

    /// (family, kind, labels, value) of one parsed sample.
    type Flat<'a> = (&'a str, Type, Vec<(&'a str, &'a str)>, f64);

    fn info(branch: Branch) -> WorkerInfo {
        WorkerInfo {
            branch,
            device: "cpu".into(),
            version: "test".into(),
            hostname: "h".into(),
            threads: 1,
        }
    }

    #[test]
    fn the_text_parses_and_holds_every_series_the_dashboard_promises() {
        let (_dir, c) = coordinator(Duration::from_secs(5));
        let progress = ProgressTracker::default();
        let t0 = Instant::now();
        let running = c.submit("name = \"m\"\n[schedule]\nsteps = 5\n").unwrap();
        c.submit("name = \"queued q+1\"\n[schedule]\nsteps = 3\n")
            .unwrap();
        let sup = c.register(info(Branch::Sup), t0).unwrap();
        c.register(info(Branch::Unsup), t0).unwrap();
        c.register(info(Branch::Unsup), t0).unwrap();
        let HeartbeatAnswer::Assign { assignment, .. } = c.heartbeat(&sup, "", 0, t0).unwrap()
        else {
            panic!("no assignment")
        };
        let losses: BTreeMap<String, f64> = [
            ("L_S,u".to_string(), 0.75),
            ("L_S,u'".to_string(), 0.5),
            ("total".to_string(), 1.25),
        ]
        .into();
        c.record_metrics(
            &running,
            &assignment.id,
            StepMetrics {
                step: 0,
                losses,
                lr: 1e-4,
                step_ms: 250.0,
                exchange_ms: 20.0,
                data_wait_ms: 7.5,
                non_finite: false,
            },
            None,
            None,
        )
        .unwrap();
        let (metrics, _) = c.history(&running).unwrap();
        progress.observe(&metrics[0]);
        c.record_eval(
            &running,
            &assignment.id,
            EvalResult {
                step: 0,
                split: EvalSplit::Val,
                metrics: [("abs_rel".to_string(), 0.3), ("a1".to_string(), 0.6)].into(),
                images: 2,
            },
        )
        .unwrap();
        c.rendezvous.latency.observe(0.003);

        let text = render(&c, &progress).unwrap();
        let scrape = Scrape::parse(&text).unwrap_or_else(|e| panic!("{e:?}\n{text}"));
        let samples: Vec<Flat> = scrape
            .metrics
            .iter()
            .flat_map(|m| {
                m.samples.iter().map(move |s| {
                    let labels = s
                        .labels
                        .iter()
                        .map(|l| (l.key.as_str(), l.value.as_str()))
                        .collect();
                    (m.name.as_str(), m.kind, labels, s.value.value.as_f64())
                })
            })
            .collect();
        let find = |name: &str, want: &[(&str, &str)]| -> Vec<f64> {
            samples
                .iter()
                .filter(|(n, _, labels, _)| *n == name && want.iter().all(|w| labels.contains(w)))
                .map(|(_, _, _, v)| *v)
                .collect()
        };
        let kind = |name: &str| {
            scrape
                .metrics
                .iter()
                .find(|m| m.name == name)
                .map(|m| m.kind)
        };
        assert_eq!(kind("mdd_jobs"), Some(Type::Gauge));
        assert_eq!(find("mdd_jobs", &[("state", "running")]), vec![1.0]);
        assert_eq!(find("mdd_jobs", &[("state", "queued")]), vec![1.0]);
        assert_eq!(find("mdd_jobs", &[("state", "failed")]), vec![0.0]);
        assert_eq!(
            find("mdd_job_step", &[("job", &running), ("branch", "sup")]),
            vec![1.0]
        );
        assert_eq!(
            find("mdd_job_steps_planned", &[("job", &running)]),
            vec![5.0]
        );
        assert_eq!(kind("mdd_job_exchanges_total"), Some(Type::Counter));
        // A label value with a comma and a quote mark: the loss term names of the paper.
        assert_eq!(
            find(
                "mdd_job_loss",
                &[("job", &running), ("branch", "sup"), ("term", "L_S,u'")]
            ),
            vec![0.5]
        );
        assert_eq!(find("mdd_job_loss", &[("term", "total")]), vec![1.25]);
        assert_eq!(
            find("mdd_job_step_seconds", &[("branch", "sup")]),
            vec![0.25]
        );
        assert_eq!(
            find("mdd_job_exchange_wait_seconds", &[("branch", "sup")]),
            vec![0.02]
        );
        assert_eq!(
            find("mdd_job_data_wait_seconds", &[("branch", "sup")]),
            vec![0.0075]
        );
        assert_eq!(
            find("mdd_job_learning_rate", &[("branch", "sup")]),
            vec![1e-4]
        );
        assert_eq!(
            find(
                "mdd_job_val_metric",
                &[("branch", "sup"), ("metric", "abs_rel")]
            ),
            vec![0.3]
        );
        assert_eq!(
            find("mdd_workers", &[("branch", "sup"), ("state", "training")]),
            vec![1.0]
        );
        // One unsup worker was given the job; the other waits.
        assert_eq!(
            find("mdd_workers", &[("branch", "unsup"), ("state", "training")]),
            vec![1.0]
        );
        assert_eq!(
            find("mdd_workers", &[("branch", "unsup"), ("state", "idle")]),
            vec![1.0]
        );
        assert_eq!(find("mdd_job_info", &[("name", "queued q+1")]), vec![1.0]);
        // The histogram: one observation of 3 ms lands in the 4 ms bucket, not the 2 ms one.
        assert_eq!(kind("mdd_exchange_latency_seconds"), Some(Type::Histogram));
        assert_eq!(
            find("mdd_exchange_latency_seconds", &[("le", "0.002")]),
            vec![0.0]
        );
        assert_eq!(
            find("mdd_exchange_latency_seconds", &[("le", "0.004")]),
            vec![1.0]
        );
        assert_eq!(
            find("mdd_exchange_latency_seconds", &[("le", "+Inf")]),
            vec![1.0]
        );
        assert!(
            text.contains("mdd_exchange_latency_seconds_count 1\n"),
            "{text}"
        );
    }
}
