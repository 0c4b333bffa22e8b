//! Evaluating a depth network over a dataset: Monodepth2's protocol on every sample with ground truth, the
//! mean of the seven depth metrics over images, and the mean AUSE/AURG of the predicted σ = exp(log σ).
//! `worker eval --checkpoint` and the trainer's periodic validation both call [`evaluate_model`], with the
//! protocol of the branch ([`eval_options_for`]); [`evaluate_branch`] is the trainer's form of it.
//!
//! Per sample, the current frame (at the network's size) goes through the network in eval mode; the finest
//! sigmoid disparity becomes Monodepth2's scaled disparity (`disp_to_depth` with the job's depth range), which
//! [`prepare_image`] resizes to the ground truth's native size (OpenCV `INTER_LINEAR`), inverts, masks, scales
//! and clamps. σ is resized the same way and read at the same pixels for [`compute_aucs`]. With
//! post-processing, the image and its mirror image go through the network as one batch and both the disparity
//! and σ are blended with Monodepth2's edge-aware weights ([`post_process_disparity`]).

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::data::{DataError, Dataset, Image};
use crate::geometry::disp_to_depth;
use crate::metrics::protocol::{ratio_stats, RatioStats};
use crate::metrics::{
    compute_aucs, compute_errors, flip_horizontal, post_process_disparity, prepare_image,
    resize_inter_linear, DepthMetrics, DepthMetricsMean, EvalOptions, EvalSplit, MapView,
    MetricsError, UncertaintyMetrics, UncertaintyMetricsMean,
};
use crate::model::DepthNet;
use crate::spec::{Branch, EvalProtocol, JobKind, JobSpec, UnsupMode};
use crate::train::Role;

/// What can go wrong evaluating a network over a dataset.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("sample {index}: {source}")]
    Data {
        index: usize,
        #[source]
        source: DataError,
    },
    #[error(
        "sample {id} has no ground-truth depth; evaluate a split whose samples have it \
         (the val/test lists of a dataset written by `worker synth`, or KITTI with annotated or velodyne depth)"
    )]
    NoGroundTruth { id: String },
    #[error(
        "sample {id}: the image is {c}x{h}x{w} but the network takes 3x{net_h}x{net_w}; \
         open the dataset at the job's training size (dataset.width x dataset.height)"
    )]
    InputSize {
        id: String,
        c: usize,
        h: usize,
        w: usize,
        net_h: usize,
        net_w: usize,
    },
    #[error("sample {id}: {source}")]
    Metrics {
        id: String,
        #[source]
        source: MetricsError,
    },
    #[error("nothing to evaluate: the dataset {name:?} has no samples")]
    Empty { name: String },
    #[error("the network failed: {0}")]
    Network(#[from] candle_core::Error),
}

/// The result of evaluating a network over a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Mean over images of the seven depth metrics.
    pub depth: DepthMetrics,
    /// Mean over images of AUSE/AURG of σ for abs_rel, rmse and a1.
    pub uncertainty: UncertaintyMetrics,
    /// Number of images evaluated.
    pub images: usize,
    /// Median-scaling ratios' median and spread, when median scaling is on.
    pub ratios: Option<RatioStats>,
    /// The protocol's settings.
    pub options: EvalOptions,
    /// Whether Monodepth2's flip post-processing was applied.
    pub post_process: bool,
}

/// One image's network output at the network's size: Monodepth2's scaled disparity and σ, row-major.
struct NetOutput {
    disp: Vec<f32>,
    sigma: Vec<f32>,
}

