//! `worker synth`: writes the synthetic KITTI-like dataset to disk.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use mdd_common::data::synthetic::writer::{split_dir, write_dataset};
use mdd_common::data::SyntheticConfig;

/// Generate the synthetic dataset in the KITTI raw layout (images, velodyne scans,
/// calibration, annotated and dense depth, instance masks, Monodepth2 split files and
/// gt_depths.npz).
#[derive(clap::Args, Debug, Clone)]
pub struct SynthArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of drives.
    #[arg(long, default_value_t = 2)]
    pub drives: usize,
    /// Frames per drive.
    #[arg(long, default_value_t = 50)]
    pub frames: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 192)]
    pub height: usize,
    /// Seed of every random choice (same arguments give byte-identical files).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// LiDAR azimuth step in degrees (0.17 = HDL-64E at 10 Hz, as in KITTI).
    #[arg(long, default_value_t = 0.17)]
    pub lidar_azimuth_step: f64,
    /// With three or more drives: how many of the last drives are the test list.
    #[arg(long, default_value_t = 1)]
    pub test_drives: usize,
    /// Keep every n-th of the LiDAR's 64 lasers (1 = all).
    #[arg(long, default_value_t = 1)]
    pub lidar_beam_stride: usize,
    /// Annotated depth from the scans of frames f − k ..= f + k, cleaned against the rendered depth
    /// (0 = the dense depth wherever the LiDAR could have measured it).
    #[arg(long, default_value_t = 0)]
    pub annotated_window: usize,
    /// Standard deviation of the cameras' per-pixel noise, in [0, 1] units.
    #[arg(long, default_value_t = 0.0)]
    pub sensor_noise: f64,
    /// Standard deviation of each view's gain (every frame and camera its own draw).
    #[arg(long, default_value_t = 0.0)]
    pub exposure_jitter: f64,
}

pub fn run(args: &SynthArgs) -> anyhow::Result<()> {
    let cfg = SyntheticConfig {
        drives: args.drives,
        frames_per_drive: args.frames,
        width: args.width,
        height: args.height,
        seed: args.seed,
        lidar_azimuth_step_deg: args.lidar_azimuth_step,
        test_drives: args.test_drives,
        lidar_beam_stride: args.lidar_beam_stride,
        annotated_window: args.annotated_window,
        sensor_noise: args.sensor_noise,
        exposure_jitter: args.exposure_jitter,
    };
    cfg.validate().context("invalid synth arguments")?;
    let total = (cfg.drives * cfg.frames_per_drive) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} frames ({per_sec}, eta {eta})",
        )
        .context("progress bar template")?,
    );
    let start = Instant::now();
    let summary = write_dataset(&cfg, &args.out, &|done, _| bar.set_position(done as u64))
        .with_context(|| format!("writing the synthetic dataset to {}", args.out.display()))?;
    bar.finish();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} frames ({} files, {:.1} MB) to {} in {:.1} s; splits in {}",
        summary.frames,
        summary.files,
        summary.bytes as f64 / 1e6,
        args.out.display(),
        secs,
        split_dir(&args.out).display()
    );
    Ok(())
}
