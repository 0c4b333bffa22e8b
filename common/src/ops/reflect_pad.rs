//! Reflection padding of the last two dimensions (PyTorch `nn.ReflectionPad2d(pad)`): the border
//! pixel is not repeated, so `[a b c d]` padded by 2 is `[c b a b c d c b]`.

use super::OpsError;
use candle_core::{Result, Tensor};

/// Pads the last two dimensions of `x` (rank ≥ 2, e.g. `[B, C, H, W]`) by `pad` on every side with
/// reflection. Needs `pad < H` and `pad < W`. Built from `narrow` + `cat`, so differentiable.
pub fn reflect_pad2d(x: &Tensor, pad: usize) -> Result<Tensor> {
    let rank = x.rank();
    if rank < 2 {
        Err(OpsError::Shape {
            op: "reflect_pad2d",
            what: "input",
            got: x.dims().to_vec(),
            expected: "rank >= 2 ([..., H, W])".into(),
        })?
    }
    if pad == 0 {
        return Ok(x.clone());
    }
    let padded_w = reflect_dim(x, rank - 1, pad)?;
    reflect_dim(&padded_w, rank - 2, pad)
}

fn reflect_dim(x: &Tensor, dim: usize, pad: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    if pad >= n {
        Err(OpsError::Size {
            op: "reflect_pad2d",
            detail: format!(
                "padding {pad} needs dimension {dim} larger than {pad}, got {n} (shape {:?})",
                x.dims()
            ),
        })?
    }
    let mut parts = Vec::with_capacity(2 * pad + 1);
    for i in (1..=pad).rev() {
        parts.push(x.narrow(dim, i, 1)?);
    }
    parts.push(x.clone());
    for i in 1..=pad {
        parts.push(x.narrow(dim, n - 1 - i, 1)?);
    }
    Tensor::cat(&parts, dim)
}