/// Runs the network on one image (and its mirror image when `post_process`): scaled disparity and σ.
fn infer(
    net: &DepthNet,
    spec: &JobSpec,
    dev: &Device,
    img: &Image,
    post_process: bool,
    id: &str,
) -> Result<NetOutput, EvalError> {
    let (h, w) = (img.h, img.w);
    let x = Tensor::from_vec(img.data.clone(), (1, 3, h, w), dev)?;
    let x = if post_process {
        Tensor::cat(&[&x, &x.flip(&[3])?], 0)?
    } else {
        x
    };
    let out = net.forward_t(&x, false)?;
    let (scaled, _) = disp_to_depth(&out.disp[0], spec.model.min_depth, spec.model.max_depth)?;
    let sigma = out.log_sigma[0].exp()?;
    let scaled: Vec<f32> = scaled.flatten_all()?.to_vec1()?;
    let sigma: Vec<f32> = sigma.flatten_all()?.to_vec1()?;
    if !post_process {
        return Ok(NetOutput {
            disp: scaled,
            sigma,
        });
    }
    let n = h * w;
    let blend = |v: &[f32]| -> Result<Vec<f32>, EvalError> {
        let err = |source| EvalError::Metrics {
            id: id.to_string(),
            source,
        };
        let view = |d| MapView::new("network output", d, w, h).map_err(err);
        let r = flip_horizontal(view(&v[n..])?);
        post_process_disparity(view(&v[..n])?, view(&r)?).map_err(err)
    };
    Ok(NetOutput {
        disp: blend(&scaled)?,
        sigma: blend(&sigma)?,
    })
}

/// Evaluates `net` on the first `limit` samples of `data` (all of them when `limit` is 0 or at least
/// `data.len()`) with the protocol `opts`. See the module documentation for what is computed.
pub fn evaluate_model(
    net: &DepthNet,
    spec: &JobSpec,
    dev: &Device,
    data: &dyn Dataset,
    limit: usize,
    opts: &EvalOptions,
    post_process: bool,
) -> Result<EvalSummary, EvalError> {
    evaluate_model_with_progress(
        net,
        spec,
        dev,
        data,
        limit,
        opts,
        post_process,
        &mut |_, _| {},
    )
}

/// [`evaluate_model`], calling `progress(done, total)` after each image (for a progress bar).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_model_with_progress(
    net: &DepthNet,
    spec: &JobSpec,
    dev: &Device,
    data: &dyn Dataset,
    limit: usize,
    opts: &EvalOptions,
    post_process: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<EvalSummary, EvalError> {
    evaluate_model_with_disparities(
        net,
        spec,
        dev,
        data,
        limit,
        opts,
        post_process,
        progress,
        &mut |_| {},
    )
}

/// [`evaluate_model_with_progress`], also handing each image's scaled disparity at the network's size
/// (row-major `dataset.height × dataset.width`, post-processed when asked) to `on_disparity`, in order: what
/// Monodepth2's `evaluate_depth.py --save_pred_disps` saves.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_model_with_disparities(
    net: &DepthNet,
    spec: &JobSpec,
    dev: &Device,
    data: &dyn Dataset,
    limit: usize,
    opts: &EvalOptions,
    post_process: bool,
    progress: &mut dyn FnMut(usize, usize),
    on_disparity: &mut dyn FnMut(&[f32]),
) -> Result<EvalSummary, EvalError> {
    let total = if limit == 0 {
        data.len()
    } else {
        limit.min(data.len())
    };
    if total == 0 {
        return Err(EvalError::Empty {
            name: data.name().to_string(),
        });
    }
    let (net_h, net_w) = (spec.dataset.height, spec.dataset.width);
    let mut depth_mean = DepthMetricsMean::new();
    let mut uncert_mean = UncertaintyMetricsMean::new();
    let mut ratios = Vec::new();
    for index in 0..total {
        let sample = data
            .get(index)
            .map_err(|source| EvalError::Data { index, source })?;
        let id = sample.id.clone();
        let gt = sample
            .gt_depth
            .as_ref()
            .ok_or_else(|| EvalError::NoGroundTruth { id: id.clone() })?;
        let img = sample.cur();
        if (img.c, img.h, img.w) != (3, net_h, net_w) {
            return Err(EvalError::InputSize {
                id,
                c: img.c,
                h: img.h,
                w: img.w,
                net_h,
                net_w,
            });
        }
        let out = infer(net, spec, dev, img, post_process, &id)?;
        on_disparity(&out.disp);
        let metrics_err = |source| EvalError::Metrics {
            id: id.clone(),
            source,
        };
        let gt_view = MapView::new("ground truth", &gt.data, gt.w, gt.h).map_err(metrics_err)?;
        let disp_view =
            MapView::new("predicted disparity", &out.disp, net_w, net_h).map_err(metrics_err)?;
        let sigma_view =
            MapView::new("predicted sigma", &out.sigma, net_w, net_h).map_err(metrics_err)?;
        let prepared = prepare_image(gt_view, disp_view, opts).map_err(metrics_err)?;
        let sigma_full = resize_inter_linear(sigma_view, gt.w, gt.h).map_err(metrics_err)?;
        let sigma_at: Vec<f32> = prepared.indices.iter().map(|&i| sigma_full[i]).collect();
        depth_mean.push(&compute_errors(&prepared.gt, &prepared.pred).map_err(metrics_err)?);
        uncert_mean
            .push(&compute_aucs(&prepared.gt, &prepared.pred, &sigma_at).map_err(metrics_err)?);
        if let Some(r) = prepared.ratio {
            ratios.push(r);
        }
        progress(index + 1, total);
    }
    let summary_err = |source| EvalError::Metrics {
        id: format!("(all {total} images of {})", data.name()),
        source,
    };
    let ratios = if ratios.is_empty() {
        None
    } else {
        Some(ratio_stats(&ratios).map_err(summary_err)?)
    };
    let summary = EvalSummary {
        depth: depth_mean.mean().map_err(summary_err)?,
        uncertainty: uncert_mean.mean().map_err(summary_err)?,
        images: total,
        ratios,
        options: *opts,
        post_process,
    };
    tracing::info!(
        dataset = data.name(),
        images = total,
        abs_rel = summary.depth.abs_rel,
        rmse = summary.depth.rmse,
        a1 = summary.depth.a1,
        "evaluated"
    );
    Ok(summary)
}

