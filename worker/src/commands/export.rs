//! `worker export`: a local branch checkpoint as Monodepth2's model folder (`encoder.pth`, `depth.pth`,
//! `uncertainty.pth`, and the pose files when the branch has a pose network), as `coordinator export --format
//! monodepth2` writes it from the coordinator's copy (see `mdd_common::monodepth2::export`).

use std::path::PathBuf;

use anyhow::{Context, Result};

/// The formats `export` writes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// Monodepth2's `trainer.save_model` folder, for its `test_simple.py` and `evaluate_depth.py`.
    Monodepth2,
}

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// A branch checkpoint (as the trainer writes it or `coordinator export` fetches it).
    #[arg(long, value_name = "CKPT")]
    pub checkpoint: PathBuf,
    /// The format to write.
    #[arg(long, value_enum, default_value = "monodepth2")]
    pub format: ExportFormat,
    /// Folder for the files (created if missing; files of the same names are replaced).
    #[arg(short, long, value_name = "DIR")]
    pub output: PathBuf,
}

pub fn run(args: &ExportArgs) -> Result<()> {
    let bytes = std::fs::read(&args.checkpoint)
        .with_context(|| format!("{}: cannot read the checkpoint", args.checkpoint.display()))?;
    match args.format {
        ExportFormat::Monodepth2 => {
            let files = mdd_common::monodepth2::export_checkpoint(&bytes, &args.output)
                .with_context(|| {
                    format!(
                        "exporting {} as Monodepth2 model files",
                        args.checkpoint.display()
                    )
                })?;
            for f in &files {
                println!("{}", f.display());
            }
        }
    }
    Ok(())
}
