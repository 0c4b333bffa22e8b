//! The photometric reprojection error pe = α·(1 − SSIM)/2 + (1 − α)·|I − I'|₁ (channel means), and the
//! per-pixel minimum over sources (Monodepth2's min-reprojection with auto-masking).

use candle_core::{Result, Tensor};

use super::ssim::ssim_term;
use crate::ops::{photometric_error_fused, photometric_fused_available};

/// pe(pred, target): [B, 3, H, W] × 2 → [B, 1, H, W]. On the CPU the fused op
/// ([`photometric_error_fused`]), elsewhere [`photometric_error_composite`].
pub fn photometric_error(pred: &Tensor, target: &Tensor, alpha: f64) -> Result<Tensor> {
    if photometric_fused_available(pred, target) {
        photometric_error_fused(pred, target, alpha)
    } else {
        photometric_error_composite(pred, target, alpha)
    }
}

/// The same from candle ops (the SSIM term of `ssim.rs` and an L1 mean).
pub fn photometric_error_composite(pred: &Tensor, target: &Tensor, alpha: f64) -> Result<Tensor> {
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
    fn fused_op_matches_the_composite_value_and_gradients() {
        use candle_core::{DType, Var};
        let dev = Device::Cpu;
        for dtype in [DType::F64, DType::F32] {
            let x = Var::from_tensor(
                &Tensor::rand(0f64, 1f64, (2, 3, 5, 7), &dev)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap(),
            )
            .unwrap();
            let y = Var::from_tensor(
                &Tensor::rand(0f64, 1f64, (2, 3, 5, 7), &dev)
                    .unwrap()
                    .to_dtype(dtype)
                    .unwrap(),
            )
            .unwrap();
            let r = Tensor::rand(0f64, 1f64, (2, 1, 5, 7), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let a = photometric_error(x.as_tensor(), y.as_tensor(), 0.85).unwrap();
            let b = photometric_error_composite(x.as_tensor(), y.as_tensor(), 0.85).unwrap();
            let diff = |p: &Tensor, q: &Tensor| -> f64 {
                (p - q)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_dtype(DType::F64)
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap()
            };
            let tol = if dtype == DType::F64 { 1e-12 } else { 1e-5 };
            assert!(diff(&a, &b) < tol, "{dtype:?} value");
            let ga = (a * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gb = (b * &r).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &y] {
                let d = diff(
                    ga.get(v.as_tensor()).unwrap(),
                    gb.get(v.as_tensor()).unwrap(),
                );
                assert!(d < tol * 10.0, "{dtype:?} gradient {d}");
            }
        }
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
