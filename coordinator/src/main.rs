//! `coordinator`: the training service's coordinator (`serve`) and its client commands.

use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand};
use mdd_api::auth::{Token, TOKEN_ENV, TOKEN_FILE_ENV};
use mdd_common::spec::Branch;
use mdd_coordinator::commands::{bench_exchange, client as client_commands, demo, serve};
use mdd_coordinator::dashboard::gallery_store::SampleBudget;
use mdd_coordinator::grpc::auth::RequireToken;
use mdd_coordinator::grpc::rate_limit;
use mdd_coordinator::state;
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
    /// Download a branch's newest checkpoint (weights, safetensors).
    Export {
        job: String,
        #[arg(long, default_value = "unsup")]
        branch: Branch,
        /// A specific checkpoint step instead of the newest.
        #[arg(long)]
        step: Option<u64>,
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
    /// Dataset paths in job specs must lie under one of these (repeatable; none = any existing path). In the
    /// environment: paths separated by ':'.
    #[arg(long = "data-root", env = "MDD_DATA_ROOTS", value_delimiter = ':')]
    data_roots: Vec<PathBuf>,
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
    /// Requests per second each gRPC connection may make (sustained); more get ResourceExhausted.
    #[arg(long, env = "MDD_MAX_RPS", default_value_t = rate_limit::DEFAULT_MAX_RPS, value_parser = clap::value_parser!(u32).range(1..))]
    max_rps: u32,
    /// Requests each gRPC connection may make at once above --max-rps.
    #[arg(long, env = "MDD_MAX_BURST", default_value_t = rate_limit::DEFAULT_MAX_BURST, value_parser = clap::value_parser!(u32).range(1..))]
    max_burst: u32,
    /// Bytes of dashboard sample rows (the gallery's pictures) the store keeps per job, oldest rows going first
    /// and the latest row always kept (e.g. 16MiB, 500KiB, 1048576).
    #[arg(long, env = "MDD_SAMPLE_BYTES_PER_JOB", default_value = "16MiB", value_parser = parse_bytes)]
    sample_bytes_per_job: u64,
    /// Bytes of dashboard sample rows the store keeps over every job: the oldest rows go first.
    #[arg(long, env = "MDD_SAMPLE_BYTES", default_value = "256MiB", value_parser = parse_bytes)]
    sample_bytes: u64,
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
                let config = state::Config {
                    data_dir: a.data_dir,
                    data_roots: a.data_roots,
                    heartbeat_timeout: a.heartbeat_timeout,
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
                let options = serve::ServeOptions {
                    tls: a
                        .tls_cert
                        .zip(a.tls_key)
                        .map(|(cert, key)| serve::TlsFiles { cert, key }),
                    rate_limit: rate_limit::RateLimit {
                        max_rps: a.max_rps,
                        max_burst: a.max_burst,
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
            Command::Export {
                job,
                branch,
                step,
                output,
                conn,
            } => client_commands::export(&conn.coordinator, &job, branch, step, &output).await,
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
    use super::{parse_bytes, parse_duration};
    use std::time::Duration;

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
