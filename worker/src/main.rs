//! The worker binary: training (`worker --branch sup|unsup --coordinator URL [--threads N]`) and tool
//! subcommands.

mod commands;
mod device;
mod train;

use train::run_loop;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "worker",
    version,
    about = "Mutual-distillation depth worker and tools",
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Without a subcommand: train one branch of the coordinator's jobs.
    #[command(flatten)]
    train: run_loop::TrainArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Write the synthetic KITTI-like dataset to disk.
    Synth(commands::synth::SynthArgs),
    /// Time one branch's inference and training step, and the bilinear sampler (use a release build).
    Bench(commands::bench::BenchArgs),
    /// Depth metrics (Monodepth2's protocol) and AUSE/AURG of a checkpoint on a split, or of saved predictions.
    Eval(commands::eval::EvalArgs),
    /// Depth and uncertainty maps for your own images, at their own resolution.
    Predict(commands::predict::PredictArgs),
    /// A checkpoint as Monodepth2's model files (encoder.pth, depth.pth, uncertainty.pth).
    Export(commands::export::ExportArgs),
}

fn main() -> anyhow::Result<()> {
    // Before any thread starts: candle's element-wise pool would spin against rayon's.
    let candle_on_caller = mdd_common::elementwise_pool::keep_candle_elementwise_on_caller();
    // Before any thread allocates: every step's buffers are reused instead of mapped and faulted in again.
    let allocator = mdd_common::allocator::keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    if candle_on_caller {
        tracing::debug!(
            "CANDLE_NUM_THREADS=1: candle's element-wise ops run on the calling thread"
        );
    }
    tracing::debug!(
        ?allocator,
        "allocator: large blocks from the heap, freed memory kept"
    );
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Synth(args)) => commands::synth::run(&args),
        Some(Command::Bench(args)) => commands::bench::run(&args),
        Some(Command::Eval(args)) => commands::eval::run(&args),
        Some(Command::Predict(args)) => commands::predict::run(&args),
        Some(Command::Export(args)) => commands::export::run(&args),
        None => run_loop::run(&cli.train),
    }
}
