//! The supervised branch's loss: the Laplacian likelihood over pixels with LiDAR depth (L'_S,u) and the
//! unprojected point filtering term over the others, each averaged over its own pixel count.

use candle_core::{Result, Tensor};

/// The two parts of L_S,u (the filtering part is `None` when switched off or when every pixel has GT).
pub struct SupervisedTerms {
    pub likelihood: Tensor,
    pub filtering: Option<Tensor>,
}

impl SupervisedTerms {
    pub fn total(&self) -> Result<Tensor> {
        match &self.filtering {
            Some(f) => &self.likelihood + f,
            None => Ok(self.likelihood.clone()),
        }
    }
}

/// Validity mask of a sparse depth map (1 where gt > 0) and its count of ones.
fn gt_mask(gt: &Tensor) -> Result<(Tensor, f64)> {
    let mask = gt.gt(0.0)?.to_dtype(gt.dtype())?;
    let n = mask
        .sum_all()?
        .to_dtype(candle_core::DType::F64)?
        .to_scalar::<f64>()?;
    Ok((mask, n))
}

/// L'_S,u = (1/N_D) Σ_{Ω_D} (|D − D_GT|·e^{−s} + μ_S·s), plus, when `filter_m` is given,
/// (1/N_{D/}) Σ_{Ω_{D/}} (M·e^{−s} + μ_S·s). `depth`, `log_sigma`, `gt`: [B, 1, H, W], gt = 0 where missing.
pub fn supervised_nll(
    depth: &Tensor,
    log_sigma: &Tensor,
    gt: &Tensor,
    mu_s: f64,
    filter_m: Option<f64>,
) -> Result<SupervisedTerms> {
    let (mask, n_d) = gt_mask(gt)?;
    let total = gt.elem_count() as f64;
    let inv_sigma = log_sigma.neg()?.exp()?;
    let per_pixel = (((depth - gt)?.abs()? * &inv_sigma)? + (log_sigma * mu_s)?)?;
    let likelihood = ((per_pixel * &mask)?.sum_all()? / n_d.max(1.0))?;
    let n_u = total - n_d;
    let filtering = match filter_m {
        Some(m) if n_u > 0.0 => {
            let un = (1.0 - &mask)?;
            let per_pixel = ((inv_sigma * m)? + (log_sigma * mu_s)?)?;
            Some(((per_pixel * un)?.sum_all()? / n_u)?)
        }
        _ => None,
    };
    Ok(SupervisedTerms {
        likelihood,
        filtering,
    })
}

/// The plain sparse L1 of the naive combined baseline: (1/N_D) Σ_{Ω_D} |D − D_GT|.
pub fn supervised_l1(depth: &Tensor, gt: &Tensor) -> Result<Tensor> {
    let (mask, n_d) = gt_mask(gt)?;
    ((depth - gt)?.abs()? * mask)?.sum_all()? / n_d.max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn hand_computed_value() {
        // Pixels: (D, GT, s) = (10, 12, 0), (5, 0, ln 2), (20, 16, ln 2), (8, 0, 0); μ = 3, M = 4.
        // Labelled: |10−12|/1 + 0 = 2 ; |20−16|/2 + 3 ln 2 = 2 + 3 ln 2 → mean = 2 + 1.5 ln 2.
        // Unlabelled: 4/2 + 3 ln 2 = 2 + 3 ln 2 ; 4/1 + 0 = 4 → mean = 3 + 1.5 ln 2.
        let dev = Device::Cpu;
        let l2 = 2f64.ln();
        let d = Tensor::new(&[[[[10.0f64, 5.0], [20.0, 8.0]]]], &dev).unwrap();
        let gt = Tensor::new(&[[[[12.0f64, 0.0], [16.0, 0.0]]]], &dev).unwrap();
        let s = Tensor::new(&[[[[0.0f64, l2], [l2, 0.0]]]], &dev).unwrap();
        let t = supervised_nll(&d, &s, &gt, 3.0, Some(4.0)).unwrap();
        let lik = t.likelihood.to_scalar::<f64>().unwrap();
        let filt = t.filtering.as_ref().unwrap().to_scalar::<f64>().unwrap();
        assert!((lik - (2.0 + 1.5 * l2)).abs() < 1e-12, "{lik}");
        assert!((filt - (3.0 + 1.5 * l2)).abs() < 1e-12, "{filt}");
        assert!(supervised_nll(&d, &s, &gt, 3.0, None)
            .unwrap()
            .filtering
            .is_none());
        let l1 = supervised_l1(&d, &gt).unwrap().to_scalar::<f64>().unwrap();
        assert!((l1 - 3.0).abs() < 1e-12);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let d = Tensor::rand(1f64, 20f64, (1, 1, 3, 4), &dev).unwrap();
        let s = Tensor::rand(-1f64, 1f64, (1, 1, 3, 4), &dev).unwrap();
        let gt = Tensor::new(
            &[[[
                [5.0f64, 0.0, 7.0, 0.0],
                [0.0, 3.0, 0.0, 0.0],
                [9.0, 0.0, 0.0, 11.0],
            ]]],
            &dev,
        )
        .unwrap();
        let rep = check_gradient(
            |xs| supervised_nll(&xs[0], &xs[1], &gt, 3.0, Some(10.0))?.total(),
            &[d.clone(), s.clone()],
            1e-6,
            1e-4,
        )
        .unwrap();
        assert!(rep.passed(), "{rep}");
        let rep = check_gradient(|xs| supervised_l1(&xs[0], &gt), &[d], 1e-6, 1e-4).unwrap();
        assert!(rep.passed(), "{rep}");
    }
}
