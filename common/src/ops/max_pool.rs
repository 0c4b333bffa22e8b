//! torchvision ResNet's stem max-pool: `nn.MaxPool2d(kernel_size=3, stride=2, padding=1)`,
//! padding with −∞. candle's `max_pool2d` has no backward here (and a wrong one where
//! kernel == stride), so the pool is the maximum over strided views, whose gradient candle knows.

use super::OpsError;
use candle_core::{Result, Tensor};

/// 3×3 / stride 2 / padding 1 max-pool of `x` `[B, C, H, W]`, giving
/// `[B, C, ⌊(H−1)/2⌋+1, ⌊(W−1)/2⌋+1]`. Separable: the maximum over the 3 strided row views, then
/// over 3 strided column views of that (the same value as over the 9 views of the window). The
/// gradient goes to the window's maximum; where several elements tie, `maximum` shares it among
/// them (the total is kept), where PyTorch gives it all to the first.
pub fn max_pool3x3_s2(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = match x.dims() {
        &[b, c, h, w] if h > 0 && w > 0 => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: "max_pool3x3_s2",
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W] with H, W > 0".into(),
        })?,
    };
    let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
    // Pad to (2·ho + 2) × (2·wo + 2): one −∞ row/column before, the rest after.
    let x = pad_neg_inf(x, 2, 1, 2 * ho + 1 - h)?;
    let x = pad_neg_inf(&x, 3, 1, 2 * wo + 1 - w)?;
    // Row r = 2i + p of the padded input is [i, p] of this view; window row dy of output i is
    // row 2i + dy: dy = 0 → (i, 0), dy = 1 → (i, 1), dy = 2 → (i + 1, 0).
    let x = x.reshape((b, c, ho + 1, 2, 2 * wo + 2))?;
    let rows = |dy: usize| x.narrow(2, dy / 2, ho)?.narrow(3, dy % 2, 1);
    let row_max = rows(0)?.maximum(&rows(1)?)?.maximum(&rows(2)?)?;
    let row_max = row_max.reshape((b, c, ho, wo + 1, 2))?;
    let cols = |dx: usize| row_max.narrow(3, dx / 2, wo)?.narrow(4, dx % 2, 1);
    let out = cols(0)?.maximum(&cols(1)?)?.maximum(&cols(2)?)?;
    out.reshape((b, c, ho, wo))
}

/// Concatenates `before` and `after` slices of −∞ around `x` along `dim`.
fn pad_neg_inf(x: &Tensor, dim: usize, before: usize, after: usize) -> Result<Tensor> {
    let fill = |n: usize| -> Result<Tensor> {
        let mut dims = x.dims().to_vec();
        dims[dim] = n;
        Tensor::full(f64::NEG_INFINITY, dims, x.device())?.to_dtype(x.dtype())
    };
    let mut parts = Vec::with_capacity(3);
    if before > 0 {
        parts.push(fill(before)?);
    }
    parts.push(x.clone());
    if after > 0 {
        parts.push(fill(after)?);
    }
    Tensor::cat(&parts, dim)
}
