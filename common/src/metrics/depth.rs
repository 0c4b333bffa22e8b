//! The seven Eigen depth metrics, as Monodepth2's `compute_errors` computes them, and their mean
//! over images.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::error::MetricsError;
use super::image_mean::{ImageMean, PerImageMetrics};

/// The names of the metrics in Monodepth2's printed order.
pub const DEPTH_METRIC_NAMES: [&str; 7] =
    ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

/// For each of [`DEPTH_METRIC_NAMES`], whether a lower value is better: it is for the four errors, not for
/// the three accuracies `a1`–`a3`.
pub const DEPTH_METRIC_LOWER_IS_BETTER: [bool; 7] = [true, true, true, true, false, false, false];

/// The seven depth metrics of one image, or their mean over images.
///
/// For paired ground truth `gt` and prediction `pred` (metres, both positive):
/// `thresh = max(gt/pred, pred/gt)`, `a_k = mean(thresh < 1.25^k)`,
/// `rmse = sqrt(mean((gt − pred)²))`, `rmse_log = sqrt(mean((ln gt − ln pred)²))`,
/// `abs_rel = mean(|gt − pred|/gt)` and `sq_rel = mean((gt − pred)²/gt)`. The ratio `thresh` is
/// computed in `f32` like numpy's; sums are in `f64` (numpy sums `float32` pairwise in `float32`,
/// which differs in the 7th significant digit at most).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
}

impl DepthMetrics {
    /// The values in Monodepth2's printed order (see [`DEPTH_METRIC_NAMES`]).
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.a1,
            self.a2,
            self.a3,
        ]
    }

    /// Each value with its name, in Monodepth2's printed order.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> {
        DEPTH_METRIC_NAMES.into_iter().zip(self.to_array())
    }

    /// Builds the metrics from values in Monodepth2's printed order.
    pub fn from_array(v: [f64; 7]) -> Self {
        Self {
            abs_rel: v[0],
            sq_rel: v[1],
            rmse: v[2],
            rmse_log: v[3],
            a1: v[4],
            a2: v[5],
            a3: v[6],
        }
    }

    /// The header line that matches [`Display`](fmt::Display)'s row: each name right-aligned in 8
    /// columns, separated by `" | "`, as Monodepth2 prints it (without its trailing separator).
    pub fn table_header() -> String {
        DEPTH_METRIC_NAMES
            .iter()
            .map(|n| format!("{n:>8}"))
            .collect::<Vec<_>>()
            .join(" | ")
    }
}

/// One table row: each value with 3 decimals right-aligned in 8 columns under
/// [`DepthMetrics::table_header`].
impl fmt::Display for DepthMetrics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let row = self
            .to_array()
            .iter()
            .map(|v| format!("{v:>8.3}"))
            .collect::<Vec<_>>()
            .join(" | ");
        f.write_str(&row)
    }
}

/// Monodepth2's `compute_errors(gt, pred)` over paired pixels. Both slices must have the same
/// non-zero length and hold finite positive depths (the protocol's mask and clamp guarantee it).
pub fn compute_errors(gt: &[f32], pred: &[f32]) -> Result<DepthMetrics, MetricsError> {
    if gt.len() != pred.len() {
        return Err(MetricsError::LengthMismatch {
            what: "compute_errors",
            left_name: "ground truth",
            left: gt.len(),
            right_name: "prediction",
            right: pred.len(),
        });
    }
    if gt.is_empty() {
        return Err(MetricsError::Empty {
            what: "compute_errors",
        });
    }
    let positive = "depths must be finite and > 0";
    for (what, values) in [
        ("compute_errors: ground truth", gt),
        ("compute_errors: prediction", pred),
    ] {
        if let Some((index, &v)) = values
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return Err(MetricsError::InvalidValue {
                what,
                index,
                value: f64::from(v),
                rule: positive,
            });
        }
    }

    // 1.25, 1.25² and 1.25³ are exact in f32. The ratio is taken in f32 as numpy takes it on
    // float32 arrays, so that a pixel lands on the same side of a threshold.
    let (t1, t2, t3) = (1.25f32, 1.5625f32, 1.953125f32);
    let mut sums = [0.0f64; 7];
    for (&g32, &p32) in gt.iter().zip(pred) {
        let thresh = (g32 / p32).max(p32 / g32);
        let (g, p) = (f64::from(g32), f64::from(p32));
        let diff = g - p;
        let log_diff = g.ln() - p.ln();
        sums[0] += diff.abs() / g;
        sums[1] += diff * diff / g;
        sums[2] += diff * diff;
        sums[3] += log_diff * log_diff;
        sums[4] += f64::from(u8::from(thresh < t1));
        sums[5] += f64::from(u8::from(thresh < t2));
        sums[6] += f64::from(u8::from(thresh < t3));
    }
    let n = gt.len() as f64;
    Ok(DepthMetrics {
        abs_rel: sums[0] / n,
        sq_rel: sums[1] / n,
        rmse: (sums[2] / n).sqrt(),
        rmse_log: (sums[3] / n).sqrt(),
        a1: sums[4] / n,
        a2: sums[5] / n,
        a3: sums[6] / n,
    })
}

/// The mean of per-image depth metrics over images (see [`ImageMean`]).
pub type DepthMetricsMean = ImageMean<DepthMetrics, 7>;

