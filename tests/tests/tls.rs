//! gRPC over TLS with a self-signed certificate made at test time: a mutual job with two workers over TLS
//! runs to success; a plaintext client, a client without the CA and one trusting another CA are refused with
//! messages that say what to change; the token is still required on top of TLS; bad PEM files are named.

use mdd_api::pb;
use mdd_e2e::{binary, free_addr, tiny_spec, Cluster, Setup, TEST_TOKEN};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A self-signed certificate for `localhost` and 127.0.0.1: (certificate, key) PEM files under `dir`.
fn self_signed(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    let ck =
        rcgen::generate_simple_self_signed(vec!["localhost".to_string(), "127.0.0.1".to_string()])
            .expect("generating a self-signed certificate");
    let cert = dir.join(format!("{name}-cert.pem"));
    let key = dir.join(format!("{name}-key.pem"));
    std::fs::write(&cert, ck.cert.pem()).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    (cert, key)
}

fn stderr_of(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_mutual_job_runs_over_tls_and_clients_without_the_right_ca_are_refused() {
    let certs = tempfile::tempdir().unwrap();
    let (cert, key) = self_signed(certs.path(), "coordinator");
    let mut cluster = Cluster::start_with(
        "10s",
        Setup {
            serve_args: vec![
                "--tls-cert".into(),
                cert.display().to_string(),
                "--tls-key".into(),
                key.display().to_string(),
            ],
            tls_ca: Some(cert.clone()),
            ..Setup::default()
        },
    )
    .unwrap();
    assert!(cluster.url().starts_with("https://"));

    // Two workers over TLS train a short mutual job to the end, checkpoints and evaluations included.
    cluster.add_worker("sup").unwrap();
    cluster.add_worker("unsup").unwrap();
    let id = cluster.submit(&tiny_spec("e2e-tls", 4, 2)).unwrap();
    let done = cluster
        .wait_state(&id, &[pb::JobState::Succeeded], Duration::from_secs(600))
        .unwrap();
    assert_eq!(done.latest_pair.unwrap().step, 4);
    assert!(done.branches.iter().all(|b| b.finished && b.test.is_some()));

    // The CLI over TLS (CA from MDD_TLS_CA, as the harness sets it).
    let out = cluster.cli(&["jobs"]).unwrap();
    assert!(out.status.success(), "{}", stderr_of(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains(&id));
    // ... and from --tls-ca.
    let out = cluster
        .cli_command(&["status", &id, "--tls-ca", &cert.display().to_string()])
        .unwrap()
        .env_remove(mdd_api::tls::TLS_CA_ENV)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr_of(&out));

    // The token is still checked on top of TLS.
    let mut anonymous = cluster.jobs_with(None).unwrap();
    let err = cluster
        .rt
        .block_on(anonymous.list_jobs(pb::ListJobsRequest::default()))
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unauthenticated, "{err:?}");

    // A plaintext client gets nothing from the TLS port.
    let plain_url = format!("http://{}", cluster.grpc);
    let plain = cluster.rt.block_on(async {
        let ch = tonic::transport::Endpoint::from_shared(plain_url.clone())?
            .connect()
            .await?;
        let mut c = pb::job_service_client::JobServiceClient::new(mdd_api::auth::with_token(
            ch,
            Some(mdd_e2e::test_token()),
        ));
        anyhow::Ok(c.list_jobs(pb::ListJobsRequest::default()).await?)
    });
    assert!(plain.is_err(), "a plaintext call was answered over TLS");
    // The CLI with an http:// URL says to use https://.
    let out = cluster
        .cli_command(&["jobs", "--coordinator", &plain_url])
        .unwrap()
        .env_remove(mdd_api::tls::TLS_CA_ENV)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = stderr_of(&out);
    assert!(
        err.contains("https://") && err.contains("--tls-ca"),
        "{err}"
    );
    // The same URL with a CA given is refused before connecting, with what to change.
    let out = cluster.cli(&["jobs", "--coordinator", &plain_url]).unwrap();
    let err = stderr_of(&out);
    assert!(
        !out.status.success() && err.contains("use an https:// URL"),
        "{err}"
    );

    // https:// without a CA: told to give --tls-ca.
    let out = cluster
        .cli_command(&["jobs"])
        .unwrap()
        .env_remove(mdd_api::tls::TLS_CA_ENV)
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert!(
        !out.status.success()
            && err.contains("no CA certificate is given")
            && err.contains("--tls-ca"),
        "{err}"
    );

    // Trusting another CA: the handshake fails on the certificate.
    let (other, _) = self_signed(certs.path(), "other");
    let out = cluster
        .cli_command(&["jobs"])
        .unwrap()
        .env(mdd_api::tls::TLS_CA_ENV, &other)
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert!(!out.status.success(), "a client trusting another CA got in");
    assert!(err.to_lowercase().contains("certificate"), "{err}");

    // Nothing of the refused clients reached the job list.
    let out = cluster.cli(&["jobs"]).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).lines().count(),
        2,
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn bad_tls_files_are_named_with_what_was_expected() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = self_signed(dir.path(), "ok");
    let garbage = dir.path().join("garbage.pem");
    std::fs::write(&garbage, "not a certificate\n").unwrap();
    let missing = dir.path().join("missing.pem");

    let serve = |cert: &Path, key: &Path| {
        Command::new(binary("coordinator").unwrap())
            .args(["serve", "--no-auth", "--grpc-addr"])
            .arg(free_addr().to_string())
            .arg("--http-addr")
            .arg(free_addr().to_string())
            .arg("--data-dir")
            .arg(dir.path().join("data"))
            .arg("--tls-cert")
            .arg(cert)
            .arg("--tls-key")
            .arg(key)
            .env_remove("MDD_TOKEN")
            .env_remove("MDD_TOKEN_FILE")
            .output()
            .unwrap()
    };
    for (c, k, named, expected) in [
        (&garbage, &key, "garbage.pem", "BEGIN CERTIFICATE"),
        (&cert, &garbage, "garbage.pem", "PRIVATE KEY"),
        (&key, &key, "ok-key.pem", "BEGIN CERTIFICATE"),
        (&missing, &key, "missing.pem", "cannot read"),
    ] {
        let out = serve(c, k);
        let err = stderr_of(&out);
        assert!(!out.status.success(), "served with {c:?} {k:?}");
        assert!(err.contains(named) && err.contains(expected), "{err}");
    }
    // --tls-cert without --tls-key is a usage error.
    let out = Command::new(binary("coordinator").unwrap())
        .args(["serve", "--no-auth", "--tls-cert"])
        .arg(&cert)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(stderr_of(&out).contains("--tls-key"), "{}", stderr_of(&out));

    // A worker whose CA file is missing stops at once and names it.
    let out = Command::new(binary("worker").unwrap())
        .args([
            "--branch",
            "sup",
            "--coordinator",
            "https://127.0.0.1:9",
            "--tls-ca",
        ])
        .arg(&missing)
        .env("MDD_TOKEN", TEST_TOKEN)
        .output()
        .unwrap();
    let err = stderr_of(&out);
    assert!(
        !out.status.success() && err.contains("missing.pem"),
        "{err}"
    );
}
