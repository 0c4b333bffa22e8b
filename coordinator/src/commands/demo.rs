//! `coordinator demo`: the embedded default on one machine. It starts a coordinator in this process, one sup and
//! one unsup worker as child processes (the `worker` binary beside this one), submits the embedded default job
//! (or a job file) over gRPC like any client, follows it with a progress bar and prints the validation metrics
//! of both branches at the start and at the end.

use crate::commands::client::{self, branch_name, state_name};
use crate::commands::serve;
use crate::dashboard_access::{DashboardAccess, LoginSettings};
use crate::grpc::auth::RequireToken;
use crate::state::Config;
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use mdd_api::auth::{Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_api::pb;
use mdd_common::metrics::DEPTH_METRIC_NAMES;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio_stream::StreamExt;

/// The embedded default job: `examples/default.toml`.
pub const DEFAULT_JOB: &str = include_str!("../../../examples/default.toml");

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// A job file to run instead of the embedded default (examples/default.toml).
    #[arg(long)]
    pub job: Option<PathBuf>,
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,
    /// Directory of the store and checkpoints (kept afterwards: `coordinator serve --data-dir` reopens it).
    #[arg(long, default_value = "demo-data")]
    pub data_dir: PathBuf,
    /// Threads per worker (two workers share this machine).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// The worker binary (default: `worker` beside this executable).
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
    /// Keep the coordinator and dashboard up after the job ends, until Ctrl-C.
    #[arg(long)]
    pub keep_serving: bool,
}

/// Child processes killed when dropped, so that an error or Ctrl-C never leaves workers behind.
pub(crate) struct Workers(pub(crate) Vec<(String, Child)>);

impl Drop for Workers {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Workers {
    pub(crate) fn check_alive(&mut self) -> anyhow::Result<()> {
        for (name, c) in &mut self.0 {
            if let Some(status) = c.try_wait()? {
                bail!("the {name} worker exited ({status}); its log is in the output above");
            }
        }
        Ok(())
    }
}

pub(crate) fn worker_binary(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let exe = std::env::current_exe().context("locating this executable")?;
    let path = exe
        .parent()
        .context("this executable has no parent directory")?
        .join("worker");
    if !path.is_file() {
        bail!(
            "no worker binary at {}: build both binaries (cargo build --release --workspace --bins) or pass --worker-bin",
            path.display()
        );
    }
    Ok(path)
}

pub(crate) fn spawn_worker(
    bin: &Path,
    branch: &str,
    url: &str,
    threads: usize,
    token: &Token,
) -> anyhow::Result<Child> {
    let mut cmd = Command::new(bin);
    // The local coordinator accepts any path (the user's own job files on one machine): so do its workers.
    cmd.args(["--branch", branch, "--coordinator", url, "--threads"])
        .arg(threads.to_string())
        .arg("--any-data-path")
        .env_remove(TOKEN_FILE_ENV)
        .env(TOKEN_ENV, token.expose());
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn");
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::inherit())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting the {branch} worker ({})", bin.display()))
}

/// A coordinator in this process for `demo` and `sweep`, with its own token (from the environment, else a
/// random one): its workers get it through their environment, never their command line.
pub(crate) struct Local {
    pub running: serve::Running,
    pub url: String,
    pub token: Token,
    /// Where a random token was written (`DATA_DIR/token`, owner-only), so that client commands can reach
    /// this coordinator with `MDD_TOKEN_FILE`; `None` when the token came from the environment.
    pub token_file: Option<PathBuf>,
    /// How the dashboard is reached, for the banner: anonymous on loopback, else a login with the token.
    pub dashboard_note: String,
}

impl Local {
    /// The environment a client command needs to talk to this coordinator, as a shell prefix.
    pub fn client_env(&self) -> String {
        match &self.token_file {
            Some(p) => format!("{TOKEN_FILE_ENV}={} ", p.display()),
            None => String::new(),
        }
    }
}

