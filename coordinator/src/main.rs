//! `coordinator`: the training service's coordinator (`serve`) and its client commands.

use anyhow::{bail, Context};
use clap::builder::TypedValueParser as _;
use clap::{Args, Parser, Subcommand};
use mdd_api::auth::{Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_common::spec::Branch;
use mdd_coordinator::commands::{bench_exchange, client as client_commands, demo, serve};
use mdd_coordinator::dashboard::gallery_store::SampleBudget;
use mdd_coordinator::dashboard_access::{DashboardAccess, LoginSettings};
use mdd_coordinator::grpc::auth::RequireToken;
use mdd_coordinator::grpc::connections::ConnectionLimits;
use mdd_coordinator::grpc::rate_limit;
use mdd_coordinator::state;
use mdd_coordinator::state::admission;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "coordinator",
    version,
    about = "Coordinator of the mutual-distillation depth training service"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Client commands: the CA certificate (PEM) to trust for an https:// coordinator.
    #[arg(long, global = true, env = mdd_api::tls::TLS_CA_ENV)]
    tls_ca: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct Connection {
    /// gRPC address of the coordinator.
    #[arg(
        long,
        env = "MDD_COORDINATOR",
        default_value = "http://127.0.0.1:50051"
    )]
    coordinator: String,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the embedded default on this machine: a coordinator, one sup and one unsup worker and the
    /// dashboard, training a small mutual job on the built-in synthetic data.
    Demo(demo::DemoArgs),
    /// Run the coordinator: gRPC (jobs, workers), HTTP (health, dashboard), store and scheduler.
    Serve(ServeArgs),
    /// Submit a job file, or a sweep file (a `[sweep]` table, a `[base]` spec and `[[row]]`s); prints the
    /// job id(s).
    Submit {
        file: PathBuf,
        #[command(flatten)]
        conn: Connection,
    },
    /// Print a sweep's results: per row and branch, every metric's mean ± sd over seeds.
    Report {
        sweep: String,
        /// `test` (the held-out drives) or `val` (what to choose hyperparameters on).
        #[arg(long, value_enum, default_value = "test")]
        split: mdd_coordinator::sweep::report::Split,
        /// JSON instead of a Markdown table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        conn: Connection,
    },
    /// Run a sweep file end to end on this machine: a coordinator, N sup/unsup worker pairs, every job of
    /// the sweep, then its report.
    Sweep(mdd_coordinator::commands::sweep::SweepArgs),
    /// List jobs.
    Jobs {
        #[command(flatten)]
        conn: Connection,
    },
    /// Print a job's history: one row per branch and step with every loss term, the learning rate and the
    /// timings; or its evaluations (--evals). Aligned text, or CSV (--csv) for pandas and spreadsheets.
    History {
        job: String,
        /// CSV (a header row, RFC 4180) instead of aligned text.
        #[arg(long)]
        csv: bool,
        /// The evaluations (validation and test metrics) instead of the training points.
        #[arg(long)]
        evals: bool,
        #[command(flatten)]
        conn: Connection,
    },
    /// Show one job.
    Status {
        job: String,
        #[command(flatten)]
        conn: Connection,
    },
    /// Follow a job's progress until it ends.
    Watch {
        job: String,
        #[command(flatten)]
        conn: Connection,
    },
    /// Cancel a job.
    Cancel {
        job: String,
        #[command(flatten)]
        conn: Connection,
    },
    /// Delete a finished job (succeeded, failed or cancelled) with its metrics, evaluations and checkpoints.
    Delete {
        job: String,
        #[command(flatten)]
        conn: Connection,
    },
    /// Delete every finished job last updated longer ago than --older-than (e.g. 7d, 12h, 30m).
    Prune {
        #[arg(long, value_parser = parse_age)]
        older_than: Duration,
        #[command(flatten)]
        conn: Connection,
    },
    /// Download a branch's newest checkpoint (weights, safetensors), or write it as Monodepth2's model files.
    Export {
        job: String,
        #[arg(long, default_value = "unsup")]
        branch: Branch,
        /// A specific checkpoint step instead of the newest.
        #[arg(long)]
        step: Option<u64>,
        /// `checkpoint`: the branch checkpoint as one file; `monodepth2`: a folder with encoder.pth, depth.pth
        /// and uncertainty.pth (and the pose files) as Monodepth2's trainer.save_model writes them.
        #[arg(long, value_enum, default_value = "checkpoint")]
        format: client_commands::ExportFormat,
        /// The checkpoint file, or the folder for `--format monodepth2`.
        #[arg(short, long)]
        output: PathBuf,
        #[command(flatten)]
        conn: Connection,
    },
    /// Print a job spec with every field at its default (the paper's values), as TOML.
    Defaults,
    /// Time the prediction exchange on loopback for one batch shape.
    BenchExchange(bench_exchange::BenchArgs),
}

