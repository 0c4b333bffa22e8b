//! Monodepth2's per-pixel SSIM term: reflection pad 1, 3×3 means, C1 = 0.01², C2 = 0.03²,
//! returning clamp((1 − SSIM)/2, 0, 1) per pixel and channel.

use candle_core::{Result, Tensor};

use crate::ops::reflect_mean3x3;

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// (1 − SSIM(x, y))/2 per pixel, clamped to [0, 1]; x, y: [B, C, H, W] in [0, 1].
pub fn ssim_term(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    // reflect_mean3x3 = ReflectionPad2d(1) followed by AvgPool2d(3, 1), fused.
    let mu_x = reflect_mean3x3(x)?;
    let mu_y = reflect_mean3x3(y)?;
    let sigma_x = (reflect_mean3x3(&x.sqr()?)? - mu_x.sqr()?)?;
    let sigma_y = (reflect_mean3x3(&y.sqr()?)? - mu_y.sqr()?)?;
    let sigma_xy = (reflect_mean3x3(&(x * y)?)? - (&mu_x * &mu_y)?)?;
    let n = ((((&mu_x * &mu_y)? * 2.0)? + C1)? * ((sigma_xy * 2.0)? + C2)?)?;
    let d = (((mu_x.sqr()? + mu_y.sqr()?)? + C1)? * ((sigma_x + sigma_y)? + C2)?)?;
    let s = ((n / d)?.affine(-0.5, 0.5))?;
    s.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::{DType, Device};

    #[test]
    fn identical_images_give_zero() {
        let x = Tensor::rand(0f32, 1f32, (2, 3, 8, 9), &Device::Cpu).unwrap();
        let s = ssim_term(&x, &x).unwrap();
        let m = s
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(m < 1e-5, "{m}");
    }

    #[test]
    fn known_value_on_constant_images() {
        // Constant images a and b: σ = 0, so SSIM = (2ab + C1)/(a² + b² + C1)·(C2/C2).
        let dev = Device::Cpu;
        let a = Tensor::full(0.2f64, (1, 1, 4, 4), &dev).unwrap();
        let b = Tensor::full(0.6f64, (1, 1, 4, 4), &dev).unwrap();
        let want = (1.0 - (2.0 * 0.2 * 0.6 + C1) / (0.04 + 0.36 + C1)) / 2.0;
        let got: Vec<f64> = ssim_term(&a, &b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(
            got.iter().all(|v| (v - want).abs() < 1e-12),
            "{want} vs {got:?}"
        );
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f64, 1f64, (1, 2, 5, 6), &dev).unwrap();
        let y = Tensor::rand(0f64, 1f64, (1, 2, 5, 6), &dev).unwrap();
        let rep = check_gradient(|xs| ssim_term(&xs[0], &xs[1]), &[x, y], 1e-6, 1e-4).unwrap();
        assert!(rep.passed(), "{rep}");
        let _ = DType::F64;
    }
}