impl PerImageMetrics<7> for DepthMetrics {
    const MEAN_OF: &'static str = "mean of depth metrics over images";
    fn to_array(&self) -> [f64; 7] {
        DepthMetrics::to_array(self)
    }
    fn from_array(v: [f64; 7]) -> Self {
        DepthMetrics::from_array(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() < 1e-6, "{what}: got {a}, want {b}");
    }

    #[test]
    fn compute_errors_hand_example() {
        // Five pixels chosen so that each δ threshold splits them differently:
        //   (gt, pred)   thresh          gt − pred
        //   (1, 1)       1               0
        //   (5, 6)       6/5 = 1.2       −1
        //   (2, 3)       3/2 = 1.5       −1
        //   (9, 5)       9/5 = 1.8       4
        //   (2, 5)       5/2 = 2.5       −3
        // a1 (< 1.25): {1, 1.2} → 2/5; a2 (< 1.5625): + 1.5 → 3/5; a3 (< 1.953125): + 1.8 → 4/5.
        // abs_rel = (0 + 1/5 + 1/2 + 4/9 + 3/2)/5 = 2.6444…/5 = 0.5288889.
        // sq_rel  = (0 + 1/5 + 1/2 + 16/9 + 9/2)/5 = 6.9777…/5 = 1.3955556.
        // rmse    = sqrt((0 + 1 + 1 + 16 + 9)/5) = sqrt(5.4) = 2.3237900.
        // rmse_log: ln(gt/pred) = 0, ln(5/6) = −0.1823216, ln(2/3) = −0.4054651,
        //   ln(9/5) = 0.5877867, ln(2/5) = −0.9162907; squares sum to 1.3827250,
        //   /5 = 0.2765450, sqrt = 0.5258755.
        let gt = [1.0, 5.0, 2.0, 9.0, 2.0];
        let pred = [1.0, 6.0, 3.0, 5.0, 5.0];
        let m = compute_errors(&gt, &pred).unwrap();
        assert_close(m.abs_rel, 2.644_444_4 / 5.0, "abs_rel");
        assert_close(m.sq_rel, 6.977_777_8 / 5.0, "sq_rel");
        assert_close(m.rmse, 5.4f64.sqrt(), "rmse");
        assert_close(m.rmse_log, 0.525_875_5, "rmse_log");
        assert_close(m.a1, 0.4, "a1");
        assert_close(m.a2, 0.6, "a2");
        assert_close(m.a3, 0.8, "a3");
    }

    #[test]
    fn perfect_prediction_is_zero_error_and_full_accuracy() {
        let gt = [3.0, 7.5, 12.0];
        let m = compute_errors(&gt, &gt).unwrap();
        assert_eq!(m.to_array(), [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn mean_is_over_images_not_pixels() {
        // Image A: one pixel (gt 1, pred 2) → abs_rel 1. Image B: three pixels with abs_rel 0.
        // The mean over images is 0.5 (a mean over the four pixels would be 0.25).
        let a = compute_errors(&[1.0], &[2.0]).unwrap();
        let b = compute_errors(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]).unwrap();
        let mut acc = DepthMetricsMean::new();
        assert!(acc.mean().is_err());
        acc.push(&a);
        acc.push(&b);
        let m = acc.mean().unwrap();
        assert_eq!(acc.count(), 2);
        assert_close(m.abs_rel, 0.5, "abs_rel");
        assert_close(m.a1, 0.5, "a1");
    }

    #[test]
    fn display_row_lines_up_with_header_and_serde_round_trips() {
        let m = DepthMetrics::from_array([0.1154, 0.903, 4.863, 0.193, 0.877, 0.959, 0.981]);
        let row = m.to_string();
        assert_eq!(
            row,
            "   0.115 |    0.903 |    4.863 |    0.193 |    0.877 |    0.959 |    0.981"
        );
        assert_eq!(row.len(), DepthMetrics::table_header().len());
        assert!(DepthMetrics::table_header().starts_with(" abs_rel |   sq_rel"));
        let json = serde_json::to_string(&m).unwrap();
        let back: DepthMetrics = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn the_names_are_the_fields_in_order_and_name_their_values() {
        let m = DepthMetrics::from_array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]);
        let json = serde_json::to_value(m).unwrap();
        for (name, v) in m.named() {
            assert_eq!(json[name].as_f64(), Some(v), "{name}");
        }
        assert_eq!(m.named().count(), json.as_object().unwrap().len());
        let lower: Vec<&str> = DEPTH_METRIC_NAMES
            .into_iter()
            .zip(DEPTH_METRIC_LOWER_IS_BETTER)
            .filter_map(|(n, lower)| lower.then_some(n))
            .collect();
        assert_eq!(lower, ["abs_rel", "sq_rel", "rmse", "rmse_log"]);
    }

    #[test]
    fn rejects_mismatched_empty_and_non_positive_inputs() {
        assert!(matches!(
            compute_errors(&[1.0, 2.0], &[1.0]),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert!(matches!(
            compute_errors(&[], &[]),
            Err(MetricsError::Empty { .. })
        ));
        let err = compute_errors(&[1.0, 2.0], &[1.0, 0.0]).unwrap_err();
        assert!(err.to_string().contains("prediction") && err.to_string().contains("index 1"));
    }
}
