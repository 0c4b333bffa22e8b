//! AUSE and AURG of an uncertainty map (Poggi et al., CVPR 2020, `compute_aucs`), per image.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::error::MetricsError;
use super::image_mean::{ImageMean, PerImageMetrics};
use super::quantile::percentile_of_sorted;

/// Number of sparsification steps (2 % each).
pub const SPARSIFICATION_STEPS: usize = 50;

/// The δ₁ threshold that separates inliers from outliers.
const A1_THRESHOLD: f64 = 1.25;

/// A sparsification curve and its oracle, `SPARSIFICATION_STEPS + 1` values each, the last one 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePair {
    /// Removing pixels in order of decreasing predicted uncertainty.
    pub uncertainty: Vec<f64>,
    /// Removing pixels in order of decreasing true error.
    pub oracle: Vec<f64>,
}

/// The sparsification curves of one image for the three metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SparsificationCurves {
    /// The removed fraction at each point: `linspace(0, 1, 51)`.
    pub x: Vec<f64>,
    pub abs_rel: CurvePair,
    pub rmse: CurvePair,
    pub a1: CurvePair,
}

/// AUSE and AURG of one metric.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Auc {
    /// Area under the sparsification error: 0 for an oracle uncertainty, lower is better.
    pub ause: f64,
    /// Area under the random gain: how much better than removing pixels at random, higher is better.
    pub aurg: f64,
}

/// AUSE/AURG for abs_rel, rmse and a1 (the outlier fraction), of one image or a mean over images.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct UncertaintyMetrics {
    pub abs_rel: Auc,
    pub rmse: Auc,
    pub a1: Auc,
}

impl UncertaintyMetrics {
    /// The values in mono-uncertainty's printed order: abs_rel AUSE, AURG, rmse AUSE, AURG,
    /// a1 AUSE, AURG.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.abs_rel.ause,
            self.abs_rel.aurg,
            self.rmse.ause,
            self.rmse.aurg,
            self.a1.ause,
            self.a1.aurg,
        ]
    }

    fn from_array(v: [f64; 6]) -> Self {
        Self {
            abs_rel: Auc {
                ause: v[0],
                aurg: v[1],
            },
            rmse: Auc {
                ause: v[2],
                aurg: v[3],
            },
            a1: Auc {
                ause: v[4],
                aurg: v[5],
            },
        }
    }

    /// The two header lines that match [`Display`](fmt::Display)'s row.
    pub fn table_header() -> String {
        let top = ["abs_rel", "", "rmse", "", "a1", ""];
        let bottom = ["AUSE", "AURG", "AUSE", "AURG", "AUSE", "AURG"];
        let line = |names: [&str; 6]| {
            names
                .iter()
                .map(|n| format!("{n:>8}"))
                .collect::<Vec<_>>()
                .join(" | ")
        };
        format!("{}\n{}", line(top), line(bottom))
    }
}

/// One table row: each value with 3 decimals right-aligned in 8 columns.
impl fmt::Display for UncertaintyMetrics {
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

/// The per-pixel errors of one pixel.
#[derive(Debug, Clone, Copy)]
struct PixelErrors {
    abs_rel: f64,
    sq: f64,
    ratio: f64,
}

/// Which metric a curve value is computed for.
#[derive(Debug, Clone, Copy)]
enum Metric {
    AbsRel,
    Rmse,
    A1,
}

/// Running sums over a suffix of pixels: what each metric's curve value needs.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    abs_rel: f64,
    sq: f64,
    outliers: f64,
}

impl Sums {
    fn add(&self, e: &PixelErrors) -> Self {
        Self {
            abs_rel: self.abs_rel + e.abs_rel,
            sq: self.sq + e.sq,
            outliers: self.outliers + f64::from(u8::from(e.ratio >= A1_THRESHOLD)),
        }
    }

    fn value(&self, metric: Metric, count: usize) -> f64 {
        let n = count as f64;
        match metric {
            Metric::AbsRel => self.abs_rel / n,
            Metric::Rmse => (self.sq / n).sqrt(),
            Metric::A1 => self.outliers / n,
        }
    }
}

