//! The service's limits, through the real coordinator: a sweep `set` path deeper than the spec, specs that can
//! never run, the job quota, paginated lists, deleting and pruning finished jobs, idle and excess TCP
//! connections, floods of unauthenticated calls (counted in `/metrics`, logged in aggregate), the standard
//! health service without the token, reflection in both versions, and a crash-looping job's restart limit.

use mdd_api::auth::with_token;
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use mdd_e2e::fake_worker::{
    keep_heartbeating, register_until_assigned, registration, WorkerClient,
};
use mdd_e2e::{http_get, test_token, Cluster, Setup};
use std::io::Read;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tonic::Code;

fn tiny(name: &str) -> String {
    format!("name = \"{name}\"\nkind = \"sup_only\"\n[dataset]\nwidth = 64\nheight = 64\n[schedule]\nsteps = 4\nbatch_size = 1\n")
}

fn start(args: &[&str]) -> Cluster {
    Cluster::start_with(
        "1s",
        Setup {
            serve_args: args.iter().map(|s| s.to_string()).collect(),
            ..Setup::default()
        },
    )
    .unwrap()
}

/// `mdd_refused_total{reason="…"}` in `/metrics`.
fn refused(cluster: &Cluster, reason: &str) -> f64 {
    let (code, body) = http_get(cluster.http, "/metrics").unwrap();
    assert_eq!(code, 200);
    let key = format!("mdd_refused_total{{reason=\"{reason}\"}} ");
    body.lines()
        .find_map(|l| l.strip_prefix(&key))
        .unwrap_or_else(|| panic!("no {key} in /metrics:\n{body}"))
        .trim()
        .parse()
        .unwrap()
}

#[test]
fn a_sweep_path_deeper_than_the_spec_is_refused_and_the_coordinator_survives() {
    let mut cluster = start(&[]);
    let mut c = cluster.jobs().unwrap();
    // The probe's 4 KB file: a `set` key of 2000 components.
    let deep = vec!["a"; 2000].join(".");
    let sweep = format!(
        "[sweep]\nname = \"deep\"\nseeds = [1]\n[base]\nkind = \"sup_only\"\n[[row]]\nname = \"x\"\nset = {{ \"{deep}\" = 1 }}\n"
    );
    for _ in 0..3 {
        let e = cluster
            .rt
            .block_on(c.submit_sweep(pb::SubmitSweepRequest {
                sweep_toml: sweep.clone(),
            }))
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert!(
            e.message().contains("is not a table of the job spec"),
            "{}",
            e.message()
        );
        assert!(e.message().len() < 1000, "{}", e.message().len());
    }
    assert!(cluster.coordinator.is_running(), "{}", cluster.logs());
    let jobs = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner();
    assert!(jobs.jobs.is_empty());
}

#[test]
fn specs_that_can_never_run_are_refused_at_submission_naming_the_fields() {
    let cluster = start(&[]);
    for (spec, field, says) in [
        // The exchange of 16 × 1024 × 1024 × 2 maps × f16 is over the gRPC message limit.
        (
            "kind = \"mutual\"\n[dataset]\nwidth = 1024\nheight = 1024\n[schedule]\nbatch_size = 16\n",
            "schedule.batch_size",
            "gRPC message limit",
        ),
        (
            "kind = \"mutual\"\n[dataset]\nwidth = 4096\nheight = 4096\n[schedule]\nbatch_size = 256\n",
            "schedule.batch_size",
            "gRPC message limit",
        ),
        // No exchange, but a step of 256 × 640 × 192 does not fit the default worker memory.
        (
            "kind = \"sup_only\"\n[schedule]\nbatch_size = 256\n",
            "schedule.batch_size",
            "--worker-memory-gib",
        ),
    ] {
        let e = cluster.submit(spec).unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert!(
            e.message().contains(field) && e.message().contains(says),
            "{}",
            e.message()
        );
    }
    let mut c = cluster.jobs().unwrap();
    let jobs = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs;
    assert!(jobs.is_empty(), "a refused spec was stored");
}

