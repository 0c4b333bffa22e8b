//! `worker`: trains one branch of the coordinator's jobs (`worker --branch sup|unsup --coordinator URL`).

mod client;
mod grpc_peer;
mod health;
mod run_loop;

use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "worker",
    version,
    about = "Training worker of the mutual-distillation depth service"
)]
struct Cli {
    #[command(flatten)]
    train: run_loop::TrainArgs,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    run_loop::run(&cli.train)
}