pub(crate) async fn start_local(
    data_dir: &Path,
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
) -> anyhow::Result<Local> {
    let config = Config {
        data_dir: data_dir.to_path_buf(),
        data_roots: vec![],
        heartbeat_timeout: Duration::from_secs(15),
        limits: Default::default(),
    };
    let (token, generated) = match Token::from_env().context("reading the service token")? {
        Some(t) => (t, false),
        None => (Token::random(), true),
    };
    // On loopback the dashboard stays anonymous (only this machine reaches it); on any other address it
    // asks for the token.
    let dashboard = if http_addr.ip().is_loopback() {
        DashboardAccess::Anonymous
    } else {
        DashboardAccess::Login(LoginSettings {
            token: token.clone(),
            secure_cookie: false,
            metrics_anonymous: false,
        })
    };
    let options = serve::ServeOptions {
        dashboard: dashboard.clone(),
        ..serve::ServeOptions::default()
    };
    let running = serve::start_with(
        config,
        grpc_addr,
        http_addr,
        RequireToken::new(Some(token.clone())),
        options,
    )
    .await?;
    let token_file = if generated {
        Some(write_token_file(data_dir, &token)?)
    } else {
        None
    };
    let dashboard_note = match (&dashboard, &token_file) {
        (DashboardAccess::Anonymous, _) => "(anonymous: loopback only)".to_string(),
        (_, Some(p)) => format!("(log in with the token in {})", p.display()),
        (_, None) => format!("(log in with the token of {TOKEN_ENV} / {TOKEN_FILE_ENV})"),
    };
    let url = format!("http://{}", running.grpc_addr);
    Ok(Local {
        running,
        url,
        token,
        token_file,
        dashboard_note,
    })
}

