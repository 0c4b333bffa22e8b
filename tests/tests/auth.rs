//! The shared bearer token: every gRPC call needs it, a wrong or missing one gets Unauthenticated and is
//! logged without its value, and a coordinator without a token does not start unless told `--no-auth`.

use mdd_api::auth::{Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_api::pb;
use mdd_api::pb::worker_service_client::WorkerServiceClient;
use mdd_e2e::{binary, tiny_spec, Cluster, TEST_TOKEN};
use std::process::{Command, Stdio};
use std::time::Duration;

const WRONG: &str = "not-the-token-but-long-enough";

#[test]
fn calls_without_the_token_are_refused_and_the_refusal_never_logs_it() {
    let cluster = Cluster::start("10s").unwrap();
    let wrong = Token::new(WRONG, "test").unwrap();

    // Job service: no token, a wrong token, then the right one.
    for token in [None, Some(wrong.clone())] {
        let mut c = cluster.jobs_with(token).unwrap();
        let err = cluster
            .rt
            .block_on(c.list_jobs(pb::ListJobsRequest::default()))
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated, "{err:?}");
        assert!(err.message().contains("MDD_TOKEN"), "{}", err.message());
        let err = cluster
            .rt
            .block_on(c.submit_job(pb::SubmitJobRequest {
                spec_toml: tiny_spec("intruder", 2, 1),
            }))
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated);
    }
    // Worker service: registering needs it too.
    let err = cluster
        .rt
        .block_on(async {
            let ch = tonic::transport::Endpoint::from_shared(cluster.url())?
                .connect()
                .await?;
            let mut w =
                WorkerServiceClient::new(mdd_api::auth::with_token(ch, Some(wrong.clone())));
            anyhow::Ok(
                w.register(pb::RegisterRequest {
                    branch: pb::Branch::Sup as i32,
                    device: "cpu".into(),
                    version: "x".into(),
                    hostname: "h".into(),
                    threads: 1,
                })
                .await,
            )
        })
        .unwrap()
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unauthenticated);

    // Nothing got in: no job was stored.
    let mut ok = cluster.jobs().unwrap();
    let jobs = cluster
        .rt
        .block_on(ok.list_jobs(pb::ListJobsRequest::default()))
        .unwrap()
        .into_inner()
        .jobs;
    assert!(jobs.is_empty(), "{jobs:?}");
    // Reflection is behind the token as well (the harness's client carries it).
    assert!(cluster.reflected_services().is_ok());

    // The CLI with a wrong token says what is wrong.
    let out = Command::new(binary("coordinator").unwrap())
        .args(["jobs", "--coordinator", &cluster.url()])
        .env(TOKEN_ENV, WRONG)
        .env_remove(TOKEN_FILE_ENV)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("Unauthenticated"), "{err}");

    // The refusals are logged with a reason, never with the presented value.
    std::thread::sleep(Duration::from_millis(200));
    let log = cluster.coordinator.log();
    assert!(
        log.contains("refused an unauthenticated gRPC call"),
        "{log}"
    );
    assert!(
        log.contains("wrong token") && log.contains("no authorization header"),
        "{log}"
    );
    assert!(
        !log.contains(WRONG),
        "the coordinator logged a presented token"
    );
    assert!(
        !log.contains(TEST_TOKEN),
        "the coordinator logged its own token"
    );
}

#[test]
fn a_worker_with_the_wrong_token_stops_with_a_clear_error() {
    let cluster = Cluster::start("10s").unwrap();
    let out = Command::new(binary("worker").unwrap())
        .args([
            "--branch",
            "sup",
            "--coordinator",
            &cluster.url(),
            "--threads",
            "1",
        ])
        .env(TOKEN_ENV, WRONG)
        .env_remove(TOKEN_FILE_ENV)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("Unauthenticated") && err.contains("register"),
        "{err}"
    );
    assert!(!err.contains(WRONG), "{err}");
}

#[test]
fn the_coordinator_needs_a_token_or_an_explicit_no_auth_and_reads_token_files() {
    let dir = tempfile::tempdir().unwrap();
    let serve = |extra: &[&str], env: &[(&str, &str)]| {
        let mut c = Command::new(binary("coordinator").unwrap());
        c.args([
            "serve",
            "--grpc-addr",
            "127.0.0.1:0",
            "--http-addr",
            "127.0.0.1:0",
            "--data-dir",
        ])
        .arg(dir.path().join("data"))
        .args(extra)
        .env_remove(TOKEN_ENV)
        .env_remove(TOKEN_FILE_ENV)
        .stdin(Stdio::null());
        for (k, v) in env {
            c.env(k, v);
        }
        c
    };
    // No token: refuses to start, and says how to make one.
    let out = serve(&[], &[]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("MDD_TOKEN") && err.contains("--no-auth"),
        "{err}"
    );
    // A short token is refused.
    let out = serve(&[], &[(TOKEN_ENV, "abc")]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 16"));
    // A missing token file is named.
    let missing = dir.path().join("no-such-token");
    let out = serve(&[], &[(TOKEN_FILE_ENV, missing.to_str().unwrap())])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-token"));
    // A token file or --no-auth: it serves (until killed).
    let file = dir.path().join("token");
    std::fs::write(&file, format!("{TEST_TOKEN}\n")).unwrap();
    for (extra, env) in [
        (vec![], vec![(TOKEN_FILE_ENV, file.to_str().unwrap())]),
        (vec!["--no-auth"], vec![]),
    ] {
        let mut child = serve(&extra, &env)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(1500));
        assert!(
            child.try_wait().unwrap().is_none(),
            "serve {extra:?} exited early"
        );
        child.kill().unwrap();
        child.wait().unwrap();
    }
}
