//! Mutual distillation: the student's depth pulled towards the teacher's, weighted by the teacher's
//! uncertainty. The teacher side (its depth, σ and signal mask) and the student's own σ are always detached:
//! only the student's depth gets a gradient.
//!
//! The term is Σ w·e / Σ w over the pixels, with the error e and the weight w chosen by [`DistillParams`].
//!
//! Variants of the weight (the paper's Table 3):
//! - `Uw`: w = 1/σ_t (the paper's L_S,d and L_U,d);
//! - `Ut`: w = 1 over confident pixels, 0 elsewhere;
//! - `Uwt`: w = 1/σ_t over confident pixels;
//! - `Plain`: w = 1.
//!
//! "Confident" for the thresholded variants: σ_t is min-max normalised per image to u ∈ [0, 1] (σ has
//! different units in the two branches: metres in sup, photometric error units in unsup, so a raw threshold
//! would mean different things), and a pixel is kept when its confidence 1 − u exceeds τ (τ = 0.1 keeps all
//! but the least confident tail, as thresholded stereo confidences do).
//!
//! Options beyond the paper, each off by default:
//! - the error in a scale-free form (`Relative`: |D_s − D_t|/D_t; `Inverse`: |1/D_s − 1/D_t|) instead of
//!   metres;
//! - the teacher-signal mask: w = 0 where the teacher had no depth signal of its own (its signal mask, sent
//!   with its maps);
//! - the relative-confidence gate (ours): w = 0 where the teacher is not more certain than the student, each
//!   σ taken relative to its own image's median so that the branches' different units cancel:
//!   kept where log σ_t − median(log σ_t) < log σ_s − median(log σ_s).

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::metrics::quantile::median;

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

/// The per-pixel error the term averages.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DistillError {
    /// |D_s − D_t| in metres (the paper's).
    Metres,
    /// |D_s − D_t| / D_t: scale-free, the student's abs_rel against the teacher.
    Relative,
    /// |1/D_s − 1/D_t| in 1/m: the error in inverse depth, bounded by the depth range.
    Inverse,
}

/// The distillation term's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistillParams {
    pub variant: DistillVariant,
    /// The confidence threshold of the thresholded variants.
    pub tau: f64,
    pub error: DistillError,
    /// No weight where the teacher had no depth signal.
    pub signal_mask: bool,
    /// No weight where the teacher is not more certain than the student (median-relative σ).
    pub relative_confidence: bool,
}

impl DistillParams {
    /// The paper's term with `variant`: the error in metres, no mask, no gate.
    pub fn paper(variant: DistillVariant, tau: f64) -> Self {
        Self {
            variant,
            tau,
            error: DistillError::Metres,
            signal_mask: false,
            relative_confidence: false,
        }
    }
}

/// The teacher's maps in the student's view, [B, 1, H, W]: depth (m), log σ, and 1 where it had a depth
/// signal of its own, 0 where not (`None`: no mask was sent, every pixel counts as signalled).
#[derive(Clone, Copy, Debug)]
pub struct TeacherMaps<'a> {
    pub depth: &'a Tensor,
    pub log_sigma: &'a Tensor,
    pub signal: Option<&'a Tensor>,
}

/// The term and the weights it used (detached, for the diagnostics).
pub struct Distilled {
    pub loss: Tensor,
    pub weight: Tensor,
}

/// The distillation term of one scale: `student` is the student's full-resolution depth and
/// `student_log_sigma` its log σ at the same scale (read only by the relative-confidence gate), all
/// [B, 1, H, W].
pub fn distillation(
    student: &Tensor,
    student_log_sigma: &Tensor,
    teacher: &TeacherMaps<'_>,
    params: DistillParams,
) -> Result<Distilled> {
    let t = teacher.depth.detach();
    let diff = match params.error {
        DistillError::Metres => (student - &t)?.abs()?,
        DistillError::Relative => ((student - &t)?.abs()? / &t)?,
        DistillError::Inverse => (student.recip()? - t.recip()?)?.abs()?,
    };
    let weight = distill_weight(student_log_sigma, teacher, params)?;
    let norm = weight.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
    let loss = if norm <= 0.0 {
        (diff * 0.0)?.sum_all()?
    } else {
        ((diff * &weight)?.sum_all()? / norm)?
    };
    Ok(Distilled { loss, weight })
}

/// The per-pixel weight w of the term (detached): the variant's, times the signal mask and the
/// relative-confidence gate when they are on.
pub fn distill_weight(
    student_log_sigma: &Tensor,
    teacher: &TeacherMaps<'_>,
    params: DistillParams,
) -> Result<Tensor> {
    let s = teacher.log_sigma.detach();
    let mut weight = match params.variant {
        DistillVariant::Uw => s.neg()?.exp()?,
        DistillVariant::Plain => s.ones_like()?,
        DistillVariant::Ut => confident_mask(&s, params.tau)?,
        DistillVariant::Uwt => (confident_mask(&s, params.tau)? * s.neg()?.exp()?)?,
    };
    if params.signal_mask {
        if let Some(signal) = teacher.signal {
            weight = (weight * signal.detach().to_dtype(s.dtype())?)?;
        }
    }
    if params.relative_confidence {
        weight = (weight * more_certain_mask(&s, &student_log_sigma.detach())?)?;
    }
    Ok(weight)
}

