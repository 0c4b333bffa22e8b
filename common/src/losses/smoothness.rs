//! Edge-aware smoothness of mean-normalised disparity (Monodepth2's get_smooth_loss).

use candle_core::{Result, Tensor, D};

/// disp: [B, 1, h, w] at its native scale; img: [B, 3, h, w] (un-augmented, same scale).
/// The disparity is first divided by its per-image mean (+1e-7).
pub fn edge_aware_smoothness(disp: &Tensor, img: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = disp.dims4()?;
    let mean = disp.mean_keepdim(D::Minus1)?.mean_keepdim(D::Minus2)?;
    let d = disp.broadcast_div(&(mean + 1e-7)?)?;
    let gx = (d.narrow(3, 0, w - 1)? - d.narrow(3, 1, w - 1)?)?.abs()?;
    let gy = (d.narrow(2, 0, h - 1)? - d.narrow(2, 1, h - 1)?)?.abs()?;
    let ix = (img.narrow(3, 0, w - 1)? - img.narrow(3, 1, w - 1)?)?
        .abs()?
        .mean_keepdim(1)?;
    let iy = (img.narrow(2, 0, h - 1)? - img.narrow(2, 1, h - 1)?)?
        .abs()?
        .mean_keepdim(1)?;
    let sx = (gx * ix.neg()?.exp()?)?.mean_all()?;
    let sy = (gy * iy.neg()?.exp()?)?.mean_all()?;
    sx + sy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn hand_computed_value() {
        // disp row [1, 3] (mean 2 → [0.5, 1.5]), one row so gy is empty-free: use 2 rows of the same.
        // gx = |0.5 − 1.5| = 1 on both rows; gy = 0. Image: constant 0 → exp(0) = 1. Loss = 1 + 0.
        let dev = Device::Cpu;
        let disp = Tensor::new(&[[[[1.0f64, 3.0], [1.0, 3.0]]]], &dev).unwrap();
        let img = Tensor::zeros((1, 3, 2, 2), candle_core::DType::F64, &dev).unwrap();
        let v = edge_aware_smoothness(&disp, &img)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((v - 1.0).abs() < 1e-6, "{v}");
        // An image edge of 1 between the columns on every channel damps gx by exp(−1).
        let img = Tensor::new(&[[[[0.0f64, 1.0], [0.0, 1.0]]; 3]], &dev).unwrap();
        let v = edge_aware_smoothness(&disp, &img)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((v - (-1.0f64).exp()).abs() < 1e-6, "{v}");
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let d = Tensor::rand(0.1f64, 1f64, (2, 1, 4, 5), &dev).unwrap();
        let i = Tensor::rand(0f64, 1f64, (2, 3, 4, 5), &dev).unwrap();
        let rep = check_gradient(|xs| edge_aware_smoothness(&xs[0], &i), &[d], 1e-6, 1e-4).unwrap();
        assert!(rep.passed(), "{rep}");
    }
}