/// `coordinator serve`'s flags; each can come from its environment variable instead (12-factor style), the
/// flag winning when both are given.
#[derive(Args, Debug)]
struct ServeArgs {
    /// Address the gRPC services (jobs, workers) listen on.
    #[arg(long, env = "MDD_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    grpc_addr: SocketAddr,
    /// Address the HTTP side listens on: /healthz, /readyz, the dashboard and /metrics.
    #[arg(long, env = "MDD_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    http_addr: SocketAddr,
    /// Directory of the store and the checkpoint blobs.
    #[arg(long, env = "MDD_DATA_DIR", default_value = "coordinator-data")]
    data_dir: PathBuf,
    /// Dataset and weight paths of job specs must resolve (symlinks followed) under one of these directories
    /// (repeatable); without it, under the working directory. In the environment: paths separated by ':'.
    #[arg(long = "data-root", env = "MDD_DATA_ROOT", value_delimiter = ':')]
    data_roots: Vec<PathBuf>,
    /// Accept dataset and weight paths anywhere this machine can read (no confinement; only on a machine you
    /// alone use: a job can then name any file).
    #[arg(long, env = "MDD_ANY_DATA_PATH", conflicts_with = "data_roots")]
    any_data_path: bool,
    /// Serve without the bearer token (MDD_TOKEN / MDD_TOKEN_FILE): only on a machine you alone use.
    #[arg(long, env = "MDD_NO_AUTH")]
    no_auth: bool,
    /// A worker silent this long is lost and its job pauses (e.g. 15s, 500ms, 2m).
    #[arg(long, env = "MDD_HEARTBEAT_TIMEOUT", default_value = "15s", value_parser = parse_duration)]
    heartbeat_timeout: Duration,
    /// Serve gRPC over TLS with this certificate chain (PEM; needs --tls-key). Clients then use https://.
    #[arg(long, env = "MDD_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, env = "MDD_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Requests per second each client (IP address) may make (sustained); more get ResourceExhausted.
    #[arg(long, env = "MDD_MAX_RPS", default_value_t = rate_limit::DEFAULT_MAX_RPS, value_parser = clap::value_parser!(u32).range(1..))]
    max_rps: u32,
    /// Requests each client (IP address) may make at once above --max-rps.
    #[arg(long, env = "MDD_MAX_BURST", default_value_t = rate_limit::DEFAULT_MAX_BURST, value_parser = clap::value_parser!(u32).range(1..))]
    max_burst: u32,
    /// Jobs the coordinator holds at most, in any state; more submissions get ResourceExhausted (delete or
    /// prune finished jobs to make room).
    #[arg(long, env = "MDD_MAX_JOBS", default_value_t = admission::DEFAULT_MAX_JOBS, value_parser = clap::value_parser!(u32).range(1..=1_000_000).map(|n| n as usize))]
    max_jobs: usize,
    /// Memory one worker has for a training step, in GiB: a job whose estimated step does not fit is refused.
    #[arg(long, env = "MDD_WORKER_MEMORY_GIB", default_value_t = admission::DEFAULT_WORKER_MEMORY_GIB, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    worker_memory_gib: u64,
    /// gRPC connections held at once; more are closed when accepted.
    #[arg(long, env = "MDD_MAX_CONNECTIONS", default_value_t = ConnectionLimits::default().max_connections, value_parser = clap::value_parser!(u32).range(1..=1_000_000).map(|n| n as usize))]
    max_connections: usize,
    /// A gRPC connection that has not begun its handshake this long after it was accepted is closed.
    #[arg(long, env = "MDD_HANDSHAKE_TIMEOUT", default_value = "10s", value_parser = parse_duration)]
    handshake_timeout: Duration,
    /// Concurrent calls (HTTP/2 streams) per gRPC connection.
    #[arg(long, env = "MDD_MAX_STREAMS", default_value_t = ConnectionLimits::default().max_streams, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    max_streams: u32,
    /// Bytes of dashboard sample rows (the gallery's pictures) the store keeps per job, oldest rows going first
    /// and the latest row always kept (e.g. 16MiB, 500KiB, 1048576).
    #[arg(long, env = "MDD_SAMPLE_BYTES_PER_JOB", default_value = "16MiB", value_parser = parse_bytes)]
    sample_bytes_per_job: u64,
    /// Bytes of dashboard sample rows the store keeps over every job: the oldest rows go first.
    #[arg(long, env = "MDD_SAMPLE_BYTES", default_value = "256MiB", value_parser = parse_bytes)]
    sample_bytes: u64,
    #[command(flatten)]
    dashboard: DashboardArgs,
}