/// The sparsification curve of `metric` when pixels are removed in order of decreasing `score`:
/// at step q, keep `−score ≥ percentile(−score, 2q)`.
fn curve(errors: &[PixelErrors], score: &[f64], metrics: &[Metric]) -> Vec<Vec<f64>> {
    let n = errors.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| (-score[a]).total_cmp(&-score[b]));
    let keys: Vec<f64> = order.iter().map(|&i| -score[i]).collect();
    // suffix[k] = sums over the pixels order[k..].
    let mut suffix = vec![Sums::default(); n + 1];
    for k in (0..n).rev() {
        suffix[k] = suffix[k + 1].add(&errors[order[k]]);
    }
    let mut curves = vec![Vec::with_capacity(SPARSIFICATION_STEPS + 1); metrics.len()];
    for step in 0..SPARSIFICATION_STEPS {
        let q = 100.0 / SPARSIFICATION_STEPS as f64 * step as f64;
        let thr = percentile_of_sorted(&keys, q)
            .expect("q is within [0, 100) and there is at least one pixel");
        // The kept pixels `−score ≥ thr` are a suffix of the ascending keys; never empty, since
        // a percentile never exceeds the maximum.
        let first = keys.partition_point(|&k| k < thr);
        for (c, &m) in curves.iter_mut().zip(metrics) {
            c.push(suffix[first].value(m, n - first));
        }
    }
    for c in &mut curves {
        c.push(0.0);
    }
    curves
}

fn trapz(y: &[f64], x: &[f64]) -> f64 {
    x.windows(2)
        .zip(y.windows(2))
        .map(|(x, y)| (x[1] - x[0]) * (y[0] + y[1]) / 2.0)
        .sum()
}

fn check_inputs(gt: &[f32], pred: &[f32], uncert: &[f32]) -> Result<(), MetricsError> {
    if gt.len() != pred.len() {
        return Err(MetricsError::LengthMismatch {
            what: "sparsification",
            left_name: "ground truth",
            left: gt.len(),
            right_name: "prediction",
            right: pred.len(),
        });
    }
    if gt.len() != uncert.len() {
        return Err(MetricsError::LengthMismatch {
            what: "sparsification",
            left_name: "ground truth",
            left: gt.len(),
            right_name: "uncertainty",
            right: uncert.len(),
        });
    }
    if gt.is_empty() {
        return Err(MetricsError::Empty {
            what: "sparsification",
        });
    }
    for (what, values) in [
        ("sparsification: ground truth", gt),
        ("sparsification: prediction", pred),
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
                rule: "depths must be finite and > 0",
            });
        }
    }
    if let Some((index, &v)) = uncert.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(MetricsError::InvalidValue {
            what: "sparsification: uncertainty",
            index,
            value: f64::from(v),
            rule: "uncertainties must be finite to be ordered",
        });
    }
    Ok(())
}

/// The sparsification and oracle curves of one image for abs_rel, rmse and a1. `gt`, `pred` and
/// `uncert` pair up pixel by pixel (the output of the depth protocol and the uncertainty gathered
/// at the same pixels).
pub fn sparsification_curves(
    gt: &[f32],
    pred: &[f32],
    uncert: &[f32],
) -> Result<SparsificationCurves, MetricsError> {
    check_inputs(gt, pred, uncert)?;
    let errors: Vec<PixelErrors> = gt
        .iter()
        .zip(pred)
        .map(|(&g, &p)| {
            let (g, p) = (f64::from(g), f64::from(p));
            let d = g - p;
            PixelErrors {
                abs_rel: d.abs() / g,
                sq: d * d,
                ratio: (g / p).max(p / g),
            }
        })
        .collect();
    let u: Vec<f64> = uncert.iter().map(|&v| f64::from(v)).collect();
    let mut by_uncertainty =
        curve(&errors, &u, &[Metric::AbsRel, Metric::Rmse, Metric::A1]).into_iter();
    let oracle = |metric: Metric, score: fn(&PixelErrors) -> f64| {
        let s: Vec<f64> = errors.iter().map(score).collect();
        curve(&errors, &s, &[metric]).remove(0)
    };
    let oracle_abs_rel = oracle(Metric::AbsRel, |e| e.abs_rel);
    let oracle_rmse = oracle(Metric::Rmse, |e| e.sq);
    let oracle_a1 = oracle(Metric::A1, |e| e.ratio);
    let mut next = || {
        by_uncertainty
            .next()
            .expect("one curve was computed for each of the three metrics")
    };
    let x = (0..=SPARSIFICATION_STEPS)
        .map(|t| 1.0 / SPARSIFICATION_STEPS as f64 * t as f64)
        .collect();
    Ok(SparsificationCurves {
        x,
        abs_rel: CurvePair {
            uncertainty: next(),
            oracle: oracle_abs_rel,
        },
        rmse: CurvePair {
            uncertainty: next(),
            oracle: oracle_rmse,
        },
        a1: CurvePair {
            uncertainty: next(),
            oracle: oracle_a1,
        },
    })
}

