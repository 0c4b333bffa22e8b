//! `worker predict`: depth and uncertainty maps for one's own images, at each image's own resolution.
//!
//! For every input `STEM.ext` it writes to `--out` what Monodepth2's `test_simple.py` writes, under its names:
//! `STEM_disp.npy` (float32 1×1×h×w scaled disparity at the network's resolution), `STEM_depth.npy` (the same
//! as metric depth, as `--pred_metric_depth` writes it) and `STEM_disp.jpeg` (magma disparity); and at the image's
//! own resolution `STEM_depth_fullres.npy` (float32 metres), `STEM_depth.png` (uint16, value/256 m),
//! `STEM_uncertainty.npy` (float32 log σ) and `STEM_uncertainty_hot.png` (see `mdd_common::predict`). A folder
//! stands for the `.png`/`.jpg`/`.jpeg` files directly inside it. A file that cannot be read is reported by name
//! and the others still run; the command fails at the end if any did.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use mdd_common::predict::{predict_image, read_image, write_prediction, LoadedModel};

#[derive(clap::Args, Debug)]
pub struct PredictArgs {
    /// A branch checkpoint (as the trainer writes it or `coordinator export` fetches it).
    #[arg(long, value_name = "CKPT")]
    pub checkpoint: PathBuf,
    /// Images (PNG or JPEG, any size, RGB, RGBA or grey) or folders of them.
    #[arg(value_name = "IMAGE|DIR", required = true)]
    pub inputs: Vec<PathBuf>,
    /// Folder for the outputs (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Network input width (a multiple of 32; default: the job's training width).
    #[arg(long, value_name = "W", requires = "height")]
    pub width: Option<usize>,
    /// Network input height (a multiple of 32; default: the job's training height).
    #[arg(long, value_name = "H", requires = "width")]
    pub height: Option<usize>,
}

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

fn is_image_name(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The images to process, in order, and the inputs that could not be listed (with why).
fn collect_inputs(inputs: &[PathBuf]) -> (Vec<PathBuf>, Vec<(PathBuf, String)>, bool) {
    let mut files = Vec::new();
    let mut failures = Vec::new();
    let mut any_dir = false;
    for input in inputs {
        if input.is_dir() {
            any_dir = true;
            match std::fs::read_dir(input) {
                Ok(entries) => {
                    let mut found: Vec<PathBuf> = entries
                        .filter_map(|e| e.ok().map(|e| e.path()))
                        .filter(|p| p.is_file() && is_image_name(p))
                        .collect();
                    found.sort();
                    if found.is_empty() {
                        failures.push((
                            input.clone(),
                            "the folder holds no .png, .jpg or .jpeg file".into(),
                        ));
                    }
                    files.extend(found);
                }
                Err(e) => failures.push((input.clone(), format!("cannot list the folder: {e}"))),
            }
        } else {
            files.push(input.clone());
        }
    }
    (files, failures, any_dir)
}

pub fn run(args: &PredictArgs) -> Result<()> {
    let bytes = std::fs::read(&args.checkpoint)
        .with_context(|| format!("{}: cannot read the checkpoint", args.checkpoint.display()))?;
    let dev = Device::Cpu;
    let model = LoadedModel::from_checkpoint(&bytes, &dev).with_context(|| {
        format!(
            "{}: not a usable branch checkpoint",
            args.checkpoint.display()
        )
    })?;
    let net_w = args.width.unwrap_or(model.spec.dataset.width);
    let net_h = args.height.unwrap_or(model.spec.dataset.height);
    if net_w == 0 || net_h == 0 || !net_w.is_multiple_of(32) || !net_h.is_multiple_of(32) {
        bail!("--width {net_w} --height {net_h}: both must be positive multiples of 32");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the output folder", args.out.display()))?;

    let (files, mut failures, any_dir) = collect_inputs(&args.inputs);
    let bar = if any_dir {
        ProgressBar::new(files.len() as u64).with_style(
            ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
                .expect("a fixed, valid template")
                .progress_chars("=> "),
        )
    } else {
        ProgressBar::hidden()
    };
    bar.set_message("predicting");
    let mut stems: HashMap<String, PathBuf> = HashMap::new();
    let mut done = 0usize;
    for path in &files {
        let result = (|| -> Result<()> {
            let stem = path
                .file_stem()
                .and_then(|s| s.to_str())
                .with_context(|| format!("{}: the file name is not valid UTF-8", path.display()))?
                .to_string();
            if let Some(first) = stems.get(&stem) {
                bail!(
                    "{}: its outputs would overwrite those of {} (same file stem {stem:?}); \
                     predict them into different --out folders",
                    path.display(),
                    first.display()
                );
            }
            let rgb = read_image(path)?;
            let p = predict_image(&model.net, &model.spec, &dev, &rgb, net_w, net_h)
                .with_context(|| format!("{}: prediction failed", path.display()))?;
            write_prediction(&args.out, &stem, &p)?;
            stems.insert(stem, path.clone());
            Ok(())
        })();
        match result {
            Ok(()) => done += 1,
            Err(e) => {
                bar.suspend(|| eprintln!("error: {e:#}"));
                failures.push((path.clone(), format!("{e:#}")));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();

    println!(
        "predicted {done} of {} image(s) into {} ({} failed)",
        files.len(),
        args.out.display(),
        failures.len()
    );
    if failures.is_empty() {
        return Ok(());
    }
    for (path, why) in &failures {
        println!("  failed: {}: {why}", path.display());
    }
    bail!(
        "{} input(s) failed; the others were written",
        failures.len()
    )
}
