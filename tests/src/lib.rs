//! Helpers of the end-to-end tests: real `coordinator` and `worker` processes on loopback, with free ports
//! and temporary data directories, reached over gRPC and HTTP.
//!
//! The binaries are taken from `target/<profile>/` next to the test executable: build them first with
//! `cargo build --workspace --bins`.

pub mod cdp;
pub mod deploy;
pub mod fake_worker;

use anyhow::{bail, Context};
use mdd_api::auth::{with_token, AuthChannel, Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_api::pb;
use mdd_api::pb::job_service_client::JobServiceClient;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The bearer token every process of a test cluster shares.
pub const TEST_TOKEN: &str = "e2e-test-token-0123456789abcdef";

pub fn test_token() -> Token {
    Token::new(TEST_TOKEN, "the tests").expect("a valid test token")
}

/// A tiny mutual job on the built-in synthetic data: seconds per step on one CPU thread.
pub fn tiny_spec(name: &str, steps: u64, checkpoint_every: u64) -> String {
    format!(
        r#"name = "{name}"
kind = "mutual"
seed = 7

[dataset]
source = "synthetic"
width = 96
height = 64
drives = 3
frames_per_drive = 6
val_limit = 2

[model]
encoder_width = 0.125
decoder_width = 0.25

[schedule]
steps = {steps}
batch_size = 2
lr = 1e-3
metrics_every = 1
checkpoint_every = {checkpoint_every}
eval_every = {steps}
exchange_timeout_s = 60.0
"#
    )
}

/// `target/<profile>/NAME` of this test build.
pub fn binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    // target/<profile>/deps/<test>-<hash>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .context("the test executable is not inside target/<profile>/deps")?;
    let path = dir.join(name);
    if !path.is_file() {
        bail!(
            "{} does not exist: build the binaries first with `cargo build --workspace --bins`",
            path.display()
        );
    }
    Ok(path)
}

/// A loopback address with a port that was free a moment ago.
pub fn free_addr() -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").expect("binding a loopback port");
    l.local_addr().expect("a bound listener has an address")
}

/// A child process killed when dropped, its output in a log file.
pub struct Proc {
    pub name: String,
    child: Child,
    log: PathBuf,
}

impl Proc {
    pub fn spawn(name: &str, bin: &Path, args: &[String], log_dir: &Path) -> anyhow::Result<Proc> {
        Proc::spawn_env(name, bin, args, &[], log_dir)
    }

    /// [`Proc::spawn`] with extra environment variables.
    pub fn spawn_env(
        name: &str,
        bin: &Path,
        args: &[String],
        env: &[(String, String)],
        log_dir: &Path,
    ) -> anyhow::Result<Proc> {
        let log = log_dir.join(format!("{name}.log"));
        let out = std::fs::File::create(&log)?;
        let child = Command::new(bin)
            .args(args)
            .envs(env.iter().map(|(k, v)| (k, v)))
            .env("RUST_LOG", "info")
            .env_remove(TOKEN_FILE_ENV)
            .env(TOKEN_ENV, TEST_TOKEN)
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        Ok(Proc {
            name: name.to_string(),
            child,
            log,
        })
    }

    /// Send a signal by name (`STOP` freezes the process as a hang would; `CONT` thaws it).
    pub fn signal(&self, name: &str) -> anyhow::Result<()> {
        let ok = Command::new("kill")
            .args(["-s", name, &self.child.id().to_string()])
            .status()?
            .success();
        anyhow::ensure!(ok, "kill -s {name} {} failed", self.name);
        Ok(())
    }

    /// SIGKILL, as a crash would.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The process's peak resident memory so far (`VmHWM` of `/proc/PID/status`), in bytes.
    pub fn peak_rss(&self) -> anyhow::Result<u64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))?;
        let kb: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .context("no VmHWM line")?
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()?;
        Ok(kb * 1024)
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `GET path` over plain HTTP/1.0 as a logged-in client (the cluster's token as a bearer header, which the
/// dashboard takes as a login and the workers' health endpoints ignore): (status code, body).
pub fn http_get(addr: SocketAddr, path: &str) -> anyhow::Result<(u16, String)> {
    let auth = format!("Bearer {TEST_TOKEN}");
    let r = http_request(addr, "GET", path, &[("Authorization", auth.as_str())], "")?;
    Ok((r.code, r.body))
}

/// An HTTP response: status code, headers (names lower-cased) and body.
#[derive(Debug)]
pub struct HttpResponse {
    pub code: u16,
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl HttpResponse {
    /// The first header called `name` (any case).
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v.as_str())
    }
}