/// Who may read the dashboard (pages, JSON, images, `/metrics`): by default whoever logs in with the
/// service token (or the dashboard token); `/healthz` and `/readyz` stay open.
#[derive(Args, Debug)]
struct DashboardArgs {
    /// Serve the dashboard read-only to anyone who reaches --http-addr, without a login.
    #[arg(
        long,
        env = "MDD_DASHBOARD_ANONYMOUS",
        conflicts_with = "dashboard_token_file"
    )]
    dashboard_anonymous: bool,
    /// A file holding a separate token for the dashboard (read-only: it opens no gRPC call); without it the
    /// dashboard's login takes the service token.
    #[arg(long, env = "MDD_DASHBOARD_TOKEN_FILE")]
    dashboard_token_file: Option<PathBuf>,
    /// Mark the session cookie Secure (when a TLS proxy serves the dashboard over HTTPS).
    #[arg(long, env = "MDD_DASHBOARD_SECURE_COOKIE")]
    dashboard_secure_cookie: bool,
    /// Serve /metrics without credentials (for a Prometheus that sends no bearer token).
    #[arg(long, env = "MDD_METRICS_ANONYMOUS")]
    metrics_anonymous: bool,
}

impl DashboardArgs {
    /// The access the flags ask for; `service` is the gRPC token (None with --no-auth).
    fn access(&self, service: Option<&Token>) -> anyhow::Result<DashboardAccess> {
        if self.dashboard_anonymous {
            return Ok(DashboardAccess::Anonymous);
        }
        let token = match (&self.dashboard_token_file, service) {
            (Some(path), _) => Token::from_file(path)
                .with_context(|| format!("--dashboard-token-file {}", path.display()))?,
            (None, Some(t)) => t.clone(),
            (None, None) => {
                tracing::warn!(
                    "--no-auth and no --dashboard-token-file: the dashboard is anonymous too"
                );
                return Ok(DashboardAccess::Anonymous);
            }
        };
        Ok(DashboardAccess::Login(LoginSettings {
            token,
            secure_cookie: self.dashboard_secure_cookie,
            metrics_anonymous: self.metrics_anonymous,
        }))
    }
}

/// `16MiB`, `500KiB`, `2GiB` or plain bytes, up to 1 TiB.
fn parse_bytes(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, scale) = [("KiB", 1u64 << 10), ("MiB", 1 << 20), ("GiB", 1 << 30)]
        .into_iter()
        .find_map(|(suffix, scale)| t.strip_suffix(suffix).map(|n| (n, scale)))
        .unwrap_or((t, 1));
    let n: u64 = num
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a size (try 16MiB, 500KiB or 1048576)"))?;
    n.checked_mul(scale)
        .filter(|&b| b <= 1 << 40)
        .ok_or_else(|| format!("'{s}' is more than 1 TiB"))
}