#[test]
fn lists_are_paged_the_quota_is_named_and_finished_jobs_can_be_deleted_and_pruned() {
    const QUOTA: usize = 130;
    let cluster = start(&["--max-jobs", &QUOTA.to_string()]);
    let mut c = cluster.jobs().unwrap();
    // The probe padded its specs with a long decay list (every status carried it): refused now.
    let steps: Vec<String> = (1..=10_000).map(|i| i.to_string()).collect();
    let padded = format!("{}lr_decay_steps = [{}]\n", tiny("padded"), steps.join(","));
    let e = cluster.submit(&padded).unwrap_err();
    assert!(
        e.message().contains("schedule.lr_decay_steps"),
        "{}",
        e.message()
    );
    // Fill the quota over one connection.
    let ids: Vec<String> = cluster.rt.block_on(async {
        let mut ids = Vec::new();
        for i in 0..QUOTA {
            let r = c
                .submit_job(pb::SubmitJobRequest {
                    spec_toml: tiny(&format!("j{i}")),
                })
                .await
                .unwrap();
            ids.push(r.into_inner().job_id);
        }
        ids
    });
    let e = cluster.submit(&tiny("one-too-many")).unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("--max-jobs"), "{}", e.message());
    // Pages of 100 then 30, without specs; the page size is capped.
    let first = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner();
    assert_eq!(first.jobs.len(), 100);
    assert!(first.jobs.iter().all(|j| j.spec_toml.is_empty()));
    let second = cluster
        .rt
        .block_on(c.list_jobs(pb::ListJobsRequest {
            page_size: 100_000,
            page_token: first.next_page_token.clone(),
        }))
        .unwrap()
        .into_inner();
    assert_eq!(second.jobs.len(), QUOTA - 100);
    assert!(second.next_page_token.is_empty());
    assert!(second
        .jobs
        .iter()
        .all(|j| j.spec_toml.is_empty() && j.checkpoints.is_empty()));
    // The CLI lists them all, page by page.
    let out = cluster.cli(&["jobs"]).unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(ids.iter().all(|id| text.contains(id.as_str())), "{text}");
    // A queued job cannot be deleted; cancelled, it can, with everything stored for it.
    let out = cluster.cli(&["delete", &ids[0]]).unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("only finished jobs"), "{err}");
    for id in &ids[..3] {
        assert!(cluster.cli(&["cancel", id]).unwrap().status.success());
    }
    let out = cluster.cli(&["delete", &ids[0]]).unwrap();
    assert!(out.status.success(), "{out:?}");
    let e = cluster
        .rt
        .block_on(c.get_job(pb::GetJobRequest {
            job_id: ids[0].clone(),
        }))
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    // Prune: the two other cancelled jobs go, the queued ones stay; there is room again.
    let out = cluster.cli(&["prune", "--older-than", "0s"]).unwrap();
    assert!(out.status.success(), "{out:?}");
    let pruned = String::from_utf8_lossy(&out.stdout);
    assert_eq!(pruned.lines().collect::<Vec<_>>(), vec![&ids[1], &ids[2]]);
    cluster.submit(&tiny("room-again")).unwrap();
}

#[test]
fn idle_and_excess_connections_are_closed() {
    let cluster = start(&["--max-connections", "50", "--handshake-timeout", "1s"]);
    let t0 = Instant::now();
    // 500 TCP connections that never send a byte.
    let mut idle: Vec<TcpStream> = (0..500)
        .map(|_| TcpStream::connect(cluster.grpc).unwrap())
        .collect();
    let mut closed = 0;
    for s in &mut idle {
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        // The server may send its HTTP/2 settings first: read to the end of the stream.
        let mut b = [0u8; 256];
        loop {
            match s.read(&mut b) {
                Ok(0) => break closed += 1,
                Ok(_) => continue,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => break,
                Err(_) => break closed += 1,
            }
        }
    }
    assert_eq!(closed, 500);
    assert!(t0.elapsed() < Duration::from_secs(8), "{:?}", t0.elapsed());
    // Each was refused over the cap or closed at its handshake deadline.
    let (cap, deadline) = (
        refused(&cluster, "connection_limit"),
        refused(&cluster, "handshake_timeout"),
    );
    assert!(cap >= 1.0 && deadline >= 1.0, "{cap} {deadline}");
    assert_eq!(cap + deadline, 500.0);
    // Real clients still get in.
    cluster.submit(&tiny("after")).unwrap();
}

#[test]
fn a_flood_of_unauthenticated_calls_is_counted_and_logged_in_a_few_lines() {
    let cluster = start(&[]);
    let mut anonymous = cluster.jobs_with(None).unwrap();
    let codes = cluster.rt.block_on(async {
        let mut codes = Vec::new();
        for _ in 0..2400 {
            let e = anonymous
                .list_jobs(pb::ListJobsRequest::default())
                .await
                .unwrap_err();
            codes.push(e.code());
        }
        codes
    });
    assert!(codes
        .iter()
        .all(|c| matches!(c, Code::Unauthenticated | Code::ResourceExhausted)));
    let total = refused(&cluster, "unauthenticated") + refused(&cluster, "rate_limited");
    assert_eq!(total, 2400.0);
    let log = cluster.coordinator.log();
    let lines = log.lines().filter(|l| l.contains("WARN")).count();
    assert!(lines <= 6, "{lines} warning lines:\n{log}");
    assert!(!log.contains(mdd_e2e::TEST_TOKEN));
}

