//! `worker eval`: the seven depth metrics with Monodepth2's protocol, in one of two modes.
//!
//! * `--checkpoint CKPT --data DIR --split val|test`: runs a branch checkpoint over a split of a KITTI-layout
//!   tree (`DIR/splits/<name>/<split>_files.txt`, as `worker synth` writes it) and also reports AUSE/AURG of the
//!   predicted σ, with the protocol the trainer validates with (`eval.protocol` of the checkpoint's job, or
//!   `--protocol`: the ground truth and mask; `eval_options_for`: metric depth, median scaling only for a model
//!   trained on monocular video alone) unless `--median-scaling`, `--scale F` or `--eval-split` say otherwise.
//!   With `--format cityscapes`, `DIR` is a Cityscapes tree and the split its `val` or `test` folder
//!   (`mdd_common::data::cityscapes`: bottom 25 % cropped, depth from disparity), masked to 1e-3 < gt < 80 m
//!   without a crop and median-scaled (another camera than the one trained on, as the field evaluates
//!   Cityscapes) unless `--scale F`. `--save-pred FILE.npy` also saves the disparities, as Monodepth2's
//!   `--save_pred_disps` does.
//! * `--pred PRED.npy --gt gt_depths.npz`: Monodepth2's `evaluate_depth.py --ext_disp_to_eval` on saved
//!   disparities, with its defaults (median scaling on; `--eval-stereo` for ×5.4 without it).
//!
//! A table goes to the terminal; `--json` prints one JSON object instead.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use mdd_common::data::{
    CityscapesDataset, DataConfig, Dataset, FrameId, GtSource, KittiDataset, SparseSource,
};
use mdd_common::evaluate::{eval_options_for, evaluate_model_with_disparities, EvalSummary};
use mdd_common::evaluate_saved::evaluate_saved_files;
use mdd_common::job::eval_gt_source;
use mdd_common::metrics::protocol::RatioStats;
use mdd_common::metrics::{BatchEval, DepthMetrics, EvalOptions, EvalSplit, UncertaintyMetrics};
use mdd_common::npy::{to_npy_bytes, NpyArray, NpyData};
use mdd_common::predict::LoadedModel;
use mdd_common::spec::{Branch, EvalProtocol, JobSpec};
use serde::Serialize;

/// The evaluation mask (Monodepth2's `--eval_split`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
#[value(rename_all = "snake_case")]
pub enum EvalSplitArg {
    /// Garg crop and 1e-3 < gt < 80 m (Eigen's split with velodyne ground truth).
    Eigen,
    /// gt > 0, no crop (the improved ground truth of the eigen_benchmark split).
    EigenBenchmark,
    /// gt > 0, no crop.
    Other,
    /// 1e-3 < gt < 80 m, no crop (Cityscapes, whose car hood the loader crops).
    Cityscapes,
}

impl From<EvalSplitArg> for EvalSplit {
    fn from(a: EvalSplitArg) -> Self {
        match a {
            EvalSplitArg::Eigen => EvalSplit::Eigen,
            EvalSplitArg::EigenBenchmark => EvalSplit::EigenBenchmark,
            EvalSplitArg::Other => EvalSplit::Other,
            EvalSplitArg::Cityscapes => EvalSplit::Cityscapes,
        }
    }
}

/// The layout of `--data`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataFormat {
    /// A KITTI raw tree with Monodepth2 split files under `splits/` (e.g. from `worker synth`).
    Kitti,
    /// A Cityscapes tree (leftImg8bit/, disparity/, camera/; rightImg8bit/ optional).
    Cityscapes,
}

/// The evaluation protocol of a synthetic checkpoint (`eval.protocol`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProtocolArg {
    Kitti,
    Dense,
}

impl From<ProtocolArg> for EvalProtocol {
    fn from(a: ProtocolArg) -> Self {
        match a {
            ProtocolArg::Kitti => EvalProtocol::Kitti,
            ProtocolArg::Dense => EvalProtocol::Dense,
        }
    }
}

