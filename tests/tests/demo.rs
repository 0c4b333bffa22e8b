//! `coordinator demo`, README's first command, as a user runs it: an in-process coordinator, two worker
//! processes and the dashboard, a job to the end, the validation table, then (with `--keep-serving`) the
//! client command it prints, run as printed, reaches it with the token file it wrote; Ctrl-C ends it cleanly.

use anyhow::Context;
use mdd_api::auth::{TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_e2e::{binary, free_addr, http_get, tiny_spec, wait_for};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn demo_trains_reports_and_its_printed_export_command_works() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let job = dir.path().join("job.toml");
    std::fs::write(&job, tiny_spec("demo-e2e", 4, 2))?;
    let data = dir.path().join("demo-data");
    let (grpc, http) = (free_addr(), free_addr());
    let log = dir.path().join("demo.log");
    let out = std::fs::File::create(&log)?;
    let mut demo = Command::new(binary("coordinator")?)
        .args(["demo", "--keep-serving", "--job"])
        .arg(&job)
        .arg("--data-dir")
        .arg(&data)
        .args([
            "--grpc-addr",
            &grpc.to_string(),
            "--http-addr",
            &http.to_string(),
        ])
        .env_remove(TOKEN_ENV)
        .env_remove(TOKEN_FILE_ENV)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(out.try_clone()?)
        .stderr(out)
        .spawn()
        .context("starting coordinator demo")?;
    let text = || std::fs::read_to_string(&log).unwrap_or_default();
    let printed = wait_for(
        "the demo to finish its job",
        Duration::from_secs(240),
        || {
            if let Ok(Some(status)) = demo.try_wait() {
                panic!("coordinator demo exited early ({status}):\n{}", text());
            }
            let t = text();
            t.contains("serving until Ctrl-C").then_some(t)
        },
    )?;

    assert!(
        printed.contains(&format!("dashboard on http://{http}/")),
        "{printed}"
    );
    assert!(printed.contains("job job-000001 succeeded"), "{printed}");
    // The validation table: a header and the first and last validation of both branches.
    assert!(printed.contains("branch   step   abs_rel"), "{printed}");
    for row in [
        "sup         0",
        "sup         4",
        "unsup       0",
        "unsup       4",
    ] {
        assert!(printed.contains(row), "no row {row:?} in\n{printed}");
    }

    // A random token, written owner-only beside the store, and named in the printed command.
    let token_file = data.join("token");
    let token = std::fs::read_to_string(&token_file)?;
    assert!(token.len() >= 32, "token file holds {token:?}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&token_file)?.permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "token file mode {mode:o}");
    }
    let line = printed
        .lines()
        .find(|l| l.starts_with("checkpoints: `"))
        .with_context(|| format!("no checkpoints line in\n{printed}"))?;
    let command = line
        .split('`')
        .nth(1)
        .context("the checkpoints line has no command in backticks")?;
    let mut words = command.split_whitespace();
    let env = words.next().context("empty command")?;
    let (key, value) = env.split_once('=').context("no environment prefix")?;
    assert_eq!(key, TOKEN_FILE_ENV);
    assert_eq!(std::path::Path::new(value), token_file);
    assert_eq!(words.next(), Some("coordinator"));
    let args: Vec<&str> = words.collect();
    assert!(args.contains(&"export"), "{command}");
    let export = Command::new(binary("coordinator")?)
        .args(&args)
        .env_remove(TOKEN_ENV)
        .env(TOKEN_FILE_ENV, value)
        .current_dir(dir.path())
        .output()?;
    assert!(
        export.status.success(),
        "`{command}` failed: {}{}",
        String::from_utf8_lossy(&export.stdout),
        String::from_utf8_lossy(&export.stderr)
    );
    let model = std::fs::metadata(dir.path().join("model.safetensors"))?;
    assert!(model.len() > 10_000, "exported {} bytes", model.len());
    // Without the token the same coordinator refuses.
    let refused = Command::new(binary("coordinator")?)
        .args(["jobs", "--coordinator", &format!("http://{grpc}")])
        .env_remove(TOKEN_ENV)
        .env_remove(TOKEN_FILE_ENV)
        .output()?;
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("Unauthenticated"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );

    let (code, body) = http_get(http, "/api/jobs")?;
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("demo-e2e"), "{body}");

    // Ctrl-C: the demo stops its workers and the coordinator, and exits 0.
    let pid = demo.id().to_string();
    assert!(Command::new("kill")
        .args(["-s", "INT", &pid])
        .status()?
        .success());
    let status = wait_for(
        "the demo to exit after Ctrl-C",
        Duration::from_secs(30),
        || demo.try_wait().ok().flatten(),
    )?;
    assert!(status.success(), "exit {status}:\n{}", text());
    Ok(())
}
