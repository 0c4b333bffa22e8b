//! The distillation side of a branch's objective: λ·L_d averaged over the scales (each scale's depth against
//! the teacher's finest maps), scheduled by the warm-up and ramp, and the diagnostics of its weights.

use std::collections::BTreeMap;

use candle_core::{DType, Tensor};

use super::batch::Teacher;
use super::{BranchTrainer, TrainError};
use crate::losses::{distillation, weight_stats, DistillParams};

/// Name of the diagnostic (no gradient): the effective sample size of the distillation weights at full
/// resolution, (Σw)²/Σw² over the pixel count.
pub const ESS_TERM: &str = "distill_ess";
/// Name of the diagnostic (no gradient): the share of the distillation weight on pixels where the teacher
/// had no depth signal of its own.
pub const NOSIGNAL_TERM: &str = "distill_nosignal";

impl BranchTrainer {
    /// The distillation term's settings from the job's loss spec.
    pub(super) fn distill_params(&self) -> DistillParams {
        let l = &self.spec.loss;
        DistillParams {
            variant: l.distill_variant,
            tau: l.tau,
            error: l.distill_error,
            signal_mask: l.distill_signal_mask,
            relative_confidence: l.distill_relative_confidence,
        }
    }

    /// `lambda`·(step's ramp factor)·L_d, with L_d the mean over the scales of `full` (depth, log σ) against
    /// `teacher`; L_d goes into `terms` as `name`, with the weights' diagnostics of the finest scale. `None`
    /// while the warm-up keeps the term out of the total.
    pub(super) fn distill_term(
        &self,
        step: u64,
        full: &[(Tensor, Tensor)],
        teacher: &Teacher,
        name: &str,
        lambda: f64,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Option<Tensor>, TrainError> {
        let params = self.distill_params();
        let maps = teacher.maps();
        let mut per_scale = Vec::with_capacity(full.len());
        for (i, (depth, log_sigma)) in full.iter().enumerate() {
            let d = distillation(depth, log_sigma, &maps, params)?;
            if i == 0 {
                let st = weight_stats(&d.weight, teacher.signal.as_ref())?;
                terms.insert(ESS_TERM.into(), self.scalar(st.ess)?);
                if let Some(share) = st.nosignal {
                    terms.insert(NOSIGNAL_TERM.into(), self.scalar(share)?);
                }
            }
            per_scale.push(d.loss);
        }
        let mean = (Tensor::stack(&per_scale, 0)?.sum_all()? / full.len() as f64)?;
        terms.insert(name.into(), mean.clone());
        let factor = self.spec.loss.distill_factor(step);
        if factor == 0.0 {
            return Ok(None);
        }
        Ok(Some((mean * (lambda * factor))?))
    }

    /// A diagnostic value as a scalar tensor, as the loss terms are kept.
    fn scalar(&self, v: f64) -> Result<Tensor, TrainError> {
        Ok(Tensor::new(v, &self.device)?.to_dtype(DType::F32)?)
    }
}
