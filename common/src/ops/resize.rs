//! Bilinear resize with `align_corners = false` (PyTorch `F.interpolate(x, size, mode="bilinear")`,
//! also OpenCV's `INTER_LINEAR`), as `A_h · x · A_wᵀ` with constant interpolation matrices, so
//! that candle's matmul gives it a backward; and nearest-neighbour ×2 upsampling.

use super::OpsError;
use candle_core::{DType, Device, DeviceLocation, Result, Tensor};
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

/// The `[n_out, n_in]` row-major matrix that resamples a length-`n_in` signal to `n_out` samples,
/// `align_corners = false`: output `i` reads source position `s = (i + 0.5)·n_in/n_out − 0.5`
/// (clamped at 0), between `floor(s)` and the next sample (clamped at `n_in − 1`).
pub fn interpolation_matrix(n_in: usize, n_out: usize) -> Vec<f64> {
    let mut a = vec![0.0; n_out * n_in];
    if n_in == 0 {
        return a;
    }
    let scale = n_in as f64 / n_out as f64;
    for i in 0..n_out {
        let s = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        let lambda = s - i0 as f64;
        a[i * n_in + i0] += 1.0 - lambda;
        a[i * n_in + i1] += lambda;
    }
    a
}

type CacheKey = (usize, usize, bool, DType, DeviceLocation);

/// Entries kept before the cache is emptied (a training run uses a handful of sizes).
const CACHE_CAPACITY: usize = 64;

/// The interpolation matrix for `n_in → n_out` as a tensor (`[n_out, n_in]`, or its transpose),
/// built once per size, dtype and device.
fn matrix(
    n_in: usize,
    n_out: usize,
    transposed: bool,
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    static CACHE: OnceLock<Mutex<HashMap<CacheKey, Tensor>>> = OnceLock::new();
    let key = (n_in, n_out, transposed, dtype, device.location());
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(t) = cache.lock().unwrap_or_else(|p| p.into_inner()).get(&key) {
        return Ok(t.clone());
    }
    let a = Tensor::from_vec(interpolation_matrix(n_in, n_out), (n_out, n_in), device)?;
    let a = if transposed { a.t()?.contiguous()? } else { a };
    let a = a.to_dtype(dtype)?;
    let mut cache = cache.lock().unwrap_or_else(|p| p.into_inner());
    if cache.len() >= CACHE_CAPACITY {
        cache.clear();
    }
    cache.insert(key, a.clone());
    Ok(a)
}

/// Resizes `x` `[B, C, H, W]` to `[B, C, h, w]` bilinearly with `align_corners = false`.
/// Differentiable w.r.t. `x` (candle's `upsample_bilinear2d` has no backward).
pub fn resize_bilinear(x: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let (b, c, h_in, w_in) = match x.dims() {
        &[b, c, h, w] => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: "resize_bilinear",
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W]".into(),
        })?,
    };
    if h == 0 || w == 0 || h_in == 0 || w_in == 0 {
        Err(OpsError::Size {
            op: "resize_bilinear",
            detail: format!("cannot resize {h_in}x{w_in} to {h}x{w}: sizes must be non-zero"),
        })?
    }
    let mut y = x.clone();
    if w != w_in {
        let a_wt = matrix(w_in, w, true, x.dtype(), x.device())?;
        y = y
            .reshape((b * c * h_in, w_in))?
            .matmul(&a_wt)?
            .reshape((b, c, h_in, w))?;
    }
    if h != h_in {
        let a_h = matrix(h_in, h, false, x.dtype(), x.device())?;
        y = a_h
            .broadcast_left(b * c)?
            .matmul(&y.reshape((b * c, h_in, w))?)?
            .reshape((b, c, h, w))?;
    }
    Ok(y)
}

/// Nearest-neighbour ×2 upsampling of `x` `[B, C, H, W]` (the depth decoder's upsampling);
/// candle's `upsample_nearest2d` has a correct gradient, this only fixes the factor.
pub fn upsample_nearest2x(x: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    x.upsample_nearest2d(2 * h, 2 * w)
}
