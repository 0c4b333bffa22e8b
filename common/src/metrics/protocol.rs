//! Monodepth2's evaluation protocol (`evaluate_depth.py`), per image and over a set of images.
//!
//! Per image, in this order:
//! 1. resize the predicted disparity to the ground truth's size with OpenCV's `INTER_LINEAR`
//!    ([`resize_inter_linear`]) and take `depth = 1/disp`;
//! 2. mask: for the `eigen` split `min_depth < gt < max_depth` inside the Garg crop
//!    ([`garg_crop`]); for `cityscapes` `min_depth < gt < max_depth` without a crop (the loader has cut the
//!    car hood off already); for any other split just `gt > 0` (no crop, no cap on the ground truth);
//! 3. multiply the prediction by the fixed scale (5.4 for stereo models);
//! 4. with median scaling, multiply by `median(gt)/median(pred)` over the masked pixels;
//! 5. clamp the prediction to `[min_depth, max_depth]`;
//! 6. [`compute_errors`]; the set's metrics are the mean over images.
//!
//! Masked values, comparisons, scaling, the ratio and the clamp are in `f32`, as numpy computes them
//! on Monodepth2's `float32` arrays; metric sums are in `f64`. Non-finite ground-truth values are never valid pixels (NaN fails numpy's
//! comparisons too; an infinite one would only turn the metrics into infinities).

use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::depth::{compute_errors, DepthMetrics, DepthMetricsMean};
use super::error::MetricsError;
use super::map_view::MapView;
use super::quantile::median;
use super::resize::resize_inter_linear;

/// Monodepth2's `MIN_DEPTH`.
pub const MIN_DEPTH: f64 = 1e-3;
/// Monodepth2's `MAX_DEPTH`.
pub const MAX_DEPTH: f64 = 80.0;
/// Monodepth2's `STEREO_SCALE_FACTOR`: the KITTI rig's 0.54 m baseline over the 0.1 it trains with.
pub const STEREO_SCALE_FACTOR: f64 = 5.4;

/// Which of Monodepth2's masks applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalSplit {
    /// Eigen's split with velodyne ground truth: `min_depth < gt < max_depth` inside the Garg crop.
    Eigen,
    /// The eigen_benchmark split with the improved (annotated) ground truth: `gt > 0`, no crop.
    EigenBenchmark,
    /// Any other split: `gt > 0`, no crop.
    Other,
    /// Cityscapes with depth from its disparity maps: `min_depth < gt < max_depth`, no crop (the bottom 25 %
    /// was cropped with the image), which drops the far points of tiny disparities.
    Cityscapes,
}

impl FromStr for EvalSplit {
    type Err = MetricsError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "eigen" => Ok(EvalSplit::Eigen),
            "eigen_benchmark" => Ok(EvalSplit::EigenBenchmark),
            "other" => Ok(EvalSplit::Other),
            "cityscapes" => Ok(EvalSplit::Cityscapes),
            _ => Err(MetricsError::UnknownSplit { name: s.to_owned() }),
        }
    }
}

/// The settings of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalOptions {
    /// Which mask applies.
    pub split: EvalSplit,
    /// Per-image median scaling (Monodepth2's default for mono models).
    pub median_scaling: bool,
    /// Fixed factor the predicted depth is multiplied by before median scaling
    /// (Monodepth2's `pred_depth_scale_factor`: 1, or 5.4 with `--eval_stereo`).
    pub scale: f64,
    /// Lower bound of the valid ground truth (eigen) and of the clamped prediction.
    pub min_depth: f64,
    /// Upper bound of the valid ground truth (eigen) and of the clamped prediction.
    pub max_depth: f64,
}

impl EvalOptions {
    /// Monodepth2's defaults for a mono model: median scaling, scale 1, depths 1e-3..80.
    pub fn mono(split: EvalSplit) -> Self {
        Self {
            split,
            median_scaling: true,
            scale: 1.0,
            min_depth: MIN_DEPTH,
            max_depth: MAX_DEPTH,
        }
    }

    /// Monodepth2's `--eval_stereo`: ×5.4 and no median scaling.
    pub fn stereo(split: EvalSplit) -> Self {
        Self {
            median_scaling: false,
            scale: STEREO_SCALE_FACTOR,
            ..Self::mono(split)
        }
    }

