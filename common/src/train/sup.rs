//! The supervised branch's objective: L_S,u (the Laplacian likelihood of the sparse LiDAR depth, plus
//! unprojected point filtering) and, with a teacher, λ_S·L_S,d; every term averaged over the scales. Also the
//! branch's signal mask for the exchange: where its LiDAR gave it depth.

use std::collections::BTreeMap;

use candle_core::Tensor;

use super::batch::{Batch, Teacher};
use super::{BranchTrainer, TrainError};
use crate::losses::{supervised_l1, supervised_nll};

impl BranchTrainer {
    /// L_S,u (+ λ_S·L_S,d) over the full-resolution (depth, log σ) of every scale; each term goes into
    /// `terms` by name.
    pub(super) fn sup_loss(
        &self,
        step: u64,
        batch: &Batch,
        full: &[(Tensor, Tensor)],
        teacher: Option<&Teacher>,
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
        for (depth, log_sigma) in full {
            let t = supervised_nll(depth, log_sigma, gt, l.mu_s, filter_m)?;
            lik.push(t.likelihood.clone());
            if let Some(f) = t.filtering {
                filt.push(f);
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
        let Some(teacher) = teacher else {
            return Ok(lsu);
        };
        match self.distill_term(step, full, teacher, "L_S,d", l.lambda_s, terms)? {
            Some(d) => Ok((lsu + d)?),
            None => Ok(lsu),
        }
    }
}

/// Where the sup branch had a depth signal, one flag per pixel of `sparse` ([B, 1, H, W], 0 = no label):
/// a labelled pixel, or any pixel below the topmost label of its column. What stays unsignalled is what the
/// LiDAR never reaches: above the scan in each column, and columns without a single label.
pub(super) fn lidar_signal(sparse: &Tensor) -> Result<Vec<bool>, TrainError> {
    let (b, _, h, w) = sparse.dims4()?;
    let v: Vec<f32> = sparse.flatten_all()?.to_vec1()?;
    let mut out = vec![false; v.len()];
    for i in 0..b {
        let img = &v[i * h * w..(i + 1) * h * w];
        for x in 0..w {
            if let Some(top) = (0..h).find(|&y| img[y * w + x] > 0.0) {
                for y in top..h {
                    out[i * h * w + y * w + x] = true;
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn signal_is_everything_from_the_topmost_label_of_each_column_down() {
        // One 3×4 map: column 0 labelled at row 1, column 1 at row 0 and 2, column 2 never, column 3 at
        // row 2 only.
        #[rustfmt::skip]
        let gt = [
            0.0f32, 5.0, 0.0, 0.0,
            4.0,    0.0, 0.0, 0.0,
            0.0,    6.0, 0.0, 9.0,
        ];
        let t = Tensor::from_vec(gt.to_vec(), (1, 1, 3, 4), &Device::Cpu).unwrap();
        #[rustfmt::skip]
        let want = [
            false, true, false, false,
            true,  true, false, false,
            true,  true, false, true,
        ];
        assert_eq!(lidar_signal(&t).unwrap(), want);
    }
}