/// `METHOD path` over plain HTTP/1.0 with these headers and body (a form body gets its content type from
/// the caller), without credentials unless the headers carry them.
pub fn http_request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> anyhow::Result<HttpResponse> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut req = format!("{method} {path} HTTP/1.0\r\nHost: {addr}\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if !body.is_empty() {
        req.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes())?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    let resp = String::from_utf8_lossy(&raw).to_string();
    let (head, body) = resp
        .split_once("\r\n\r\n")
        .map(|(h, b)| (h.to_string(), b.to_string()))
        .unwrap_or((resp.clone(), String::new()));
    let mut lines = head.lines();
    let code = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|c| c.parse().ok())
        .with_context(|| format!("not an HTTP response: {resp:?}"))?;
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    Ok(HttpResponse {
        code,
        headers,
        body,
    })
}

/// Poll until `f` returns Some, or fail after `timeout` with `what`.
pub fn wait_for<T>(
    what: &str,
    timeout: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> anyhow::Result<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        if start.elapsed() > timeout {
            bail!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// How a cluster's coordinator is started beyond the defaults.
#[derive(Clone, Debug, Default)]
pub struct Setup {
    /// More `coordinator serve` arguments (`--tls-cert`, `--max-rps`, ...), also given at every restart.
    pub serve_args: Vec<String>,
    /// Environment of the first coordinator process only (a fault hook), not of restarts.
    pub first_env: Vec<(String, String)>,
    /// The CA certificate clients and workers trust: the cluster's URL is then `https://`.
    pub tls_ca: Option<PathBuf>,
}

/// A coordinator, its workers and a runtime to talk to them.
pub struct Cluster {
    pub dir: tempfile::TempDir,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    pub heartbeat_timeout: String,
    pub setup: Setup,
    pub coordinator: Proc,
    pub workers: Vec<(Proc, SocketAddr)>,
    pub rt: tokio::runtime::Runtime,
}

impl Cluster {
    /// Start a coordinator on free ports with a fresh data dir and wait until it is ready.
    pub fn start(heartbeat_timeout: &str) -> anyhow::Result<Cluster> {
        Cluster::start_with(heartbeat_timeout, Setup::default())
    }

    /// [`Cluster::start`] with more serve arguments, a first environment or TLS.
    pub fn start_with(heartbeat_timeout: &str, setup: Setup) -> anyhow::Result<Cluster> {
        let dir = tempfile::tempdir()?;
        let grpc = free_addr();
        let http = free_addr();
        let mut args = coordinator_args(grpc, http, dir.path(), heartbeat_timeout);
        args.extend(setup.serve_args.iter().cloned());
        let coordinator = Proc::spawn_env(
            "coordinator",
            &binary("coordinator")?,
            &args,
            &setup.first_env,
            dir.path(),
        )?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        let mut c = Cluster {
            dir,
            grpc,
            http,
            heartbeat_timeout: heartbeat_timeout.to_string(),
            setup,
            coordinator,
            workers: vec![],
            rt,
        };
        c.wait_coordinator_ready()?;
        Ok(c)
    }

    /// SIGKILL the coordinator and start it again on the same addresses and data dir, as after a crash.
    pub fn restart_coordinator(&mut self) -> anyhow::Result<()> {
        self.coordinator.kill();
        let mut args = coordinator_args(
            self.grpc,
            self.http,
            self.dir.path(),
            &self.heartbeat_timeout,
        );
        args.extend(self.setup.serve_args.iter().cloned());
        let n = self.restarts();
        self.coordinator = Proc::spawn(
            &format!("coordinator-{n}"),
            &binary("coordinator")?,
            &args,
            self.dir.path(),
        )?;
        self.wait_coordinator_ready()
    }

    fn restarts(&self) -> usize {
        (1..)
            .find(|n| {
                !self
                    .dir
                    .path()
                    .join(format!("coordinator-{n}.log"))
                    .exists()
            })
            .expect("a free log name")
    }

    fn wait_coordinator_ready(&mut self) -> anyhow::Result<()> {
        let http = self.http;
        let ready = wait_for("the coordinator's /readyz", Duration::from_secs(30), || {
            matches!(http_get(http, "/readyz"), Ok((200, _))).then_some(())
        });
        if let Err(e) = ready {
            bail!("{e}\n--- coordinator log ---\n{}", self.coordinator.log());
        }
        if !self.coordinator.is_running() {
            bail!("the coordinator exited\n{}", self.coordinator.log());
        }
        Ok(())
    }

    pub fn url(&self) -> String {
        let scheme = if self.setup.tls_ca.is_some() {
            "https"
        } else {
            "http"
        };
        format!("{scheme}://{}", self.grpc)
    }

    /// Start a worker of `branch` ("sup" or "unsup") on one thread and wait until it has registered.
    pub fn add_worker(&mut self, branch: &str) -> anyhow::Result<usize> {
        self.add_worker_with(branch, &[])
    }

    /// [`Cluster::add_worker`] with more `worker` arguments (`--data-root`, ...).
    pub fn add_worker_with(&mut self, branch: &str, extra: &[String]) -> anyhow::Result<usize> {
        let health = free_addr();
        let n = self.workers.len();
        let mut args: Vec<String> = [
            "--branch",
            branch,
            "--coordinator",
            &self.url(),
            "--threads",
            "1",
            "--health-addr",
            &health.to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if let Some(ca) = &self.setup.tls_ca {
            args.extend(["--tls-ca".to_string(), ca.display().to_string()]);
        }
        args.extend(extra.iter().cloned());
        let p = Proc::spawn(
            &format!("worker-{n}-{branch}"),
            &binary("worker")?,
            &args,
            self.dir.path(),
        )?;
        self.workers.push((p, health));
        let ready = wait_for("a worker's /readyz", Duration::from_secs(30), || {
            matches!(http_get(health, "/readyz"), Ok((200, _))).then_some(())
        });
        if let Err(e) = ready {
            bail!("{e}\n{}", self.logs());
        }
        Ok(n)
    }

    /// A job-service client carrying the cluster's token.
    pub fn jobs(&self) -> anyhow::Result<JobServiceClient<AuthChannel>> {
        self.jobs_with(Some(test_token()))
    }

    /// A job-service client carrying `token` (None = no authorization header).
    pub fn jobs_with(&self, token: Option<Token>) -> anyhow::Result<JobServiceClient<AuthChannel>> {
        let endpoint = self.endpoint()?;
        self.rt.block_on(async move {
            let ch = endpoint.connect().await?;
            Ok(JobServiceClient::new(with_token(ch, token))
                .max_decoding_message_size(pb::MAX_MESSAGE_BYTES))
        })
    }

    pub fn submit(&self, spec_toml: &str) -> Result<String, tonic::Status> {
        let mut c = self
            .jobs()
            .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
        self.rt
            .block_on(c.submit_job(pb::SubmitJobRequest {
                spec_toml: spec_toml.to_string(),
            }))
            .map(|r| r.into_inner().job_id)
    }

    pub fn status(&self, job_id: &str) -> anyhow::Result<pb::JobStatus> {
        let mut c = self.jobs()?;
        Ok(self
            .rt
            .block_on(c.get_job(pb::GetJobRequest {
                job_id: job_id.to_string(),
            }))?
            .into_inner())
    }

    pub fn history(&self, job_id: &str) -> anyhow::Result<pb::JobHistory> {
        let mut c = self.jobs()?;
        Ok(self
            .rt
            .block_on(c.get_history(pb::GetHistoryRequest {
                job_id: job_id.to_string(),
            }))?
            .into_inner())
    }

    /// Download a checkpoint: its header info and its bytes.
    pub fn download(
        &self,
        job_id: &str,
        branch: pb::Branch,
        step: Option<u64>,
    ) -> anyhow::Result<(pb::CheckpointInfo, Vec<u8>)> {
        use tokio_stream::StreamExt;
        let mut c = self.jobs()?;
        self.rt.block_on(async move {
            let mut s = c
                .download_checkpoint(pb::DownloadCheckpointRequest {
                    job_id: job_id.to_string(),
                    branch: branch as i32,
                    step,
                })
                .await?
                .into_inner();
            let mut info = None;
            let mut bytes = Vec::new();
            while let Some(chunk) = s.next().await {
                match chunk?.part {
                    Some(pb::checkpoint_chunk::Part::Header(h)) => info = h.info,
                    Some(pb::checkpoint_chunk::Part::Data(d)) => bytes.extend_from_slice(&d),
                    None => {}
                }
            }
            Ok((info.context("no checkpoint header")?, bytes))
        })
    }

    /// Wait until the job is in one of `states`; fails early when it ends in another state.
    pub fn wait_state(
        &self,
        job_id: &str,
        states: &[pb::JobState],
        timeout: Duration,
    ) -> anyhow::Result<pb::JobStatus> {
        let start = Instant::now();
        loop {
            let s = self.status(job_id)?;
            let state = pb::JobState::try_from(s.state).unwrap_or(pb::JobState::Unspecified);
            if states.contains(&state) {
                return Ok(s);
            }
            let terminal = matches!(
                state,
                pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled
            );
            if terminal || start.elapsed() > timeout {
                bail!(
                    "job {job_id} is {state:?} ({}), waited for {states:?}\n{}",
                    s.message,
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The cluster's gRPC endpoint (over TLS when it has a CA).
    pub fn endpoint(&self) -> anyhow::Result<tonic::transport::Endpoint> {
        Ok(mdd_api::tls::endpoint(
            &self.url(),
            self.setup.tls_ca.as_deref(),
        )?)
    }

    /// A worker-service client on a connection of its own, carrying the cluster's token.
    pub fn worker_client(
        &self,
    ) -> anyhow::Result<pb::worker_service_client::WorkerServiceClient<AuthChannel>> {
        let endpoint = self.endpoint()?;
        self.rt.block_on(async move {
            let ch = endpoint.connect().await?;
            Ok(pb::worker_service_client::WorkerServiceClient::new(
                with_token(ch, Some(test_token())),
            ))
        })
    }

    /// `coordinator export JOB --branch BRANCH [--format FORMAT] -o OUTPUT` against this cluster.
    pub fn export(
        &self,
        job: &str,
        branch: &str,
        format: Option<&str>,
        output: &Path,
    ) -> anyhow::Result<std::process::Output> {
        let output = output.to_str().context("a non-UTF-8 export path")?;
        let mut args = vec!["export", job, "--branch", branch, "-o", output];
        if let Some(f) = format {
            args.extend(["--format", f]);
        }
        self.cli(&args)
    }

    /// The services the coordinator lists through gRPC server reflection.
    pub fn reflected_services(&self) -> anyhow::Result<Vec<String>> {
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1::ServerReflectionRequest;
        let endpoint = self.endpoint()?;
        self.rt.block_on(async move {
            let channel = endpoint.connect().await?;
            let mut c = ServerReflectionClient::new(with_token(channel, Some(test_token())));
            let req = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::ListServices(String::new())),
            };
            let mut answers = c
                .server_reflection_info(tokio_stream::iter([req]))
                .await?
                .into_inner();
            use tokio_stream::StreamExt;
            let first = answers.next().await.context("no reflection answer")??;
            match first.message_response {
                Some(MessageResponse::ListServicesResponse(l)) => {
                    Ok(l.service.into_iter().map(|s| s.name).collect())
                }
                other => bail!("unexpected reflection answer {other:?}"),
            }
        })
    }

    /// Run the coordinator binary's client command with `args` against this cluster.
    pub fn cli(&self, args: &[&str]) -> anyhow::Result<std::process::Output> {
        Ok(self.cli_command(args)?.output()?)
    }

    /// The coordinator binary's client command with `args`, with this cluster's URL, token and CA in its
    /// environment, to adjust before running it.
    pub fn cli_command(&self, args: &[&str]) -> anyhow::Result<Command> {
        let mut c = Command::new(binary("coordinator")?);
        c.args(args)
            .env("MDD_COORDINATOR", self.url())
            .env_remove(TOKEN_FILE_ENV)
            .env(TOKEN_ENV, TEST_TOKEN)
            .env_remove(mdd_api::tls::TLS_CA_ENV);
        if let Some(ca) = &self.setup.tls_ca {
            c.env(mdd_api::tls::TLS_CA_ENV, ca);
        }
        Ok(c)
    }

    /// Start the coordinator binary's client command with `args` in the background (stdout captured).
    pub fn cli_spawn(&self, args: &[&str]) -> anyhow::Result<Child> {
        Ok(self
            .cli_command(args)?
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?)
    }

    /// Every process's log, for failure messages.
    pub fn logs(&self) -> String {
        let mut out = format!("--- coordinator ---\n{}", self.coordinator.log());
        for (w, _) in &self.workers {
            out.push_str(&format!("\n--- {} ---\n{}", w.name, w.log()));
        }
        out
    }
}

/// `coordinator serve` on these addresses with its data under `dir`.
fn coordinator_args(
    grpc: SocketAddr,
    http: SocketAddr,
    dir: &Path,
    heartbeat_timeout: &str,
) -> Vec<String> {
    let args: Vec<String> = [
        "serve",
        "--grpc-addr",
        &grpc.to_string(),
        "--http-addr",
        &http.to_string(),
        "--data-dir",
        &dir.join("data").display().to_string(),
        "--heartbeat-timeout",
        heartbeat_timeout,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args
}

/// `GET path` as bytes, logged in with the cluster's token: (status line and headers, body).
pub fn get_bytes(cluster: &Cluster, path: &str) -> (String, Vec<u8>) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(cluster.http).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.0\r\nHost: {}\r\nAuthorization: Bearer {}\r\n\r\n",
        cluster.http, TEST_TOKEN
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP response");
    let head = String::from_utf8_lossy(&all[..split]).to_string();
    (head, all[split + 4..].to_vec())
}