/// Writes the token to `DATA_DIR/token`, readable by its owner only.
fn write_token_file(data_dir: &Path, token: &Token) -> anyhow::Result<PathBuf> {
    use std::io::Write;
    let path = data_dir.join("token");
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options
        .open(&path)
        .with_context(|| format!("cannot write the token file {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("cannot make {} owner-only", path.display()))?;
    }
    file.write_all(token.expose().as_bytes())
        .with_context(|| format!("cannot write the token file {}", path.display()))?;
    Ok(path)
}

pub async fn run(args: DemoArgs) -> anyhow::Result<()> {
    let spec_toml = match &args.job {
        Some(p) => std::fs::read_to_string(p)
            .with_context(|| format!("cannot read job file {}", p.display()))?,
        None => DEFAULT_JOB.to_string(),
    };
    let worker_bin = worker_binary(args.worker_bin.as_deref())?;
    let local = start_local(&args.data_dir, args.grpc_addr, args.http_addr).await?;
    let (url, token) = (local.url.clone(), local.token.clone());
    println!(
        "coordinator: gRPC on {url}, dashboard on http://{}/ {}",
        local.running.http_addr, local.dashboard_note
    );
    let mut workers = Workers(vec![
        (
            "sup".into(),
            spawn_worker(&worker_bin, "sup", &url, args.threads, &token)?,
        ),
        (
            "unsup".into(),
            spawn_worker(&worker_bin, "unsup", &url, args.threads, &token)?,
        ),
    ]);

    let mut client = client::connect_with(&url, Some(token.clone())).await?;
    let job_id = client
        .submit_job(pb::SubmitJobRequest { spec_toml })
        .await
        .map_err(|s| anyhow::anyhow!("the job was refused ({:?}): {}", s.code(), s.message()))?
        .into_inner()
        .job_id;
    println!(
        "job {job_id} submitted; follow it at http://{}/jobs/{job_id} or with `{}coordinator watch {job_id} --coordinator {url}`",
        local.running.http_addr,
        local.client_env()
    );

    let started = Instant::now();
    let mut events = client
        .watch_job(pb::WatchJobRequest {
            job_id: job_id.clone(),
        })
        .await
        .context("watching the job")?
        .into_inner();
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps  eta {eta}  {msg}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    let mut steps: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut totals: BTreeMap<&'static str, f64> = BTreeMap::new();
    // (branch, step) -> metrics of each validation.
    let mut vals: BTreeMap<(&'static str, u64), BTreeMap<String, f64>> = BTreeMap::new();
    let mut final_state = pb::JobState::Unspecified as i32;
    let mut message = String::new();
    let mut branches: Vec<i32> = Vec::new();
    let mut alive = tokio::time::interval(Duration::from_secs(1));
    loop {
        let ev = tokio::select! {
            ev = events.next() => match ev {
                Some(ev) => ev.context("the watch stream failed")?,
                None => break,
            },
            _ = alive.tick() => {
                workers.check_alive()?;
                continue;
            }
            r = tokio::signal::ctrl_c() => {
                r?;
                bar.abandon_with_message("interrupted");
                bail!("interrupted; the job stays in {} (state kept)", args.data_dir.display());
            }
        };
        match ev.event {
            Some(pb::job_event::Event::Status(s)) => {
                bar.set_length(s.steps_total);
                final_state = s.state;
                message = s.message.clone();
                branches = s.branches.iter().map(|b| b.branch).collect();
                if client::is_terminal(s.state) {
                    break;
                }
            }
            Some(pb::job_event::Event::Metrics(m)) => {
                let b = branch_name(m.branch);
                steps.insert(b, m.step + 1);
                if let Some(t) = m.losses.get("total") {
                    totals.insert(b, *t);
                }
                bar.set_position(steps.values().copied().min().unwrap_or(0));
                let msg: Vec<String> = totals.iter().map(|(b, t)| format!("{b} {t:.3}")).collect();
                bar.set_message(format!("total loss {}", msg.join(", ")));
            }
            Some(pb::job_event::Event::Eval(e)) if e.split == "val" => {
                let b = branch_name(e.branch);
                let abs_rel = e.metrics.get("abs_rel").copied().unwrap_or(f64::NAN);
                bar.println(format!("{b:<5} val @{:<5} abs_rel {abs_rel:.4}", e.step));
                vals.insert((b, e.step), e.metrics.into_iter().collect());
            }
            _ => {}
        }
    }
    bar.finish_and_clear();
    let elapsed = started.elapsed();
    println!(
        "job {job_id} {} after {:.1} min{}",
        state_name(final_state),
        elapsed.as_secs_f64() / 60.0,
        if message.is_empty() {
            String::new()
        } else {
            format!(": {message}")
        }
    );
    print_validation(&vals);
    println!(
        "checkpoints: `{}coordinator export {job_id} --branch {} -o model.safetensors --coordinator {url}` \
         (while serving: --keep-serving), data in {}",
        local.client_env(),
        export_branch(&branches),
        args.data_dir.display()
    );
    if args.keep_serving {
        println!(
            "serving until Ctrl-C: dashboard on http://{}/",
            local.running.http_addr
        );
        tokio::signal::ctrl_c().await?;
    }
    drop(workers);
    local.running.shutdown().await?;
    if final_state != pb::JobState::Succeeded as i32 {
        bail!("job {job_id} ended {}", state_name(final_state));
    }
    Ok(())
}

/// The branch to export of a job training `branches`: its final model, unsup when it trains one, else sup.
fn export_branch(branches: &[i32]) -> &'static str {
    let names: Vec<&str> = branches.iter().map(|b| branch_name(*b)).collect();
    if names.contains(&"unsup") || !names.contains(&"sup") {
        "unsup"
    } else {
        "sup"
    }
}

/// The first and the last validation of each branch, side by side.
fn print_validation(vals: &BTreeMap<(&'static str, u64), BTreeMap<String, f64>>) {
    if vals.is_empty() {
        println!("no validation was reported");
        return;
    }
    print!("{:<6}{:>7}", "branch", "step");
    for k in DEPTH_METRIC_NAMES {
        print!("{k:>10}");
    }
    println!();
    for b in ["sup", "unsup"] {
        let of_b: Vec<_> = vals.iter().filter(|((x, _), _)| *x == b).collect();
        let (Some(first), Some(last)) = (of_b.first(), of_b.last()) else {
            continue;
        };
        for ((_, step), m) in [first, last] {
            print!("{b:<6}{step:>7}");
            for k in DEPTH_METRIC_NAMES {
                print!("{:>10.4}", m.get(k).copied().unwrap_or(f64::NAN));
            }
            println!();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::export_branch;
    use mdd_api::pb::Branch;

    #[test]
    fn the_printed_export_names_a_branch_the_job_has() {
        let (sup, unsup) = (Branch::Sup as i32, Branch::Unsup as i32);
        assert_eq!(export_branch(&[sup, unsup]), "unsup");
        assert_eq!(export_branch(&[unsup]), "unsup");
        assert_eq!(export_branch(&[sup]), "sup");
    }
}
