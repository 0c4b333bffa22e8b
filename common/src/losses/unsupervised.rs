//! The unsupervised branch's likelihood: the per-pixel min-reprojection error divided by σ_U, plus μ_U·log σ_U.

use candle_core::{Result, Tensor};

/// L_U,u = mean(e·e^{−s} + μ_U·s) over all pixels; `error`, `log_sigma`: [B, 1, H, W].
pub fn uncertainty_weighted(error: &Tensor, log_sigma: &Tensor, mu_u: f64) -> Result<Tensor> {
    ((error * log_sigma.neg()?.exp()?)? + (log_sigma * mu_u)?)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn hand_computed_value_and_optimum() {
        // e = [0.3, 0.1], s = [0, ln 2], μ = 0.03: (0.3 + 0) and (0.05 + 0.03 ln 2) → mean.
        let dev = Device::Cpu;
        let l2 = 2f64.ln();
        let e = Tensor::new(&[[[[0.3f64, 0.1]]]], &dev).unwrap();
        let s = Tensor::new(&[[[[0.0f64, l2]]]], &dev).unwrap();
        let v = uncertainty_weighted(&e, &s, 0.03)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((v - (0.3 + 0.05 + 0.03 * l2) / 2.0).abs() < 1e-12);
        // d/ds (e e^{−s} + μ s) = 0 at σ = e/μ: the gradient vanishes there.
        let e = Tensor::new(&[[[[0.12f64]]]], &dev).unwrap();
        let s = candle_core::Var::new(&[[[[(0.12f64 / 0.03).ln()]]]], &dev).unwrap();
        let g = uncertainty_weighted(&e, s.as_tensor(), 0.03)
            .unwrap()
            .backward()
            .unwrap();
        let gs = g
            .get(s.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert!(gs[0].abs() < 1e-12);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let e = Tensor::rand(0f64, 1f64, (1, 1, 3, 4), &dev).unwrap();
        let s = Tensor::rand(-1f64, 2f64, (1, 1, 3, 4), &dev).unwrap();
        let rep = check_gradient(
            |xs| uncertainty_weighted(&xs[0], &xs[1], 0.03),
            &[e, s],
            1e-6,
            1e-5,
        )
        .unwrap();
        assert!(rep.passed(), "{rep}");
    }
}
