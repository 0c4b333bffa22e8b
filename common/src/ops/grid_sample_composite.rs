//! Bilinear border sampling built only from differentiable candle ops (comparisons, `where_cond`,
//! `floor`, `gather`, arithmetic). Same function and border conventions as the CPU custom op
//! (see `grid_sample_cpu`), several times slower: it is the custom op's test oracle and the
//! implementation used on devices without a kernel.

use super::grid_sample::check_inputs;
use candle_core::{DType, Result, Tensor};

/// One axis of the sampling: the clamped coordinate's fractional weight (differentiable, zero
/// gradient where the coordinate was outside `[0, n-1]`) and the left tap index (as a float,
/// no gradient).
fn axis(x: &Tensor, n: usize) -> Result<(Tensor, Tensor)> {
    let max = (n - 1) as f64;
    let low = x.zeros_like()?;
    let high = (&low + max)?;
    // Strict comparisons: a coordinate exactly on the border keeps its gradient. NaN stays NaN.
    let clamped = x
        .lt(0.0)?
        .where_cond(&low, &x.gt(max)?.where_cond(&high, x)?)?;
    let left = clamped
        .detach()
        .floor()?
        .clamp(0.0, n.saturating_sub(2) as f64)?;
    let weight = (&clamped - &left)?;
    Ok((weight, left))
}

/// Samples `img` `[B, C, H, W]` at pixel coordinates `pix` `[B, Ho, Wo, 2]` (`u` = column,
/// `v` = row), clamped to the border; returns `[B, C, Ho, Wo]`. See
/// [`sample_bilinear`](super::sample_bilinear) for the semantics.
pub fn sample_bilinear_composite(img: &Tensor, pix: &Tensor) -> Result<Tensor> {
    check_inputs(img, pix)?;
    let (b, c, h, w) = img.dims4()?;
    let (_, ho, wo, _) = pix.dims4()?;
    let n = ho * wo;
    let pix = pix.reshape((b, n, 2))?;
    let u = pix.narrow(2, 0, 1)?.squeeze(2)?;
    let v = pix.narrow(2, 1, 1)?.squeeze(2)?;
    let (ax, u0) = axis(&u, w)?;
    let (ay, v0) = axis(&v, h)?;

    // Flat indices of the four taps, [B, 4n], as u32 for gather.
    let step_u = if w > 1 { 1.0 } else { 0.0 };
    let step_v = if h > 1 { w as f64 } else { 0.0 };
    // In f64 so that the flat index is exact for any image size.
    let top_left = ((v0.to_dtype(DType::F64)? * w as f64)? + u0.to_dtype(DType::F64)?)?;
    let taps = Tensor::cat(
        &[
            top_left.clone(),
            (&top_left + step_u)?,
            (&top_left + step_v)?,
            (&top_left + (step_u + step_v))?,
        ],
        1,
    )?
    .to_dtype(DType::U32)?;
    let taps = taps
        .unsqueeze(1)?
        .broadcast_as((b, c, 4 * n))?
        .contiguous()?;
    let values = img.reshape((b, c, h * w))?.gather(&taps, 2)?;
    let corner = |k: usize| values.narrow(2, k * n, n);
    let (i00, i01, i10, i11) = (corner(0)?, corner(1)?, corner(2)?, corner(3)?);

    // Convex combinations, exact at integer coordinates (as the custom op).
    let (ax, ay) = (ax.unsqueeze(1)?, ay.unsqueeze(1)?);
    let (bx, by) = (ax.affine(-1.0, 1.0)?, ay.affine(-1.0, 1.0)?);
    let top = (i00.broadcast_mul(&bx)? + i01.broadcast_mul(&ax)?)?;
    let bottom = (i10.broadcast_mul(&bx)? + i11.broadcast_mul(&ax)?)?;
    let out = (top.broadcast_mul(&by)? + bottom.broadcast_mul(&ay)?)?;
    out.reshape((b, c, ho, wo))
}
