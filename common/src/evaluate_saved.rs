//! Monodepth2's `evaluate_depth.py --ext_disp_to_eval PRED.npy` on saved files (`worker eval --pred`).

use std::path::{Path, PathBuf};

use crate::data::DepthMap;
use crate::metrics::{evaluate_batch, BatchEval, EvalOptions, MapView, MetricsError};
use crate::npy::{read_npy, read_npz_member, NpyError, NpyValue};

/// The npz member that holds the ground truth.
pub const GT_MEMBER: &str = "data";

/// What can go wrong evaluating saved predictions.
#[derive(Debug, thiserror::Error)]
pub enum SavedEvalError {
    #[error(transparent)]
    Npy(#[from] NpyError),
    #[error("{path}: {reason}")]
    Layout { path: PathBuf, reason: String },
    #[error(
        "{pred_path} holds {pred} predictions but {gt_path} holds {gt} ground-truth maps; \
         they must be the same images in the same order (check --eval-split and the split's gt_depths.npz)"
    )]
    Count {
        pred_path: PathBuf,
        pred: usize,
        gt_path: PathBuf,
        gt: usize,
    },
    #[error(transparent)]
    Metrics(#[from] MetricsError),
}

/// Predicted disparities, `n` maps of `height × width`, row-major one after the other.
#[derive(Debug, Clone, PartialEq)]
pub struct SavedDisparities {
    pub n: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl SavedDisparities {
    /// Map `i` as a view.
    pub fn map(&self, i: usize) -> Result<MapView<'_>, MetricsError> {
        let len = self.height * self.width;
        MapView::new(
            "predicted disparity",
            &self.data[i * len..(i + 1) * len],
            self.width,
            self.height,
        )
    }
}

fn layout_err(path: &Path, reason: impl Into<String>) -> SavedEvalError {
    SavedEvalError::Layout {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Reads a float32 N×H×W (or N×1×H×W) `.npy` of disparities.
pub fn load_disparities(path: &Path) -> Result<SavedDisparities, SavedEvalError> {
    let a = read_npy(path)?;
    let shape = a.shape.clone();
    let (n, height, width) = match shape.as_slice() {
        [n, h, w] | [n, 1, h, w] => (*n, *h, *w),
        other => {
            return Err(layout_err(
                path,
                format!(
                    "predictions must be an N x H x W array of disparities, found shape {other:?}"
                ),
            ))
        }
    };
    let Some(data) = a.as_f32() else {
        return Err(layout_err(
            path,
            "predictions must be float32 disparities, found uint8",
        ));
    };
    if n == 0 || height == 0 || width == 0 {
        return Err(layout_err(
            path,
            format!("predictions have shape {shape:?}: nothing to evaluate"),
        ));
    }
    Ok(SavedDisparities {
        n,
        height,
        width,
        data: data.to_vec(),
    })
}

/// Reads the ground-truth maps of a Monodepth2 `gt_depths.npz`, either layout.
pub fn load_gt_depths(path: &Path) -> Result<Vec<DepthMap>, SavedEvalError> {
    let maps = match read_npz_member(path, GT_MEMBER)? {
        NpyValue::Array(a) => {
            let Some(data) = a.as_f32() else {
                return Err(layout_err(
                    path,
                    "ground truth must be float32 depths in metres, found uint8",
                ));
            };
            let (n, h, w) = match a.shape.as_slice() {
                [n, h, w] => (*n, *h, *w),
                other => {
                    return Err(layout_err(
                        path,
                        format!("ground truth must be an N x H x W array, found shape {other:?}"),
                    ))
                }
            };
            (0..n)
                .map(|i| DepthMap {
                    h,
                    w,
                    data: data[i * h * w..(i + 1) * h * w].to_vec(),
                })
                .collect::<Vec<_>>()
        }
        NpyValue::Objects(o) => o
            .items
            .into_iter()
            .enumerate()
            .map(|(i, item)| {
                let [h, w] = item.shape[..] else {
                    return Err(layout_err(
                        path,
                        format!(
                            "ground-truth map {i} has shape {:?}; every map must be H x W",
                            item.shape
                        ),
                    ));
                };
                match item.data {
                    crate::npy::NpyData::F32(data) => Ok(DepthMap { h, w, data }),
                    crate::npy::NpyData::U8(_) => Err(layout_err(
                        path,
                        format!("ground-truth map {i} is not float32"),
                    )),
                }
            })
            .collect::<Result<Vec<_>, _>>()?,
    };
    if maps.is_empty() {
        return Err(layout_err(path, "the ground truth holds no maps"));
    }
    Ok(maps)
}

/// Evaluates saved disparities against ground-truth maps with Monodepth2's protocol. `pred_path` and
/// `gt_path` only name the sources in errors.
///
/// `PRED.npy` holds the predicted disparities the way evaluate_depth.py saves them: a float32 N×H×W array of
/// `disp_to_depth(disp, 0.1, 100)[0]` (Monodepth2's scaled disparity; N×1×H×W is accepted too).
/// `gt_depths.npz` is `export_gt_depth.py`'s output: member `data`, either one float32 N×H×W array (all maps of
/// one size) or the object array numpy writes when the maps differ in size (KITTI's per-date sizes), N float32
/// H_i×W_i maps. Image i of the predictions is evaluated against map i with
/// [`evaluate_batch`](crate::metrics::evaluate_batch): Monodepth2's protocol exactly (see
/// [`crate::metrics::protocol`]).
pub fn evaluate_saved(
    pred: &SavedDisparities,
    gt: &[DepthMap],
    opts: &EvalOptions,
    pred_path: &Path,
    gt_path: &Path,
) -> Result<BatchEval, SavedEvalError> {
    if pred.n != gt.len() {
        return Err(SavedEvalError::Count {
            pred_path: pred_path.to_path_buf(),
            pred: pred.n,
            gt_path: gt_path.to_path_buf(),
            gt: gt.len(),
        });
    }
    let pairs = gt
        .iter()
        .enumerate()
        .map(|(i, g)| {
            Ok((
                MapView::new("ground truth", &g.data, g.w, g.h)?,
                pred.map(i)?,
            ))
        })
        .collect::<Result<Vec<_>, MetricsError>>()?;
    Ok(evaluate_batch(pairs, opts)?)
}

/// [`load_disparities`], [`load_gt_depths`] and [`evaluate_saved`] in one call.
pub fn evaluate_saved_files(
    pred_path: &Path,
    gt_path: &Path,
    opts: &EvalOptions,
) -> Result<BatchEval, SavedEvalError> {
    let pred = load_disparities(pred_path)?;
    let gt = load_gt_depths(gt_path)?;
    evaluate_saved(&pred, &gt, opts, pred_path, gt_path)
}