/// The mean depth metrics and uncertainty AUSE/AURG (abs_rel) of a branch over a list.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    pub metrics: DepthMetrics,
    pub ause: Option<f64>,
    pub aurg: Option<f64>,
    pub images: usize,
    /// Whether per-image median scaling was applied (mono-only models have no metric scale).
    pub median_scaling: bool,
}

/// How a branch's depth is evaluated. The mask follows `eval.protocol`: `kitti` is the Eigen split's (Garg
/// crop, 1e-3 < gt < 80 m, on the velodyne ground truth that [`crate::job::eval_gt_source`] picks), `dense`
/// Monodepth2's rule for any other split (every gt > 0). The depth is metric (no scaling) unless the branch
/// was trained on monocular video alone without LiDAR, which leaves its scale free (Monodepth2's per-image
/// median scaling then applies).
pub fn eval_options_for(spec: &JobSpec, branch: Branch) -> EvalOptions {
    let split = match spec.eval.protocol {
        EvalProtocol::Kitti => EvalSplit::Eigen,
        EvalProtocol::Dense => EvalSplit::Other,
    };
    let role = Role::of(spec.kind, branch);
    let scale_free =
        role == Role::Unsup && spec.loss.unsup_mode == UnsupMode::M && spec.kind != JobKind::Mutual;
    if scale_free {
        EvalOptions::mono(split)
    } else {
        EvalOptions::metric(split)
    }
}

/// The trainer's validation and test evaluation: [`evaluate_model`] with the branch's protocol
/// ([`eval_options_for`]), without post-processing.
pub fn evaluate_branch(
    net: &DepthNet,
    spec: &JobSpec,
    branch: Branch,
    dev: &Device,
    data: &dyn Dataset,
    limit: usize,
) -> Result<EvalReport, EvalError> {
    let opts = eval_options_for(spec, branch);
    let summary = evaluate_model(net, spec, dev, data, limit, &opts, false)?;
    Ok(EvalReport {
        metrics: summary.depth,
        ause: Some(summary.uncertainty.abs_rel.ause),
        aurg: Some(summary.uncertainty.abs_rel.aurg),
        images: summary.images,
        median_scaling: opts.median_scaling,
    })
}
