//! The supervised branch's objective: L_S,u (the Laplacian likelihood of the sparse LiDAR depth, plus
//! unprojected point filtering) and, with a teacher, λ_S·L_S,d; every term averaged over the scales.

use std::collections::BTreeMap;

use candle_core::Tensor;

use super::batch::Batch;
use super::{BranchTrainer, TrainError};
use crate::losses::{distillation, supervised_l1, supervised_nll};

impl BranchTrainer {
    /// L_S,u (+ λ_S·L_S,d) over the full-resolution (depth, log σ) of every scale; each term goes into
    /// `terms` by name.
    pub(super) fn sup_loss(
        &self,
        batch: &Batch,
        full: &[(Tensor, Tensor)],
        teacher: Option<&(Tensor, Tensor)>,
        terms: &mut BTreeMap<String, Tensor>,
    ) -> Result<Tensor, TrainError> {
        let l = &self.spec.loss;
        let gt = batch
            .sparse
            .as_ref()
            .ok_or_else(|| TrainError::Batch("the sup branch needs sparse depth".into()))?;
        let filter_m = l.unprojected_filtering.then_some(l.filter_m);
        let n = full.len() as f64;
        let mut lik = Vec::new();
        let mut filt = Vec::new();
        let mut dist = Vec::new();
        for (depth, log_sigma) in full {
            let t = supervised_nll(depth, log_sigma, gt, l.mu_s, filter_m)?;
            lik.push(t.likelihood.clone());
            if let Some(f) = t.filtering {
                filt.push(f);
            }
            if let Some((td, ts)) = teacher {
                dist.push(distillation(depth, td, ts, self.distill_params())?);
            }
        }
        // Diagnostic (no gradient): mean |D − D_GT| over labelled pixels at full resolution, in metres.
        terms.insert("abs_err".into(), supervised_l1(&full[0].0.detach(), gt)?);
        let lik = (Tensor::stack(&lik, 0)?.sum_all()? / n)?;
        terms.insert("L_S,u'".into(), lik.clone());
        let mut lsu = lik;
        if !filt.is_empty() {
            let f = (Tensor::stack(&filt, 0)?.sum_all()? / n)?;
            terms.insert("filter".into(), f.clone());
            lsu = (lsu + f)?;
        }
        terms.insert("L_S,u".into(), lsu.clone());
        if dist.is_empty() {
            return Ok(lsu);
        }
        let d = (Tensor::stack(&dist, 0)?.sum_all()? / n)?;
        terms.insert("L_S,d".into(), d.clone());
        Ok((lsu + (d * l.lambda_s)?)?)
    }
}
