//! The photometric reprojection error pe = α·(1 − SSIM)/2 + (1 − α)·|I − I'|₁ (channel means), and the
//! per-pixel minimum over sources (Monodepth2's min-reprojection with auto-masking).

use candle_core::{Result, Tensor};

use super::ssim::ssim_term;

/// pe(pred, target): [B, 3, H, W] × 2 → [B, 1, H, W].
pub fn photometric_error(pred: &Tensor, target: &Tensor, alpha: f64) -> Result<Tensor> {
    let l1 = (target - pred)?.abs()?.mean_keepdim(1)?;
    let ssim = ssim_term(pred, target)?.mean_keepdim(1)?;
    (ssim * alpha)? + (l1 * (1.0 - alpha))?
}

/// Per-pixel minimum over error maps [B, 1, H, W] (identity errors first, then the warped ones).
pub fn min_reprojection(errors: &[Tensor]) -> Result<Tensor> {
    let all = Tensor::cat(errors, 1)?;
    all.min_keepdim(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn hand_computed_value() {
        // Constant 0.2 against constant 0.6 on 3 channels: L1 = 0.4, SSIM term = (1 − (0.24 + C1)/(0.40 + C1))/2.
        let dev = Device::Cpu;
        let a = Tensor::full(0.2f64, (1, 3, 4, 4), &dev).unwrap();
        let b = Tensor::full(0.6f64, (1, 3, 4, 4), &dev).unwrap();
        let c1 = 1e-4;
        let ssim = (1.0 - (0.24 + c1) / (0.40 + c1)) / 2.0;
        let want = 0.85 * ssim + 0.15 * 0.4;
        let got: Vec<f64> = photometric_error(&a, &b, 0.85)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(got.len(), 16);
        assert!(got.iter().all(|v| (v - want).abs() < 1e-12));
    }

    #[test]
    fn min_picks_the_smaller_error() {
        let dev = Device::Cpu;
        let a = Tensor::new(&[[[[1.0f32, 5.0]]]], &dev).unwrap();
        let b = Tensor::new(&[[[[3.0f32, 2.0]]]], &dev).unwrap();
        let m: Vec<f32> = min_reprojection(&[a, b])
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(m, vec![1.0, 2.0]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f64, 1f64, (1, 3, 4, 5), &dev).unwrap();
        let y = Tensor::rand(0f64, 1f64, (1, 3, 4, 5), &dev).unwrap();
        let rep = check_gradient(
            |xs| photometric_error(&xs[0], &xs[1], 0.85),
            &[x.clone(), y.clone()],
            1e-6,
            1e-4,
        )
        .unwrap();
        assert!(rep.passed(), "{rep}");
        let e1 = Tensor::rand(0f64, 1f64, (1, 1, 3, 3), &dev).unwrap();
        let e2 = Tensor::rand(0f64, 1f64, (1, 1, 3, 3), &dev).unwrap();
        let rep = check_gradient(
            |xs| min_reprojection(&[xs[0].clone(), xs[1].clone()]),
            &[e1, e2],
            1e-6,
            1e-5,
        )
        .unwrap();
        assert!(rep.passed(), "{rep}");
    }
}