/// Which list of the dataset.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitArg {
    Val,
    Test,
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// A branch checkpoint (as the trainer writes it or `coordinator export` fetches it).
    #[arg(long, value_name = "CKPT", requires = "data", conflicts_with_all = ["pred", "gt"])]
    pub checkpoint: Option<PathBuf>,
    /// Root of a KITTI-layout tree with a `splits/` folder (e.g. written by `worker synth`), or of a
    /// Cityscapes tree with `--format cityscapes`.
    #[arg(long, value_name = "DIR", requires = "checkpoint")]
    pub data: Option<PathBuf>,
    /// The layout of `--data`.
    #[arg(long, value_enum, default_value = "kitti", requires = "checkpoint")]
    pub format: DataFormat,
    /// Also save the disparities: float32 N x H x W at the network's resolution, Monodepth2's scaled
    /// disparity (post-processed with --post-process), as its --save_pred_disps does.
    #[arg(long, value_name = "FILE.npy", requires = "checkpoint")]
    pub save_pred: Option<PathBuf>,
    /// Which list of `DIR/splits/<name>/` to evaluate.
    #[arg(long, value_enum, default_value = "test")]
    pub split: SplitArg,
    /// The folder under `DIR/splits/` (default: the only one that holds the list).
    #[arg(long, value_name = "NAME", requires = "checkpoint")]
    pub split_name: Option<String>,
    /// Evaluate only the first N images of the list.
    #[arg(long, value_name = "N", requires = "checkpoint")]
    pub limit: Option<usize>,
    /// Scale each prediction by median(gt)/median(pred) (for scale-ambiguous monocular models).
    #[arg(long, conflicts_with_all = ["scale", "pred"])]
    pub median_scaling: bool,
    /// Multiply predicted depths by F (Monodepth2's --pred_depth_scale_factor).
    #[arg(long, value_name = "F")]
    pub scale: Option<f64>,
    /// Monodepth2's post-processing: average with the prediction of the mirrored image.
    #[arg(long, requires = "checkpoint")]
    pub post_process: bool,
    /// Print the results as one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Saved predictions: a float32 N x H x W .npy of disparities from Monodepth2's disp_to_depth.
    #[arg(long, value_name = "PRED.npy", requires = "gt")]
    pub pred: Option<PathBuf>,
    /// Monodepth2's ground truth (`data`: N x H x W float32, or an object array of H_i x W_i maps).
    #[arg(long, value_name = "gt_depths.npz", requires = "pred")]
    pub gt: Option<PathBuf>,
    /// The evaluation mask (default: eigen for saved predictions; for a checkpoint, what the trainer
    /// validates with: its job's `eval.protocol`).
    #[arg(long, value_enum)]
    pub eval_split: Option<EvalSplitArg>,
    /// For a checkpoint of synthetic data: score it under this protocol instead of its job's own
    /// (`kitti`: the velodyne ground truth, eigen mask; `dense`: the rendered depth, gt > 0).
    #[arg(long, value_enum, requires = "checkpoint")]
    pub protocol: Option<ProtocolArg>,
    /// Stereo-trained predictions: ×5.4 and no median scaling (Monodepth2's --eval_stereo).
    #[arg(long, requires = "pred")]
    pub eval_stereo: bool,
    /// No per-image median scaling (Monodepth2's --disable_median_scaling).
    #[arg(long, requires = "pred")]
    pub disable_median_scaling: bool,
}

/// The JSON printed by `--json`.
#[derive(Serialize)]
struct Report<'a> {
    mode: &'static str,
    images: usize,
    options: &'a EvalOptions,
    post_process: bool,
    depth: &'a DepthMetrics,
    #[serde(skip_serializing_if = "Option::is_none")]
    uncertainty: Option<&'a UncertaintyMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ratios: Option<&'a RatioStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    checkpoint: Option<CheckpointInfo>,
}

#[derive(Serialize)]
struct CheckpointInfo {
    path: String,
    branch: String,
    job: String,
    step: u64,
    split_file: String,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    match (&args.checkpoint, &args.data, &args.pred, &args.gt) {
        (Some(ckpt), Some(data), None, None) => run_checkpoint(args, ckpt, data),
        (None, None, Some(pred), Some(gt)) => run_saved(args, pred, gt),
        _ => bail!(
            "give either --checkpoint CKPT --data DIR (evaluate a model) or --pred PRED.npy --gt gt_depths.npz \
             (evaluate saved predictions)"
        ),
    }
}

fn check_scale(scale: Option<f64>) -> Result<()> {
    if let Some(s) = scale {
        if !(s.is_finite() && s > 0.0) {
            bail!("--scale {s}: the scale factor must be a finite number > 0");
        }
    }
    Ok(())
}

fn saved_options(args: &EvalArgs) -> Result<EvalOptions> {
    check_scale(args.scale)?;
    let split = args.eval_split.map_or(EvalSplit::Eigen, EvalSplit::from);
    let mut opts = if args.eval_stereo {
        if args.scale.is_some() {
            bail!("--eval-stereo sets the scale to 5.4; do not combine it with --scale");
        }
        EvalOptions::stereo(split)
    } else {
        EvalOptions::mono(split)
    };
    if args.disable_median_scaling {
        opts.median_scaling = false;
    }
    if let Some(s) = args.scale {
        opts.scale = s;
    }
    Ok(opts)
}

