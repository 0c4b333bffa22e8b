//! `coordinator serve` configured by its environment alone (12-factor): with no flags but `MDD_*` variables it
//! binds where they say and keeps its data where they say; `--help` names a variable for every flag; both
//! binaries answer `--version`.

use mdd_e2e::{binary, free_addr, http_get, wait_for, Proc};
use std::process::Command;
use std::time::Duration;

#[test]
fn serve_binds_where_its_environment_says() {
    let dir = tempfile::tempdir().unwrap();
    let (grpc, http) = (free_addr(), free_addr());
    let data = dir.path().join("from-env");
    let env: Vec<(String, String)> = [
        ("MDD_GRPC_ADDR", grpc.to_string()),
        ("MDD_HTTP_ADDR", http.to_string()),
        ("MDD_DATA_DIR", data.display().to_string()),
        ("MDD_HEARTBEAT_TIMEOUT", "3s".to_string()),
        ("MDD_MAX_RPS", "50".to_string()),
        ("MDD_SAMPLE_BYTES", "1MiB".to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let mut coordinator = Proc::spawn_env(
        "coordinator",
        &binary("coordinator").unwrap(),
        &["serve".to_string()],
        &env,
        dir.path(),
    )
    .unwrap();
    wait_for("/readyz on MDD_HTTP_ADDR", Duration::from_secs(30), || {
        matches!(http_get(http, "/readyz"), Ok((200, _))).then_some(())
    })
    .unwrap_or_else(|e| panic!("{e}\n{}", coordinator.log()));
    assert!(coordinator.is_running());
    assert!(data.is_dir(), "no store in MDD_DATA_DIR");
    // The gRPC side answers on MDD_GRPC_ADDR.
    let out = Command::new(binary("coordinator").unwrap())
        .args(["jobs", "--coordinator", &format!("http://{grpc}")])
        .env(mdd_api::auth::TOKEN_ENV, mdd_e2e::TEST_TOKEN)
        .env_remove(mdd_api::auth::TOKEN_FILE_ENV)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("JOB"));
    coordinator.kill();

    // A bad value in the environment is refused, naming the variable's flag.
    let out = Command::new(binary("coordinator").unwrap())
        .arg("serve")
        .env("MDD_HTTP_ADDR", "not-an-address")
        .env("MDD_DATA_DIR", dir.path().join("bad"))
        .env(mdd_api::auth::TOKEN_ENV, mdd_e2e::TEST_TOKEN)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--http-addr"), "{err}");
}

#[test]
fn help_names_a_variable_for_every_serve_flag_and_versions_print() {
    let out = Command::new(binary("coordinator").unwrap())
        .args(["serve", "--help"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    // Each flag's entry (from its name to the next flag's) names its variable; `-h, --help` is apart.
    let entries: Vec<&str> = help.split("\n      --").skip(1).collect();
    assert!(entries.len() >= 12, "{help}");
    for e in &entries {
        assert!(e.contains("[env: MDD_"), "no variable: --{e}");
    }
    for bin in ["coordinator", "worker"] {
        let out = Command::new(binary(bin).unwrap())
            .arg("--version")
            .output()
            .unwrap();
        assert!(out.status.success(), "{bin} --version");
        let v = String::from_utf8(out.stdout).unwrap();
        assert_eq!(v.trim(), format!("{bin} {}", env!("CARGO_PKG_VERSION")));
    }
}