    /// A model that predicts metric depth: no scaling at all.
    pub fn metric(split: EvalSplit) -> Self {
        Self {
            median_scaling: false,
            ..Self::mono(split)
        }
    }

    /// Checks that the scale is positive and `0 < min_depth < max_depth`.
    pub fn validate(&self) -> Result<(), MetricsError> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(MetricsError::Option {
                name: "scale",
                value: self.scale,
                rule: "must be finite and > 0",
            });
        }
        if !(self.min_depth.is_finite() && self.min_depth > 0.0) {
            return Err(MetricsError::Option {
                name: "min_depth",
                value: self.min_depth,
                rule: "must be finite and > 0",
            });
        }
        if !(self.max_depth.is_finite() && self.max_depth > self.min_depth) {
            return Err(MetricsError::Option {
                name: "max_depth",
                value: self.max_depth,
                rule: "must be finite and larger than min_depth",
            });
        }
        Ok(())
    }
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self::mono(EvalSplit::Eigen)
    }
}

/// A half-open rectangle of rows and columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropRect {
    pub row_start: usize,
    pub row_end: usize,
    pub col_start: usize,
    pub col_end: usize,
}

impl CropRect {
    /// Whether pixel (row `y`, column `x`) lies inside.
    pub fn contains(&self, y: usize, x: usize) -> bool {
        (self.row_start..self.row_end).contains(&y) && (self.col_start..self.col_end).contains(&x)
    }
}

/// The Garg crop of a `width × height` ground truth, exactly as Monodepth2 computes it:
/// `int(0.40810811·H) ≤ row < int(0.99189189·H)` and `int(0.03594771·W) ≤ col < int(0.96405229·W)`
/// (products in `f64`, truncated). At 1242×375 that is rows 153..371 and columns 44..1197.
pub fn garg_crop(width: usize, height: usize) -> CropRect {
    let (w, h) = (width as f64, height as f64);
    CropRect {
        row_start: (0.408_108_11 * h) as usize,
        row_end: (0.991_891_89 * h) as usize,
        col_start: (0.035_947_71 * w) as usize,
        col_end: (0.964_052_29 * w) as usize,
    }
}

/// One image after steps 1–5: the masked ground truth and the final (scaled, clamped) prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedImage {
    /// Ground-truth depth at the valid pixels.
    pub gt: Vec<f32>,
    /// Predicted depth at the same pixels, scaled and clamped.
    pub pred: Vec<f32>,
    /// Row-major indices of the valid pixels in the ground-truth-sized map, so that other maps
    /// resized to that size (an uncertainty map) can be gathered at the same pixels.
    pub indices: Vec<usize>,
    /// The median-scaling ratio `median(gt)/median(pred)`, when median scaling is on.
    pub ratio: Option<f64>,
}

/// The result of the protocol on one image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImageEval {
    pub metrics: DepthMetrics,
    /// The median-scaling ratio, when median scaling is on.
    pub ratio: Option<f64>,
    /// Number of ground-truth pixels that passed the mask.
    pub valid_pixels: usize,
}

fn mask_rule(split: EvalSplit) -> &'static str {
    match split {
        EvalSplit::Eigen => "min_depth < gt < max_depth inside the Garg crop",
        EvalSplit::EigenBenchmark | EvalSplit::Other => "gt > 0",
        EvalSplit::Cityscapes => "min_depth < gt < max_depth",
    }
}

