//! The 3×3 stride-1 mean without padding (PyTorch `nn.AvgPool2d(3, 1)`), the local mean of SSIM
//! (applied after a 1-pixel reflection pad, so the output keeps the image size).

use super::OpsError;
use candle_core::{Result, Tensor};

/// Mean over each 3×3 window of the last two dimensions of `x` (`[..., H, W]` to
/// `[..., H-2, W-2]`). Separable: a sum of 3 shifted row `narrow`s, then of 3 column `narrow`s,
/// divided by 9 — the same value and gradient as summing the 9 shifted windows, with half the
/// additions. Differentiable (candle's `avg_pool2d` has no backward).
pub fn box_filter3x3(x: &Tensor) -> Result<Tensor> {
    let rank = x.rank();
    let too_small = rank < 2 || x.dims()[rank - 2] < 3 || x.dims()[rank - 1] < 3;
    if too_small {
        Err(OpsError::Shape {
            op: "box_filter3x3",
            what: "input",
            got: x.dims().to_vec(),
            expected: "[..., H, W] with H >= 3 and W >= 3".into(),
        })?
    }
    let rows = sum3(x, rank - 2)?;
    let both = sum3(&rows, rank - 1)?;
    both / 9.0
}

/// out[i] = x[i] + x[i+1] + x[i+2] along `dim`.
fn sum3(x: &Tensor, dim: usize) -> Result<Tensor> {
    let n = x.dim(dim)? - 2;
    let a = x.narrow(dim, 0, n)?;
    let b = x.narrow(dim, 1, n)?;
    let c = x.narrow(dim, 2, n)?;
    (a + b)? + c
}