#[test]
fn health_answers_without_the_token_and_reflection_speaks_v1alpha() {
    let cluster = start(&[]);
    let endpoint = cluster.endpoint().unwrap();
    cluster.rt.block_on(async {
        use tonic_health::pb::health_check_response::ServingStatus;
        use tonic_health::pb::health_client::HealthClient;
        use tonic_health::pb::HealthCheckRequest;
        let ch = endpoint.connect().await.unwrap();
        let mut h = HealthClient::new(ch.clone());
        for service in ["", "mdd.v1.JobService", "mdd.v1.WorkerService"] {
            let r = h
                .check(HealthCheckRequest {
                    service: service.into(),
                })
                .await
                .unwrap()
                .into_inner();
            assert_eq!(r.status, ServingStatus::Serving as i32, "{service}");
        }
        // v1alpha reflection, as older tools speak it: with the token it lists the services.
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1alpha::ServerReflectionRequest;
        let req = || ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut anonymous = ServerReflectionClient::new(with_token(ch.clone(), None));
        let e = anonymous
            .server_reflection_info(tokio_stream::iter([req()]))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated);
        let mut c = ServerReflectionClient::new(with_token(ch, Some(test_token())));
        let mut answers = c
            .server_reflection_info(tokio_stream::iter([req()]))
            .await
            .unwrap()
            .into_inner();
        use tokio_stream::StreamExt;
        let first = answers.next().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(l)) = first.message_response else {
            panic!("{first:?}")
        };
        let names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
        for s in [
            "mdd.v1.JobService",
            "mdd.v1.WorkerService",
            "grpc.health.v1.Health",
        ] {
            assert!(names.iter().any(|n| n == s), "{s}: {names:?}");
        }
    });
    // v1 still answers too.
    let v1 = cluster.reflected_services().unwrap();
    assert!(v1.iter().any(|n| n == "mdd.v1.JobService"), "{v1:?}");
}

/// A fake worker of `branch`, assigned a job and heartbeating for it until the returned task is aborted.
async fn assigned_worker(
    cluster: &Cluster,
    branch: pb::Branch,
) -> (pb::Assignment, tokio::task::JoinHandle<()>) {
    let ch = cluster.endpoint().unwrap().connect().await.unwrap();
    let mut c: WorkerClient = WorkerServiceClient::new(with_token(ch, Some(test_token())));
    let (id, a) = register_until_assigned(&mut c, registration(branch))
        .await
        .unwrap();
    let alive = keep_heartbeating(c, id, &a);
    (a, alive)
}

#[test]
fn a_job_whose_workers_keep_dying_fails_after_its_restart_limit() {
    // Heartbeat timeout 2 s: a worker that goes silent is lost soon.
    let cluster = Cluster::start("2s").unwrap();
    let spec = "name = \"crashy\"\nkind = \"mutual\"\n[dataset]\nwidth = 64\nheight = 64\n[schedule]\nsteps = 4\nbatch_size = 1\nmax_restarts = 1\n";
    let id = cluster.submit(spec).unwrap();
    // Run 1, then run 2 (the one restart allowed): each time both workers die (go silent).
    for run in 1..=2 {
        // Both heartbeat until both are assigned (one going silent first would pause the run before the
        // other is told of it), then both go silent together.
        let ((sup, sup_alive), (unsup, unsup_alive)) = cluster.rt.block_on(async {
            tokio::join!(
                assigned_worker(&cluster, pb::Branch::Sup),
                assigned_worker(&cluster, pb::Branch::Unsup)
            )
        });
        sup_alive.abort();
        unsup_alive.abort();
        assert_eq!(sup.job_id, id);
        assert_eq!(unsup.job_id, id);
        let want = if run == 1 {
            pb::JobState::Paused
        } else {
            pb::JobState::Failed
        };
        let s = cluster
            .wait_state(&id, &[want], Duration::from_secs(20))
            .unwrap();
        if run == 2 {
            assert!(
                s.message.contains("schedule.max_restarts = 1"),
                "{}",
                s.message
            );
            assert_eq!(s.runs.len(), 2);
        }
    }
}

#[test]
fn a_job_keeps_only_its_newest_checkpoint_pairs_and_delete_removes_the_rest() {
    let mut cluster = Cluster::start("30s").unwrap();
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    // A checkpoint pair at every one of 5 steps; 2 pairs kept, no best-metric pair.
    let spec = format!(
        "{}keep_checkpoints = 2\nkeep_best = \"\"\n",
        mdd_e2e::tiny_spec("kept", 5, 1)
    );
    let id = cluster.submit(&spec).unwrap();
    let s = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], Duration::from_secs(240))
        .unwrap();
    let mut steps: Vec<u64> = s.checkpoints.iter().map(|c| c.step).collect();
    steps.sort_unstable();
    assert_eq!(steps, vec![4, 4, 5, 5], "{:?}", s.checkpoints);
    let dir = cluster.dir.path().join("data/checkpoints").join(&id);
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(files, 4, "{}", dir.display());
    let out = cluster.cli(&["delete", &id]).unwrap();
    assert!(out.status.success(), "{out:?}");
    assert!(!dir.exists(), "{} is still there", dir.display());
}