/// The trainer's protocol for this branch ([`eval_options_for`]: metric depth, or median scaling for a model
/// trained on monocular video alone), with the mask and scaling flags applied on top.
fn checkpoint_options(args: &EvalArgs, spec: &JobSpec, branch: Branch) -> Result<EvalOptions> {
    check_scale(args.scale)?;
    let mut opts = eval_options_for(spec, branch);
    if let Some(split) = args.eval_split {
        opts.split = split.into();
    }
    if args.median_scaling {
        opts.median_scaling = true;
    } else if let Some(s) = args.scale {
        opts.scale = s;
        opts.median_scaling = false;
    } else if opts.median_scaling {
        tracing::info!(
            "this checkpoint was trained on monocular video alone, so its depth has no metric scale: \
             evaluating with per-image median scaling (pass --scale 1 for raw depths)"
        );
    }
    Ok(opts)
}

/// `DIR/splits/<name>/<split>_files.txt`, the name given or the only folder that has the list.
fn find_split_file(root: &Path, name: Option<&str>, split: SplitArg) -> Result<PathBuf> {
    let file = match split {
        SplitArg::Val => "val_files.txt",
        SplitArg::Test => "test_files.txt",
    };
    let splits = root.join("splits");
    if let Some(name) = name {
        let p = splits.join(name).join(file);
        if !p.is_file() {
            bail!(
                "{}: no such split list (check --data and --split-name)",
                p.display()
            );
        }
        return Ok(p);
    }
    let entries = std::fs::read_dir(&splits).with_context(|| {
        format!(
            "{}: cannot list the split folders; --data must be a dataset root with a splits/ folder \
             (as `worker synth` writes it)",
            splits.display()
        )
    })?;
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.with_context(|| format!("listing {}", splits.display()))?;
        let p = entry.path().join(file);
        if p.is_file() {
            found.push(p);
        }
    }
    found.sort();
    match found.len() {
        0 => bail!("no folder under {} holds {file}", splits.display()),
        1 => Ok(found.remove(0)),
        _ => bail!(
            "several folders under {} hold {file} ({}); choose one with --split-name",
            splits.display(),
            found
                .iter()
                .filter_map(|p| p.parent()?.file_name()?.to_str().map(str::to_string))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn describe(opts: &EvalOptions) -> String {
    let split = match opts.split {
        EvalSplit::Eigen => "eigen mask (Garg crop, 1e-3 < gt < 80 m)",
        EvalSplit::EigenBenchmark => "eigen_benchmark mask (gt > 0)",
        EvalSplit::Other => "gt > 0 mask",
        EvalSplit::Cityscapes => "cityscapes mask (1e-3 < gt < 80 m, car hood cropped)",
    };
    let scaling = match (opts.median_scaling, opts.scale) {
        (true, s) if s != 1.0 => format!("x{s} then per-image median scaling"),
        (true, _) => "per-image median scaling".to_string(),
        (false, s) if s != 1.0 => format!("fixed scale x{s}"),
        (false, _) => "no scaling (metric depth)".to_string(),
    };
    format!("{split}, {scaling}")
}

fn print_table(
    what: &str,
    images: usize,
    opts: &EvalOptions,
    depth: &DepthMetrics,
    ratios: Option<&RatioStats>,
    uncertainty: Option<&UncertaintyMetrics>,
) {
    println!("{what}: {images} images, {}", describe(opts));
    if let Some(r) = ratios {
        println!(
            " Scaling ratios | med: {:0.3} | std: {:0.3}",
            r.median, r.std
        );
    }
    println!();
    println!("{}", DepthMetrics::table_header());
    println!("{depth}");
    if let Some(u) = uncertainty {
        println!();
        println!("AUSE / AURG of sigma");
        println!("{}", UncertaintyMetrics::table_header());
        println!("{u}");
    }
}

fn run_saved(args: &EvalArgs, pred: &Path, gt: &Path) -> Result<()> {
    let opts = saved_options(args)?;
    let BatchEval {
        mean,
        per_image,
        ratios,
    } = evaluate_saved_files(pred, gt, &opts)?;
    if args.json {
        let report = Report {
            mode: "saved_predictions",
            images: per_image.len(),
            options: &opts,
            post_process: false,
            depth: &mean,
            uncertainty: None,
            ratios: ratios.as_ref(),
            checkpoint: None,
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(
            &pred.display().to_string(),
            per_image.len(),
            &opts,
            &mean,
            ratios.as_ref(),
            None,
        );
    }
    Ok(())
}

fn run_checkpoint(args: &EvalArgs, ckpt: &Path, root: &Path) -> Result<()> {
    let bytes = std::fs::read(ckpt)
        .with_context(|| format!("{}: cannot read the checkpoint", ckpt.display()))?;
    let dev = Device::Cpu;
    let mut model = LoadedModel::from_checkpoint(&bytes, &dev)
        .with_context(|| format!("{}: not a usable branch checkpoint", ckpt.display()))?;
    if let Some(p) = args.protocol {
        model.spec.eval.protocol = p.into();
        model
            .spec
            .eval
            .validate(model.spec.dataset.source)
            .context("--protocol")?;
    }
    let mut opts = checkpoint_options(args, &model.spec, model.branch)?;
    let mut cfg = DataConfig::new(model.spec.dataset.width, model.spec.dataset.height);
    cfg.frames = vec![FrameId::Cur];
    cfg.sparse_source = SparseSource::None;
    cfg.gt_source = eval_gt_source(&model.spec);
    cfg.instances = false;
    let (data, split_file): (Box<dyn Dataset>, PathBuf) = match args.format {
        DataFormat::Kitti => {
            let split_file = find_split_file(root, args.split_name.as_deref(), args.split)?;
            let data = KittiDataset::open(root, &split_file, cfg).with_context(|| {
                format!("opening {} under {}", split_file.display(), root.display())
            })?;
            (Box::new(data), split_file)
        }
        DataFormat::Cityscapes => {
            // The ground truth of a Cityscapes tree is its disparity maps, whatever the job scored with.
            let mut cfg = cfg;
            cfg.gt_source = GtSource::Auto;
            let split = match args.split {
                SplitArg::Val => "val",
                SplitArg::Test => "test",
            };
            if args.eval_split.is_none() {
                opts.split = EvalSplit::Cityscapes;
            }
            // Another camera than the one trained on: median scaling, as the field evaluates Cityscapes,
            // unless a fixed scale is asked for.
            if args.scale.is_none() {
                opts.median_scaling = true;
            }
            let data = CityscapesDataset::open(root, split, cfg).with_context(|| {
                format!(
                    "opening the Cityscapes {split} split under {}",
                    root.display()
                )
            })?;
            (Box::new(data), root.join("leftImg8bit").join(split))
        }
    };
    let data = data.as_ref();
    let limit = args.limit.unwrap_or(usize::MAX);
    let total = limit.min(data.len()) as u64;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .expect("a fixed, valid template")
            .progress_chars("=> "),
    );
    bar.set_message("evaluating");
    let mut disps: Vec<f32> = Vec::new();
    let mut saved = 0usize;
    let keep = args.save_pred.is_some();
    let summary: EvalSummary = evaluate_model_with_disparities(
        &model.net,
        &model.spec,
        &dev,
        data,
        limit,
        &opts,
        args.post_process,
        &mut |done, _| bar.set_position(done as u64),
        &mut |d| {
            if keep {
                disps.extend_from_slice(d);
                saved += 1;
            }
        },
    )
    .with_context(|| format!("evaluating {} on {}", ckpt.display(), split_file.display()))?;
    bar.finish_and_clear();
    if let Some(path) = &args.save_pred {
        let (h, w) = (model.spec.dataset.height, model.spec.dataset.width);
        let a = NpyArray::new("disparities", vec![saved, h, w], NpyData::F32(disps))
            .context("the saved disparities do not have the network's size")?;
        std::fs::write(path, to_npy_bytes(&a))
            .with_context(|| format!("{}: cannot write the disparities", path.display()))?;
    }
    if args.json {
        let report = Report {
            mode: "checkpoint",
            images: summary.images,
            options: &summary.options,
            post_process: summary.post_process,
            depth: &summary.depth,
            uncertainty: Some(&summary.uncertainty),
            ratios: summary.ratios.as_ref(),
            checkpoint: Some(CheckpointInfo {
                path: ckpt.display().to_string(),
                branch: model.branch.as_str().to_string(),
                job: model.spec.name.clone(),
                step: model.next_step,
                split_file: split_file.display().to_string(),
            }),
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let what = format!(
            "{} ({} branch, step {}) on {}{}",
            ckpt.display(),
            model.branch,
            model.next_step,
            split_file.display(),
            if summary.post_process {
                ", post-processed"
            } else {
                ""
            }
        );
        print_table(
            &what,
            summary.images,
            &summary.options,
            &summary.depth,
            summary.ratios.as_ref(),
            Some(&summary.uncertainty),
        );
    }
    Ok(())
}