/// Each image's values minus that image's median (numpy's median: the mean of the two middle values of an
/// even count), row-major per image.
fn minus_image_median(v: &[f32], per: usize) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(v.len());
    for img in v.chunks(per.max(1)) {
        let vals: Vec<f64> = img.iter().map(|&x| f64::from(x)).collect();
        let m = median(&vals).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        out.extend(vals.iter().map(|x| x - m));
    }
    Ok(out)
}

/// 1 where the teacher's log σ, relative to its image's median, is below the student's relative to its own.
fn more_certain_mask(teacher_log_sigma: &Tensor, student_log_sigma: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = teacher_log_sigma.dims4()?;
    let per = c * h * w;
    let flat =
        |x: &Tensor| -> Result<Vec<f32>> { x.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
    let t = minus_image_median(&flat(teacher_log_sigma)?, per)?;
    let s = minus_image_median(&flat(student_log_sigma)?, per)?;
    let mask: Vec<f32> = t
        .iter()
        .zip(&s)
        .map(|(t, s)| if t < s { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(mask, (b, c, h, w), teacher_log_sigma.device())?
        .to_dtype(teacher_log_sigma.dtype())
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
        DistillParams::paper(variant, 0.1)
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

    fn value(
        s: &Tensor,
        student_ls: &Tensor,
        t: &Tensor,
        ls: &Tensor,
        signal: Option<&Tensor>,
        p: DistillParams,
    ) -> f64 {
        let teacher = TeacherMaps {
            depth: t,
            log_sigma: ls,
            signal,
        };
        distillation(s, student_ls, &teacher, p)
            .unwrap()
            .loss
            .to_scalar::<f64>()
            .unwrap()
    }

    #[test]
    fn hand_computed_values() {
        let (s, t, ls) = setup();
        let zero = s.zeros_like().unwrap();
        let v = |var| value(&s, &zero, &t, &ls, None, params(var));
        // UW: (1 + 1 + 3 + 1)/(1 + .5 + 1 + .25) = 6/2.75
        assert!((v(DistillVariant::Uw) - 6.0 / 2.75).abs() < 1e-12);
        assert!((v(DistillVariant::Plain) - 2.5).abs() < 1e-12);
        // σ normalised: [0, 1/3, 0, 1] → confidence [1, 2/3, 1, 0]: the σ = 4 pixel is dropped.
        assert!((v(DistillVariant::Ut) - 2.0).abs() < 1e-12);
        // UWT: (1 + 1 + 3)/(1 + .5 + 1)
        assert!((v(DistillVariant::Uwt) - 5.0 / 2.5).abs() < 1e-12);
    }

    #[test]
    fn scale_free_errors_by_hand() {
        let (s, t, ls) = setup();
        let zero = s.zeros_like().unwrap();
        let with = |error| DistillParams {
            error,
            ..params(DistillVariant::Uw)
        };
        // Relative: |diff|/D_t = [1/11, 2/10, 3/10, 4/8], weights [1, .5, 1, .25]:
        // (1/11 + 0.1 + 0.3 + 0.125)/2.75.
        let want = (1.0 / 11.0 + 0.1 + 0.3 + 0.125) / 2.75;
        let got = value(&s, &zero, &t, &ls, None, with(DistillError::Relative));
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        // Inverse: |1/10 − 1/11| = 1/110, |1/12 − 1/10| = 1/60, |1/7 − 1/10| = 3/70, |1/4 − 1/8| = 1/8.
        let want = (1.0 / 110.0 + 0.5 / 60.0 + 3.0 / 70.0 + 0.25 / 8.0) / 2.75;
        let got = value(&s, &zero, &t, &ls, None, with(DistillError::Inverse));
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    }

    #[test]
    fn the_signal_mask_drops_the_weight_where_the_teacher_had_no_signal() {
        let (s, t, ls) = setup();
        let zero = s.zeros_like().unwrap();
        // The teacher had no signal at pixels 0 and 3: UW keeps (2·.5 + 3·1)/(.5 + 1) = 4/1.5.
        let signal = Tensor::new(&[[[[0.0f64, 1.0], [1.0, 0.0]]]], &Device::Cpu).unwrap();
        let masked = DistillParams {
            signal_mask: true,
            ..params(DistillVariant::Uw)
        };
        let got = value(&s, &zero, &t, &ls, Some(&signal), masked);
        assert!((got - 4.0 / 1.5).abs() < 1e-12, "{got}");
        // Without the option the mask changes nothing; without a mask the option changes nothing.
        let got = value(
            &s,
            &zero,
            &t,
            &ls,
            Some(&signal),
            params(DistillVariant::Uw),
        );
        assert!((got - 6.0 / 2.75).abs() < 1e-12, "{got}");
        let got = value(&s, &zero, &t, &ls, None, masked);
        assert!((got - 6.0 / 2.75).abs() < 1e-12, "{got}");
        // A teacher with no signal anywhere gives a zero term, not a division by zero.
        let none = signal.zeros_like().unwrap();
        assert_eq!(value(&s, &zero, &t, &ls, Some(&none), masked), 0.0);
    }

    #[test]
    fn the_relative_confidence_gate_keeps_pixels_where_the_teacher_is_surer() {
        let (s, t, ls) = setup();
        let l2 = 2f64.ln();
        // Teacher log σ [0, l2, 0, 2·l2]: median (0 + l2)/2 = l2/2 → relative [−.5, .5, −.5, 1.5]·l2.
        // Student log σ [3, 3, 1, 1] (another unit): median 2 → relative [1, 1, −1, −1].
        // Teacher surer (relative below the student's): pixel 0 (−.35 < 1), pixel 1 (.35 < 1);
        // pixel 2: −.35 < −1 no; pixel 3: 1.04 < −1 no. UW over pixels 0 and 1: (1·1 + 2·.5)/(1 + .5).
        let student_ls = Tensor::new(&[[[[3.0f64, 3.0], [1.0, 1.0]]]], &Device::Cpu).unwrap();
        let gated = DistillParams {
            relative_confidence: true,
            ..params(DistillVariant::Uw)
        };
        let got = value(&s, &student_ls, &t, &ls, None, gated);
        assert!((got - 2.0 / 1.5).abs() < 1e-12, "{got}");
        let w = distill_weight(
            &student_ls,
            &TeacherMaps {
                depth: &t,
                log_sigma: &ls,
                signal: None,
            },
            gated,
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
        assert_eq!(w, vec![1.0, 0.5, 0.0, 0.0]);
        // Shifting the student's log σ by a constant (another unit of σ) changes nothing.
        let shifted = (student_ls + 7.5 * l2).unwrap();
        let got = value(&s, &shifted, &t, &ls, None, gated);
        assert!((got - 2.0 / 1.5).abs() < 1e-12, "{got}");
    }

    #[test]
    fn only_the_students_depth_gets_a_gradient() {
        let (s, t, ls) = setup();
        let sv = Var::from_tensor(&s).unwrap();
        let tv = Var::from_tensor(&t).unwrap();
        let lv = Var::from_tensor(&ls).unwrap();
        // The student's own log σ: the gate keeps pixels 0 and 1 (as in the gate's test), so the term is not 0.
        let own_ls = Tensor::new(&[[[[3.0f64, 3.0], [1.0, 1.0]]]], &Device::Cpu).unwrap();
        let own = Var::from_tensor(&own_ls).unwrap();
        let signal = Var::from_tensor(&ls.ones_like().unwrap()).unwrap();
        let p = DistillParams {
            signal_mask: true,
            relative_confidence: true,
            ..params(DistillVariant::Uw)
        };
        let teacher = TeacherMaps {
            depth: tv.as_tensor(),
            log_sigma: lv.as_tensor(),
            signal: Some(signal.as_tensor()),
        };
        let g = distillation(sv.as_tensor(), own.as_tensor(), &teacher, p)
            .unwrap()
            .loss
            .backward()
            .unwrap();
        assert!(g.get(sv.as_tensor()).is_some());
        for (name, v) in [
            ("teacher depth", &tv),
            ("teacher log σ", &lv),
            ("student log σ", &own),
            ("signal", &signal),
        ] {
            assert!(g.get(v.as_tensor()).is_none(), "{name} got a gradient");
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (_, t, ls) = setup();
        let s = Tensor::new(&[[[[10.3f64, 12.2], [7.1, 4.4]]]], &Device::Cpu).unwrap();
        let zero = s.zeros_like().unwrap();
        let teacher = TeacherMaps {
            depth: &t,
            log_sigma: &ls,
            signal: None,
        };
        for var in [
            DistillVariant::Uw,
            DistillVariant::Ut,
            DistillVariant::Uwt,
            DistillVariant::Plain,
        ] {
            for error in [
                DistillError::Metres,
                DistillError::Relative,
                DistillError::Inverse,
            ] {
                let p = DistillParams {
                    error,
                    ..params(var)
                };
                let rep = check_gradient(
                    |xs| Ok(distillation(&xs[0], &zero, &teacher, p)?.loss),
                    std::slice::from_ref(&s),
                    1e-6,
                    1e-6,
                )
                .unwrap();
                assert!(rep.passed(), "{var:?} {error:?}: {rep}");
            }
        }
    }
}