/// `500ms`, `15s`, `2m`, or plain seconds.
fn parse_duration(s: &str) -> Result<Duration, String> {
    let (num, scale) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 60.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a duration (try 15s, 500ms or 2m)"))?;
    if !(v.is_finite() && v > 0.0 && v * scale <= 86_400.0) {
        return Err(format!("'{s}' must be between 0 and 24 hours"));
    }
    Ok(Duration::from_secs_f64(v * scale))
}

/// An age: `30m`, `12h`, `7d`, `90s`, or plain seconds; at least 0.
fn parse_age(s: &str) -> Result<Duration, String> {
    let (num, scale) = if let Some(n) = s.strip_suffix('d') {
        (n, 86_400.0)
    } else if let Some(n) = s.strip_suffix('h') {
        (n, 3600.0)
    } else if let Some(n) = s.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not an age (try 7d, 12h, 30m or 90s)"))?;
    if !(v.is_finite() && v >= 0.0 && v * scale <= 100.0 * 365.0 * 86_400.0) {
        return Err(format!("'{s}' must be between 0 and 100 years"));
    }
    Ok(Duration::from_secs_f64(v * scale))
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The demo keeps its terminal for the progress bar: warnings only unless RUST_LOG says otherwise.
    let default_filter = if matches!(cli.command, Command::Demo(_) | Command::Sweep(_)) {
        "warn"
    } else {
        "info"
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default_filter.into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    client_commands::trust_ca(cli.tls_ca);
    rt.block_on(async move {
        match cli.command {
            Command::Serve(a) => {
                let data_roots = mdd_common::spec::data_roots(&a.data_roots, a.any_data_path)?;
                match data_roots.as_slice() {
                    [] => tracing::warn!("--any-data-path: jobs may name any file this machine can read"),
                    roots => tracing::info!(?roots, "job paths are confined to these data roots"),
                }
                let config = state::Config {
                    data_dir: a.data_dir,
                    data_roots,
                    heartbeat_timeout: a.heartbeat_timeout,
                    limits: admission::Limits {
                        max_jobs: a.max_jobs,
                        worker_memory_bytes: a.worker_memory_gib << 30,
                    },
                };
                let token = Token::from_env().context("reading the service token")?;
                let token = match (token, a.no_auth) {
                    (Some(_), true) => bail!("--no-auth given but a token is set ({TOKEN_ENV} or {TOKEN_FILE_ENV}); drop one"),
                    (None, false) => bail!(
                        "no service token: set {TOKEN_ENV} (e.g. `export {TOKEN_ENV}=$(openssl rand -hex 32)`) or {TOKEN_FILE_ENV}, \
                         and give the same one to workers and clients; or pass --no-auth (MDD_NO_AUTH=true) on a machine you alone use"
                    ),
                    (t, _) => t,
                };
                let dashboard = a.dashboard.access(token.as_ref())?;
                let options = serve::ServeOptions {
                    dashboard,
                    tls: a
                        .tls_cert
                        .zip(a.tls_key)
                        .map(|(cert, key)| serve::TlsFiles { cert, key }),
                    rate_limit: rate_limit::RateLimit {
                        max_rps: a.max_rps,
                        max_burst: a.max_burst,
                    },
                    connections: ConnectionLimits {
                        max_connections: a.max_connections,
                        handshake_timeout: a.handshake_timeout,
                        max_streams: a.max_streams,
                        ..ConnectionLimits::default()
                    },
                    samples: SampleBudget {
                        per_job: a.sample_bytes_per_job,
                        total: a.sample_bytes,
                    },
                };
                serve::serve(config, a.grpc_addr, a.http_addr, RequireToken::new(token), options).await
            }
            Command::Submit { file, conn } => {
                client_commands::submit(&conn.coordinator, &file).await
            }
            Command::Report {
                sweep,
                split,
                json,
                conn,
            } => client_commands::report(&conn.coordinator, &sweep, split, json).await,
            Command::Sweep(a) => mdd_coordinator::commands::sweep::run(a).await,
            Command::Jobs { conn } => client_commands::jobs(&conn.coordinator).await,
            Command::History {
                job,
                csv,
                evals,
                conn,
            } => client_commands::history(&conn.coordinator, &job, csv, evals).await,
            Command::Status { job, conn } => client_commands::status(&conn.coordinator, &job).await,
            Command::Watch { job, conn } => client_commands::watch(&conn.coordinator, &job).await,
            Command::Cancel { job, conn } => client_commands::cancel(&conn.coordinator, &job).await,
            Command::Delete { job, conn } => client_commands::delete(&conn.coordinator, &job).await,
            Command::Prune { older_than, conn } => {
                client_commands::prune(&conn.coordinator, older_than).await
            }
            Command::Export {
                job,
                branch,
                step,
                format,
                output,
                conn,
            } => {
                client_commands::export(&conn.coordinator, &job, branch, step, format, &output)
                    .await
            }
            Command::Demo(a) => demo::run(a).await,
            Command::Defaults => {
                print!("{}", mdd_common::spec::JobSpec::default().to_toml());
                Ok(())
            }
            Command::BenchExchange(a) => bench_exchange::run(a).await,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::{parse_age, parse_bytes, parse_duration};
    use std::time::Duration;

    #[test]
    fn ages_parse_with_units() {
        assert_eq!(parse_age("7d").unwrap(), Duration::from_secs(7 * 86_400));
        assert_eq!(parse_age("12h").unwrap(), Duration::from_secs(12 * 3600));
        assert_eq!(parse_age("30m").unwrap(), Duration::from_secs(1800));
        assert_eq!(parse_age("0").unwrap(), Duration::ZERO);
        assert!(parse_age("-1d").is_err());
        assert!(parse_age("later").is_err());
    }

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse_bytes("16MiB").unwrap(), 16 << 20);
        assert_eq!(parse_bytes("500KiB").unwrap(), 500 << 10);
        assert_eq!(parse_bytes(" 2GiB ").unwrap(), 2 << 30);
        assert_eq!(parse_bytes("0").unwrap(), 0);
        assert_eq!(parse_bytes("1048576").unwrap(), 1 << 20);
        assert!(parse_bytes("2TiB").is_err());
        assert!(parse_bytes("1025GiB").unwrap_err().contains("1 TiB"));
        assert!(parse_bytes("99999999999999999999GiB").is_err());
        assert!(parse_bytes("-1MiB").is_err());
        assert!(parse_bytes("lots").is_err());
    }

    /// Every `serve` flag has help text and an environment variable (12-factor), shown by `--help`.
    #[test]
    fn every_serve_flag_has_help_and_an_environment_variable() {
        use clap::CommandFactory;
        let mut cli = super::Cli::command();
        let serve = cli
            .find_subcommand_mut("serve")
            .expect("a serve subcommand");
        let mut names = Vec::new();
        for arg in serve.get_arguments() {
            let id = arg.get_id().as_str();
            if arg.is_global_set() || id == "help" {
                continue;
            }
            assert!(arg.get_help().is_some(), "--{id} has no help text");
            let env = arg
                .get_env()
                .unwrap_or_else(|| panic!("--{id} has no environment variable"));
            let env = env.to_string_lossy().to_string();
            assert!(env.starts_with("MDD_"), "--{id}: {env}");
            names.push(env);
        }
        assert!(names.len() >= 12, "{names:?}");
        for want in ["MDD_GRPC_ADDR", "MDD_HTTP_ADDR", "MDD_DATA_DIR"] {
            assert!(names.iter().any(|n| n == want), "{want} missing: {names:?}");
        }
        let help = serve.render_long_help().to_string();
        for n in &names {
            assert!(
                help.contains(&format!("[env: {n}")),
                "--help does not name {n}:\n{help}"
            );
        }
    }

    #[test]
    fn durations_parse_with_units() {
        assert_eq!(parse_duration("15s").unwrap(), Duration::from_secs(15));
        assert_eq!(parse_duration("500ms").unwrap(), Duration::from_millis(500));
        assert_eq!(parse_duration("2m").unwrap(), Duration::from_secs(120));
        assert_eq!(parse_duration("1.5").unwrap(), Duration::from_millis(1500));
        assert!(parse_duration("-1s").is_err());
        assert!(parse_duration("soon").is_err());
    }
}
