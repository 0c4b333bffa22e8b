//! The worker binary: training (merged in by the lead) and tool subcommands.

mod cmd_bench;
mod cmd_eval;
mod cmd_predict;
mod cmd_synth;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "worker", about = "Mutual-distillation depth worker and tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write the synthetic KITTI-like dataset to disk.
    Synth(cmd_synth::SynthArgs),
    /// Time one branch's inference and training step, and the bilinear sampler (use a release build).
    Bench(cmd_bench::BenchArgs),
    /// Depth metrics (Monodepth2's protocol) and AUSE/AURG of a checkpoint on a split, or of saved predictions.
    Eval(cmd_eval::EvalArgs),
    /// Depth and uncertainty maps for your own images, at their own resolution.
    Predict(cmd_predict::PredictArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Synth(args) => cmd_synth::run(&args),
        Command::Bench(args) => cmd_bench::run(&args),
        Command::Eval(args) => cmd_eval::run(&args),
        Command::Predict(args) => cmd_predict::run(&args),
    }
}
