//! Mutual distillation: the student's depth pulled towards the teacher's, weighted by the teacher's
//! uncertainty. The teacher side is always detached.
//!
//! Variants (the paper's Table 3):
//! - `Uw`: Σ |D_s − D_t|/σ_t / Σ 1/σ_t (the paper's L_S,d and L_U,d);
//! - `Ut`: mean |D_s − D_t| over confident pixels;
//! - `Uwt`: the weighted form over confident pixels;
//! - `Plain`: mean |D_s − D_t|.
//!
//! "Confident" for the thresholded variants: σ_t is min-max normalised per image to u ∈ [0, 1] (σ has
//! different units in the two branches: metres in sup, photometric error units in unsup, so a raw threshold
//! would mean different things), and a pixel is kept when its confidence 1 − u exceeds τ (τ = 0.1 keeps all
//! but the least confident tail, as thresholded stereo confidences do).

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

/// How the distillation term weights the teacher's depth (the paper's Table 3).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DistillVariant {
    /// Uncertainty weighting: Σ|D_s − D_t|/σ_t / Σ 1/σ_t (the paper's method).
    Uw,
    /// Uncertainty thresholding: mean |D_s − D_t| over pixels with σ_t < τ.
    Ut,
    /// Both: weighted by 1/σ_t over pixels with σ_t < τ.
    Uwt,
    /// Plain mean |D_s − D_t|.
    Plain,
}

/// The distillation term's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistillParams {
    pub variant: DistillVariant,
    /// The confidence threshold of the thresholded variants.
    pub tau: f64,
}

/// `student`, `teacher`, `teacher_log_sigma`: [B, 1, H, W]; the student is the full-resolution upsampled depth.
pub fn distillation(
    student: &Tensor,
    teacher: &Tensor,
    teacher_log_sigma: &Tensor,
    params: DistillParams,
) -> Result<Tensor> {
    let DistillParams { variant, tau } = params;
    let teacher = teacher.detach();
    let s = teacher_log_sigma.detach();
    let diff = (student - &teacher)?.abs()?;
    let weight = match variant {
        DistillVariant::Uw => s.neg()?.exp()?,
        DistillVariant::Plain => diff.ones_like()?,
        DistillVariant::Ut => confident_mask(&s, tau)?,
        DistillVariant::Uwt => (confident_mask(&s, tau)? * s.neg()?.exp()?)?,
    };
    let norm = weight.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    if norm <= 0.0 {
        return (diff * 0.0)?.sum_all();
    }
    (diff * weight)?.sum_all()? / norm
}

/// 1 where the per-image min-max normalised σ leaves a confidence 1 − u above τ.
fn confident_mask(log_sigma: &Tensor, tau: f64) -> Result<Tensor> {
    let (b, c, h, w) = log_sigma.dims4()?;
    let sigma: Vec<f32> = log_sigma
        .exp()?
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1()?;
    let per = c * h * w;
    let mut mask = vec![0f32; sigma.len()];
    for i in 0..b {
        let img = &sigma[i * per..(i + 1) * per];
        let (lo, hi) = img
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        let range = (hi - lo).max(1e-12);
        for (j, &v) in img.iter().enumerate() {
            let u = (v - lo) / range;
            mask[i * per + j] = if (1.0 - u) as f64 > tau { 1.0 } else { 0.0 };
        }
    }
    Tensor::from_vec(mask, (b, c, h, w), log_sigma.device())?.to_dtype(log_sigma.dtype())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::{Device, Var};

    fn params(variant: DistillVariant) -> DistillParams {
        DistillParams { variant, tau: 0.1 }
    }

    fn setup() -> (Tensor, Tensor, Tensor) {
        let dev = Device::Cpu;
        let l2 = 2f64.ln();
        // |diff| = [1, 2, 3, 4]; σ = [1, 2, 1, 4] → 1/σ = [1, .5, 1, .25]
        let s = Tensor::new(&[[[[10.0f64, 12.0], [7.0, 4.0]]]], &dev).unwrap();
        let t = Tensor::new(&[[[[11.0f64, 10.0], [10.0, 8.0]]]], &dev).unwrap();
        let ls = Tensor::new(&[[[[0.0f64, l2], [0.0, 2.0 * l2]]]], &dev).unwrap();
        (s, t, ls)
    }

    #[test]
    fn hand_computed_values() {
        let (s, t, ls) = setup();
        let v = |var| {
            distillation(&s, &t, &ls, params(var))
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        // UW: (1 + 1 + 3 + 1)/(1 + .5 + 1 + .25) = 6/2.75
        assert!((v(DistillVariant::Uw) - 6.0 / 2.75).abs() < 1e-12);
        assert!((v(DistillVariant::Plain) - 2.5).abs() < 1e-12);
        // σ normalised: [0, 1/3, 0, 1] → confidence [1, 2/3, 1, 0]: the σ = 4 pixel is dropped.
        assert!((v(DistillVariant::Ut) - 2.0).abs() < 1e-12);
        // UWT: (1 + 1 + 3)/(1 + .5 + 1)
        assert!((v(DistillVariant::Uwt) - 5.0 / 2.5).abs() < 1e-12);
    }

    #[test]
    fn teacher_is_detached() {
        let (s, t, ls) = setup();
        let sv = Var::from_tensor(&s).unwrap();
        let tv = Var::from_tensor(&t).unwrap();
        let lv = Var::from_tensor(&ls).unwrap();
        let g = distillation(
            sv.as_tensor(),
            tv.as_tensor(),
            lv.as_tensor(),
            params(DistillVariant::Uw),
        )
        .unwrap()
        .backward()
        .unwrap();
        assert!(g.get(sv.as_tensor()).is_some());
        assert!(g.get(tv.as_tensor()).is_none());
        assert!(g.get(lv.as_tensor()).is_none());
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (_, t, ls) = setup();
        let s = Tensor::new(&[[[[10.3f64, 12.2], [7.1, 4.4]]]], &Device::Cpu).unwrap();
        for var in [
            DistillVariant::Uw,
            DistillVariant::Ut,
            DistillVariant::Uwt,
            DistillVariant::Plain,
        ] {
            let rep = check_gradient(
                |xs| distillation(&xs[0], &t, &ls, params(var)),
                std::slice::from_ref(&s),
                1e-6,
                1e-6,
            )
            .unwrap();
            assert!(rep.passed(), "{var:?}: {rep}");
        }
    }
}