/// Steps 1–5 of the protocol for one image: `gt` is the ground-truth depth in metres (0 = no
/// measurement), `pred_disp` the predicted disparity at any size (Monodepth2's `disp_to_depth`
/// output, finite and positive).
pub fn prepare_image(
    gt: MapView<'_>,
    pred_disp: MapView<'_>,
    opts: &EvalOptions,
) -> Result<PreparedImage, MetricsError> {
    opts.validate()?;
    if let Some((index, &v)) = pred_disp
        .data()
        .iter()
        .enumerate()
        .find(|(_, v)| !(v.is_finite() && **v > 0.0))
    {
        return Err(MetricsError::InvalidValue {
            what: "predicted disparity",
            index,
            value: f64::from(v),
            rule: "disparities must be finite and > 0, as disp_to_depth gives",
        });
    }
    let (w, h) = (gt.width(), gt.height());
    let disp = resize_inter_linear(pred_disp, w, h)?;

    let crop = garg_crop(w, h);
    // numpy compares a float32 array with a Python float in float32.
    let (min_d, max_d) = (opts.min_depth as f32, opts.max_depth as f32);
    let valid = |y: usize, x: usize, g: f32| -> bool {
        if !g.is_finite() {
            return false;
        }
        match opts.split {
            EvalSplit::Eigen => g > min_d && g < max_d && crop.contains(y, x),
            EvalSplit::EigenBenchmark | EvalSplit::Other => g > 0.0,
            EvalSplit::Cityscapes => g > min_d && g < max_d,
        }
    };

    let mut gt_valid = Vec::new();
    let mut pred = Vec::new();
    let mut indices = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let g = gt.at(y, x);
            if valid(y, x, g) {
                let i = y * w + x;
                gt_valid.push(g);
                pred.push(1.0 / disp[i]);
                indices.push(i);
            }
        }
    }
    if gt_valid.is_empty() {
        return Err(MetricsError::NoValidPixels {
            rule: mask_rule(opts.split),
        });
    }

    if opts.scale != 1.0 {
        let s = opts.scale as f32;
        pred.iter_mut().for_each(|p| *p *= s);
    }
    let ratio = if opts.median_scaling {
        // numpy's float32 medians and their float32 quotient. (The f64 median of f32 values,
        // rounded to f32, is numpy's f32 median: for an even count, halving is exact.)
        let median_f32 = |v: &[f32]| -> Result<f32, MetricsError> {
            let v: Vec<f64> = v.iter().map(|&x| f64::from(x)).collect();
            Ok(median(&v)? as f32)
        };
        let r = median_f32(&gt_valid)? / median_f32(&pred)?;
        pred.iter_mut().for_each(|p| *p *= r);
        Some(f64::from(r))
    } else {
        None
    };
    pred.iter_mut().for_each(|p| *p = p.clamp(min_d, max_d));

    Ok(PreparedImage {
        gt: gt_valid,
        pred,
        indices,
        ratio,
    })
}

/// The whole protocol on one image: [`prepare_image`], then [`compute_errors`].
pub fn evaluate_image(
    gt: MapView<'_>,
    pred_disp: MapView<'_>,
    opts: &EvalOptions,
) -> Result<ImageEval, MetricsError> {
    let prepared = prepare_image(gt, pred_disp, opts)?;
    Ok(ImageEval {
        metrics: compute_errors(&prepared.gt, &prepared.pred)?,
        ratio: prepared.ratio,
        valid_pixels: prepared.gt.len(),
    })
}

/// The spread of the median-scaling ratios, as Monodepth2 prints it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RatioStats {
    /// `med = median(ratios)`.
    pub median: f64,
    /// `std(ratios/med)` (population standard deviation, numpy's default).
    pub std: f64,
}

/// The protocol over a set of images.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchEval {
    /// Mean of the per-image metrics over images.
    pub mean: DepthMetrics,
    /// The per-image results, in input order.
    pub per_image: Vec<ImageEval>,
    /// The ratios' median and spread, when median scaling is on.
    pub ratios: Option<RatioStats>,
}

/// `med(ratios)` and `std(ratios/med)`.
pub fn ratio_stats(ratios: &[f64]) -> Result<RatioStats, MetricsError> {
    let med = median(ratios)?;
    let n = ratios.len() as f64;
    let normalised: Vec<f64> = ratios.iter().map(|r| r / med).collect();
    let mean = normalised.iter().sum::<f64>() / n;
    let var = normalised.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Ok(RatioStats {
        median: med,
        std: var.sqrt(),
    })
}