impl SparsificationCurves {
    /// AUSE and AURG from the curves.
    pub fn aucs(&self) -> UncertaintyMetrics {
        let auc = |c: &CurvePair| {
            let area = trapz(&c.uncertainty, &self.x);
            Auc {
                ause: area - trapz(&c.oracle, &self.x),
                aurg: c.uncertainty[0] - area,
            }
        };
        UncertaintyMetrics {
            abs_rel: auc(&self.abs_rel),
            rmse: auc(&self.rmse),
            a1: auc(&self.a1),
        }
    }
}

/// AUSE/AURG of one image (mono-uncertainty's `compute_aucs`).
///
/// For the masked, scaled and clamped pixels of one image (see
/// [`prepare_image`](super::protocol::prepare_image)) and the predicted uncertainty `u` at the same
/// pixels (larger = less certain):
/// * three per-pixel errors: `abs_rel = |gt − p|/gt`, the squared error `(gt − p)²` (curve value
///   `sqrt(mean)`, i.e. the RMSE of the kept pixels), and for `a1` the ratio
///   `max(gt/p, p/gt)` (curve value `mean(ratio ≥ 1.25)`, the outlier fraction, i.e. 1 − δ₁);
/// * for `q = 0, 2, …, 98` (%): `thr_q = numpy.percentile(−u, q)`, keep the pixels with
///   `−u ≥ thr_q` (the most uncertain q % go first; tied values stay or go together), and the curve
///   value is the metric over the kept pixels; a trailing 0 closes the curve at x = 1;
/// * the oracle curve is built the same way with `u` replaced by each metric's own per-pixel error
///   (for `a1`, the ratio);
/// * with `x = linspace(0, 1, 51)` and `trapz` the trapezoidal rule,
///   `AUSE = trapz(curve) − trapz(oracle)` and `AURG = metric(all pixels) − trapz(curve)`.
///
/// The image's values are then averaged over images ([`UncertaintyMetricsMean`]).
pub fn compute_aucs(
    gt: &[f32],
    pred: &[f32],
    uncert: &[f32],
) -> Result<UncertaintyMetrics, MetricsError> {
    Ok(sparsification_curves(gt, pred, uncert)?.aucs())
}

/// The mean of per-image AUSE/AURG over images (see [`ImageMean`]).
pub type UncertaintyMetricsMean = ImageMean<UncertaintyMetrics, 6>;