/// Runs [`evaluate_image`] on each `(ground truth, predicted disparity)` pair and averages the
/// metrics over images. An error names the index of the image it came from.
pub fn evaluate_batch<'a, I>(pairs: I, opts: &EvalOptions) -> Result<BatchEval, MetricsError>
where
    I: IntoIterator<Item = (MapView<'a>, MapView<'a>)>,
{
    let mut acc = DepthMetricsMean::new();
    let mut per_image = Vec::new();
    for (index, (gt, pred)) in pairs.into_iter().enumerate() {
        let e = evaluate_image(gt, pred, opts).map_err(|e| e.in_image(index))?;
        acc.push(&e.metrics);
        per_image.push(e);
    }
    let mean = acc.mean()?;
    let ratios = if opts.median_scaling {
        let r: Vec<f64> = per_image.iter().filter_map(|e| e.ratio).collect();
        Some(ratio_stats(&r)?)
    } else {
        None
    };
    tracing::debug!(
        images = per_image.len(),
        abs_rel = mean.abs_rel,
        a1 = mean.a1,
        "evaluated depth with Monodepth2's protocol"
    );
    Ok(BatchEval {
        mean,
        per_image,
        ratios,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(data: &'a [f32], w: usize, h: usize) -> MapView<'a> {
        MapView::new("test map", data, w, h).unwrap()
    }

    fn assert_close(got: f64, want: f64, what: &str) {
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "{what}: got {got}, want {want}"
        );
    }

    fn assert_metrics(got: &DepthMetrics, want: [f64; 7]) {
        for ((g, w), name) in got
            .to_array()
            .iter()
            .zip(want)
            .zip(super::super::depth::DEPTH_METRIC_NAMES)
        {
            assert_close(*g, w, name);
        }
    }

    #[test]
    fn garg_crop_matches_int_truncation() {
        // 0.40810811·375 = 153.04, 0.99189189·375 = 371.96, 0.03594771·1242 = 44.65,
        // 0.96405229·1242 = 1197.35.
        assert_eq!(
            garg_crop(1242, 375),
            CropRect {
                row_start: 153,
                row_end: 371,
                col_start: 44,
                col_end: 1197
            }
        );
        // 370×1224 (2011_09_28 and others): 151.0000007, 366.9999993, 43.99999704, 1180.00000296
        // truncate to 151, 366, 43, 1180 (rounding would give 367 and 44).
        assert_eq!(
            garg_crop(1224, 370),
            CropRect {
                row_start: 151,
                row_end: 366,
                col_start: 43,
                col_end: 1180
            }
        );
        // 30×10: 4.08, 9.92, 1.08, 28.92.
        assert_eq!(
            garg_crop(30, 10),
            CropRect {
                row_start: 4,
                row_end: 9,
                col_start: 1,
                col_end: 28
            }
        );
    }

    #[test]
    fn eigen_mask_uses_crop_and_depth_range() {
        // GT 30×10. The Garg crop is rows 4..9, columns 1..28: 5·27 = 135 pixels. Outside it the
        // GT is 1 m (it would dominate the errors if it leaked in); inside it 8 m, except:
        //   (5, 3) = 0 (no measurement), (6, 10) = 80 (not < 80), (7, 20) = 95, (8, 27) = 0.0005
        //   (not > 1e-3): 4 pixels out, and (4, 1) = 79.5, the crop's first pixel, in.
        // The prediction is disparity 0.125 everywhere (8 m), no scaling.
        let (w, h) = (30, 10);
        let mut gt = vec![1.0f32; w * h];
        for y in 4..9 {
            for x in 1..28 {
                gt[y * w + x] = 8.0;
            }
        }
        gt[5 * w + 3] = 0.0;
        gt[6 * w + 10] = 80.0;
        gt[7 * w + 20] = 95.0;
        gt[8 * w + 27] = 0.0005;
        gt[4 * w + 1] = 79.5;
        let disp = vec![0.125f32; w * h];
        let opts = EvalOptions::metric(EvalSplit::Eigen);
        let prepared = prepare_image(view(&gt, w, h), view(&disp, w, h), &opts).unwrap();
        assert_eq!(prepared.gt.len(), 131);
        assert_eq!(prepared.indices[0], 4 * w + 1);
        assert!(prepared
            .indices
            .iter()
            .all(|&i| (4..9).contains(&(i / w)) && (1..28).contains(&(i % w))));
        assert_eq!(prepared.ratio, None);

        // 130 pixels are exact; one has gt 79.5 and pred 8: error 71.5, ratio 79.5/8 = 9.9375.
        let n = 131.0;
        let e = 79.5f64 - 8.0;
        let want = [
            e / 79.5 / n,
            e * e / 79.5 / n,
            (e * e / n).sqrt(),
            ((79.5f64 / 8.0).ln().powi(2) / n).sqrt(),
            130.0 / n,
            130.0 / n,
            130.0 / n,
        ];
        let r = evaluate_image(view(&gt, w, h), view(&disp, w, h), &opts).unwrap();
        assert_eq!(r.valid_pixels, 131);
        assert_metrics(&r.metrics, want);
    }

    #[test]
    fn other_split_median_scaling_uses_numpy_even_median() {
        // GT 3×2 = [1, 0, 2, 90, 4, −1]: `gt > 0` keeps indices 0, 2, 3, 4 (90 m stays: no cap on
        // the GT outside eigen). Predicted depths there: 4, 4, 60, 12 (disparities 1/depth).
        // median(gt) = (2 + 4)/2 = 3, median(pred) = (4 + 12)/2 = 8 (numpy's mean of the two middle
        // values; the lower/upper middles would give 0.5 or 1/3), ratio = 3/8 = 0.375.
        // Scaled prediction: 1.5, 1.5, 22.5, 4.5 against gt 1, 2, 90, 4.
        let gt = [1.0, 0.0, 2.0, 90.0, 4.0, -1.0];
        let disp = [0.25, 0.2, 0.25, 1.0 / 60.0, 1.0 / 12.0, 0.5];
        let g = [1.0f64, 2.0, 90.0, 4.0];
        let p = [1.5f64, 1.5, 22.5, 4.5];
        let n = 4.0f64;
        let abs_rel = (0.5 / 1.0 + 0.5 / 2.0 + 67.5 / 90.0 + 0.5 / 4.0) / n;
        let sq_rel = (0.25 / 1.0 + 0.25 / 2.0 + 67.5 * 67.5 / 90.0 + 0.25 / 4.0) / n;
        let rmse = ((0.25 + 0.25 + 67.5 * 67.5 + 0.25) / n).sqrt();
        let rmse_log = (g
            .iter()
            .zip(&p)
            .map(|(g, p)| (g / p).ln().powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        // Ratios max(g/p, p/g): 1.5, 1.333, 4, 1.125 → a1 = 1/4, a2 = a3 = 3/4.
        let want = [abs_rel, sq_rel, rmse, rmse_log, 0.25, 0.75, 0.75];
        for split in [EvalSplit::Other, EvalSplit::EigenBenchmark] {
            let r = evaluate_image(
                view(&gt, 3, 2),
                view(&disp, 3, 2),
                &EvalOptions::mono(split),
            )
            .unwrap();
            assert_eq!(r.valid_pixels, 4);
            assert_close(r.ratio.unwrap(), 0.375, "ratio");
            assert_metrics(&r.metrics, want);
        }
    }

    #[test]
    fn cityscapes_caps_the_ground_truth_without_a_crop() {
        // GT 2×2 = [5e-4, 5, 90, 20]: 1e-3 < gt < 80 keeps indices 1 and 3 (everywhere in the image: no
        // Garg crop). Predicted depths there 4 and 20 (disparities 0.25, 0.05); metric, no scaling.
        // abs_rel = (1/5 + 0)/2, sq_rel = (1/5 + 0)/2, rmse = sqrt(1/2), rmse_log = sqrt(ln(5/4)²/2);
        // ratios 1.25 (not < 1.25) and 1: a1 = 1/2, a2 = a3 = 1.
        let gt = [5e-4, 5.0, 90.0, 20.0];
        let disp = [1.0, 0.25, 0.1, 0.05];
        let want = [
            0.1,
            0.1,
            0.5f64.sqrt(),
            ((1.25f64).ln().powi(2) / 2.0).sqrt(),
            0.5,
            1.0,
            1.0,
        ];
        let r = evaluate_image(
            view(&gt, 2, 2),
            view(&disp, 2, 2),
            &EvalOptions::metric(EvalSplit::Cityscapes),
        )
        .unwrap();
        assert_eq!(r.valid_pixels, 2);
        assert_metrics(&r.metrics, want);
        assert_eq!(
            "cityscapes".parse::<EvalSplit>().unwrap(),
            EvalSplit::Cityscapes
        );
    }

    #[test]
    fn stereo_scale_then_clamp() {
        // GT [5, 50, 79, 2]; predicted depths 1, 10, 20, 1e-4 (disparities 1, 0.1, 0.05, 1e4);
        // ×5.4 → 5.4, 54, 108, 5.4e-4; clamped to [1e-3, 80] → 5.4, 54, 80, 1e-3; no median scaling.
        let gt = [5.0, 50.0, 79.0, 2.0];
        let disp = [1.0, 0.1, 0.05, 1e4];
        let g = [5.0f64, 50.0, 79.0, 2.0];
        let p = [5.4f64, 54.0, 80.0, 1e-3];
        let n = 4.0f64;
        let abs_rel = (0.4 / 5.0 + 4.0 / 50.0 + 1.0 / 79.0 + 1.999 / 2.0) / n;
        let sq_rel = (0.16 / 5.0 + 16.0 / 50.0 + 1.0 / 79.0 + 1.999 * 1.999 / 2.0) / n;
        let rmse = ((0.16 + 16.0 + 1.0 + 1.999 * 1.999) / n).sqrt();
        let rmse_log = (g
            .iter()
            .zip(&p)
            .map(|(g, p)| (g / p).ln().powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        // Ratios: 1.08, 1.08, 1.0127, 2000 → a1 = a2 = a3 = 3/4.
        let want = [abs_rel, sq_rel, rmse, rmse_log, 0.75, 0.75, 0.75];
        let opts = EvalOptions::stereo(EvalSplit::Other);
        assert_eq!(opts.scale, 5.4);
        assert!(!opts.median_scaling);
        let prepared = prepare_image(view(&gt, 4, 1), view(&disp, 4, 1), &opts).unwrap();
        for (got, want) in prepared.pred.iter().zip(p) {
            assert_close(f64::from(*got), want, "scaled and clamped depth");
        }
        let r = evaluate_image(view(&gt, 4, 1), view(&disp, 4, 1), &opts).unwrap();
        assert_eq!(r.ratio, None);
        assert_metrics(&r.metrics, want);
    }

    #[test]
    fn disparity_is_resized_to_gt_size_before_inversion() {
        // Disparity 2×2 [[1, 2], [3, 4]] resized to 5×3 as OpenCV does (see resize.rs):
        //   [1, 1.1, 1.5, 1.9, 2], [2, 2.1, 2.5, 2.9, 3], [3, 3.1, 3.5, 3.9, 4];
        // depth = 1/disp. GT is 1 m everywhere but one 0 (index 7, excluded); no scaling.
        #[rustfmt::skip]
        let resized = [
            1.0f32, 1.1, 1.5, 1.9, 2.0,
            2.0, 2.1, 2.5, 2.9, 3.0,
            3.0, 3.1, 3.5, 3.9, 4.0,
        ];
        let mut gt = vec![1.0f32; 15];
        gt[7] = 0.0;
        let disp = [1.0, 2.0, 3.0, 4.0];
        let r = evaluate_image(
            view(&gt, 5, 3),
            view(&disp, 2, 2),
            &EvalOptions::metric(EvalSplit::Other),
        )
        .unwrap();
        let (g, p): (Vec<f32>, Vec<f32>) = resized
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != 7)
            .map(|(_, d)| (1.0f32, 1.0 / d))
            .unzip();
        let want = compute_errors(&g, &p).unwrap();
        assert_eq!(r.valid_pixels, 14);
        assert_metrics(&r.metrics, want.to_array());
        // abs_rel by hand: mean of 1 − 1/d over the 14 pixels.
        let abs_rel = p.iter().map(|&x| 1.0 - f64::from(x)).sum::<f64>() / 14.0;
        assert_close(r.metrics.abs_rel, abs_rel, "abs_rel");
    }

    #[test]
    fn batch_means_over_images_and_reports_ratio_spread() {
        // Image A (2×1): gt [2, 4], pred depth [1, 1]: ratio 3/1 = 3, scaled [3, 3],
        //   abs_rel (1/2 + 1/4)/2 = 0.375.
        // Image B (3×1): gt [6, 6, 6], pred depth [6, 6, 6]: ratio 1, abs_rel 0.
        // Mean over images 0.1875 (over the 5 pixels it would be 0.15).
        // med(ratios) = (3 + 1)/2 = 2; ratios/med = [1.5, 0.5], population std 0.5.
        let (ga, da) = ([2.0f32, 4.0], [1.0f32, 1.0]);
        let (gb, db) = ([6.0f32; 3], [1.0f32 / 6.0; 3]);
        let pairs = [
            (view(&ga, 2, 1), view(&da, 2, 1)),
            (view(&gb, 3, 1), view(&db, 3, 1)),
        ];
        let b = evaluate_batch(pairs, &EvalOptions::mono(EvalSplit::Other)).unwrap();
        assert_eq!(b.per_image.len(), 2);
        assert_close(b.mean.abs_rel, 0.1875, "mean abs_rel");
        assert_close(b.per_image[0].ratio.unwrap(), 3.0, "ratio A");
        let stats = b.ratios.unwrap();
        assert_close(stats.median, 2.0, "med");
        assert_close(stats.std, 0.5, "std");

        let none = evaluate_batch(
            [(view(&ga, 2, 1), view(&da, 2, 1))],
            &EvalOptions::metric(EvalSplit::Other),
        )
        .unwrap();
        assert_eq!(none.ratios, None);
    }

    #[test]
    fn batch_error_names_the_image() {
        let ga = [2.0f32, 4.0];
        let empty_gt = [0.0f32, 0.0];
        let d = [1.0f32, 1.0];
        let pairs = [
            (view(&ga, 2, 1), view(&d, 2, 1)),
            (view(&empty_gt, 2, 1), view(&d, 2, 1)),
        ];
        let err = evaluate_batch(pairs, &EvalOptions::mono(EvalSplit::Other)).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.starts_with("image 1:") && msg.contains("gt > 0"),
            "{msg}"
        );
        // A crop that leaves nothing (2×1 under eigen) says which rule emptied it.
        let err =
            evaluate_image(view(&ga, 2, 1), view(&d, 2, 1), &EvalOptions::default()).unwrap_err();
        assert!(err.to_string().contains("Garg crop"), "{err}");
        assert!(evaluate_batch(std::iter::empty(), &EvalOptions::default()).is_err());
    }

    #[test]
    fn rejects_bad_disparity_and_options() {
        let gt = [1.0f32, 2.0];
        let err = evaluate_image(
            view(&gt, 2, 1),
            view(&[0.5, 0.0], 2, 1),
            &EvalOptions::default(),
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("predicted disparity") && err.to_string().contains("index 1")
        );
        let err = evaluate_image(
            view(&gt, 2, 1),
            view(&[0.5, f32::NAN], 2, 1),
            &EvalOptions::default(),
        )
        .unwrap_err();
        assert!(matches!(err, MetricsError::InvalidValue { index: 1, .. }));
        let bad = EvalOptions {
            min_depth: 90.0,
            ..EvalOptions::default()
        };
        let err = evaluate_image(view(&gt, 2, 1), view(&[0.5, 0.5], 2, 1), &bad).unwrap_err();
        assert!(err.to_string().contains("max_depth"), "{err}");
        let bad = EvalOptions {
            scale: 0.0,
            ..EvalOptions::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn split_names_parse_and_serialise_like_monodepth2() {
        assert_eq!("eigen".parse::<EvalSplit>().unwrap(), EvalSplit::Eigen);
        assert_eq!(
            "eigen_benchmark".parse::<EvalSplit>().unwrap(),
            EvalSplit::EigenBenchmark
        );
        assert_eq!("other".parse::<EvalSplit>().unwrap(), EvalSplit::Other);
        let err = "kitti".parse::<EvalSplit>().unwrap_err();
        assert!(err.to_string().contains("kitti"));
        assert_eq!(
            serde_json::to_string(&EvalSplit::EigenBenchmark).unwrap(),
            "\"eigen_benchmark\""
        );
    }
}