impl PerImageMetrics<6> for UncertaintyMetrics {
    const MEAN_OF: &'static str = "mean of uncertainty metrics over images";
    fn to_array(&self) -> [f64; 6] {
        UncertaintyMetrics::to_array(self)
    }
    fn from_array(v: [f64; 6]) -> Self {
        UncertaintyMetrics::from_array(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn assert_close(got: f64, want: f64, what: &str) {
        assert!((got - want).abs() < 1e-6, "{what}: got {got}, want {want}");
    }

    // Two pixels: A (gt 1, pred 1.1): abs_rel 0.1, squared error 0.01, ratio 1.1 (inlier);
    //             B (gt 2, pred 3):   abs_rel 0.5, squared error 1,    ratio 1.5 (outlier).
    // With two pixels, percentile(−u, 0) is the smaller key (keep both) and every q in 2..98 lands
    // strictly between the two keys, keeping only the pixel with the lower u. So each curve is
    // [m(all), m(kept) × 49, 0] and trapz with spacing 0.02 is 0.02·(m(all)/2 + 49·m(kept)).
    const GT: [f32; 2] = [1.0, 2.0];
    const PRED: [f32; 2] = [1.1, 3.0];

    fn area(all: f64, kept: f64) -> f64 {
        0.02 * (all / 2.0 + 49.0 * kept)
    }

    #[test]
    fn two_pixel_example_by_hand() {
        let abs_all = (0.1 + 0.5) / 2.0;
        let rmse_all = ((0.01 + 1.0) / 2.0f64).sqrt();
        let a1_all = 0.5;
        let (abs_or, rmse_or, a1_or) = (area(abs_all, 0.1), area(rmse_all, 0.1), area(a1_all, 0.0));

        // A good uncertainty (u_A < u_B) removes B first: it is the oracle.
        let good = compute_aucs(&GT, &PRED, &[0.1, 0.9]).unwrap();
        assert_close(good.abs_rel.ause, 0.0, "good abs_rel AUSE");
        assert_close(good.abs_rel.aurg, abs_all - abs_or, "good abs_rel AURG"); // 0.3 − 0.101
        assert_close(good.rmse.ause, 0.0, "good rmse AUSE");
        assert_close(good.rmse.aurg, rmse_all - rmse_or, "good rmse AURG");
        assert_close(good.a1.ause, 0.0, "good a1 AUSE");
        assert_close(good.a1.aurg, a1_all - a1_or, "good a1 AURG"); // 0.5 − 0.005

        // A bad one (u_A > u_B) removes A first and keeps the worse pixel.
        let bad = compute_aucs(&GT, &PRED, &[0.9, 0.1]).unwrap();
        let (abs_bad, rmse_bad, a1_bad) =
            (area(abs_all, 0.5), area(rmse_all, 1.0), area(a1_all, 1.0));
        assert_close(bad.abs_rel.ause, abs_bad - abs_or, "bad abs_rel AUSE"); // 0.493 − 0.101
        assert_close(bad.abs_rel.aurg, abs_all - abs_bad, "bad abs_rel AURG"); // −0.193
        assert_close(bad.rmse.ause, rmse_bad - rmse_or, "bad rmse AUSE");
        assert_close(bad.rmse.aurg, rmse_all - rmse_bad, "bad rmse AURG");
        assert_close(bad.a1.ause, a1_bad - a1_or, "bad a1 AUSE"); // 0.985 − 0.005
        assert_close(bad.a1.aurg, a1_all - a1_bad, "bad a1 AURG");
        assert_close(bad.abs_rel.ause, 0.392, "bad abs_rel AUSE in numbers");
    }

    #[test]
    fn curves_have_51_points_ending_in_zero() {
        let c = sparsification_curves(&GT, &PRED, &[0.1, 0.9]).unwrap();
        assert_eq!(c.x.len(), SPARSIFICATION_STEPS + 1);
        assert_close(c.x[1], 0.02, "x step");
        assert_eq!(c.x[50], 1.0);
        for pair in [&c.abs_rel, &c.rmse, &c.a1] {
            assert_eq!(pair.uncertainty.len(), 51);
            assert_eq!(pair.oracle.len(), 51);
            assert_eq!(pair.uncertainty[50], 0.0);
            assert_eq!(pair.oracle[50], 0.0);
        }
        assert_close(
            c.abs_rel.uncertainty[0],
            0.3,
            "first point is the full-set metric",
        );
        assert_close(c.abs_rel.uncertainty[1], 0.1, "then only A is kept");
    }

    #[test]
    fn tied_uncertainty_keeps_every_pixel() {
        // A constant u: every threshold equals it and −u ≥ thr keeps all pixels, so the curve is
        // flat at m(all) until the trailing 0: trapz = 0.02·(m/2 + 49m) = 0.99·m, AURG = 0.01·m.
        let m = compute_aucs(&GT, &PRED, &[0.4, 0.4]).unwrap();
        assert_close(m.abs_rel.aurg, 0.01 * 0.3, "abs_rel AURG with ties");
        assert_close(m.a1.aurg, 0.01 * 0.5, "a1 AURG with ties");
    }

    fn random_image(seed: u64, n: usize) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gt: Vec<f32> = (0..n).map(|_| rng.gen_range(1.0f32..80.0)).collect();
        let pred = gt
            .iter()
            .map(|&g| (g * rng.gen_range(0.6f32..1.6)).clamp(1e-3, 80.0))
            .collect();
        (gt, pred)
    }

    #[test]
    fn oracle_uncertainty_has_zero_ause_and_positive_aurg() {
        let (gt, pred) = random_image(11, 1000);
        let per_pixel = |f: fn(f64, f64) -> f64| -> Vec<f32> {
            gt.iter()
                .zip(&pred)
                .map(|(&g, &p)| f(f64::from(g), f64::from(p)) as f32)
                .collect()
        };
        let abs_rel = per_pixel(|g, p| (g - p).abs() / g);
        let sq = per_pixel(|g, p| (g - p) * (g - p));
        let ratio = per_pixel(|g, p| (g / p).max(p / g));

        let m = compute_aucs(&gt, &pred, &abs_rel).unwrap();
        assert!(
            m.abs_rel.ause.abs() < 1e-9,
            "abs_rel AUSE {}",
            m.abs_rel.ause
        );
        assert!(m.abs_rel.aurg > 0.0);
        let m = compute_aucs(&gt, &pred, &sq).unwrap();
        assert!(m.rmse.ause.abs() < 1e-9, "rmse AUSE {}", m.rmse.ause);
        assert!(m.rmse.aurg > 0.0);
        let m = compute_aucs(&gt, &pred, &ratio).unwrap();
        assert!(m.a1.ause.abs() < 1e-9, "a1 AUSE {}", m.a1.ause);
        assert!(m.a1.aurg > 0.0);
    }

    #[test]
    fn random_uncertainty_has_positive_ause_and_near_zero_aurg() {
        let (gt, pred) = random_image(12, 2000);
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let u: Vec<f32> = (0..gt.len()).map(|_| rng.gen::<f32>()).collect();
        let m = compute_aucs(&gt, &pred, &u).unwrap();
        assert!(m.abs_rel.ause > 0.01, "{m:?}");
        assert!(m.rmse.ause > 0.1, "{m:?}");
        assert!(m.a1.ause > 0.01, "{m:?}");
        // Removing pixels at random leaves the metric near its full-set value: the gain is small
        // compared with the oracle's.
        let oracle = compute_aucs(
            &gt,
            &pred,
            &gt.iter()
                .zip(&pred)
                .map(|(g, p)| (g - p).abs() / g)
                .collect::<Vec<_>>(),
        )
        .unwrap();
        assert!(
            m.abs_rel.aurg.abs() < 0.25 * oracle.abs_rel.aurg,
            "{m:?} vs {oracle:?}"
        );
    }

    #[test]
    fn mean_over_images_and_display() {
        let good = compute_aucs(&GT, &PRED, &[0.1, 0.9]).unwrap();
        let bad = compute_aucs(&GT, &PRED, &[0.9, 0.1]).unwrap();
        let mut acc = UncertaintyMetricsMean::new();
        assert!(acc.mean().is_err());
        acc.push(&good);
        acc.push(&bad);
        let mean = acc.mean().unwrap();
        assert_eq!(acc.count(), 2);
        assert_close(
            mean.abs_rel.ause,
            (good.abs_rel.ause + bad.abs_rel.ause) / 2.0,
            "mean",
        );
        assert_close(mean.a1.aurg, (good.a1.aurg + bad.a1.aurg) / 2.0, "mean");
        let row = mean.to_string();
        assert_eq!(row.split(" | ").count(), 6);
        let header = UncertaintyMetrics::table_header();
        assert_eq!(header.lines().nth(1).map(str::len), Some(row.len()));
        let back: UncertaintyMetrics =
            serde_json::from_str(&serde_json::to_string(&mean).unwrap()).unwrap();
        for (b, m) in back.to_array().iter().zip(mean.to_array()) {
            assert!((b - m).abs() < 1e-12, "serde round trip: {b} vs {m}");
        }
    }

    #[test]
    fn rejects_bad_inputs() {
        assert!(matches!(
            compute_aucs(&GT, &PRED, &[0.1]),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert!(matches!(
            compute_aucs(&[], &[], &[]),
            Err(MetricsError::Empty { .. })
        ));
        let err = compute_aucs(&GT, &PRED, &[0.1, f32::NAN]).unwrap_err();
        assert!(err.to_string().contains("uncertainty"), "{err}");
    }
}
