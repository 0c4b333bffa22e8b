//! CPU kernels of 2-D batch normalisation (optionally followed by ReLU): per-channel statistics
//! over batch and pixels, the normalisation as one affine map per channel, and its backward.

use super::cpu_kernel::Real;
use super::out_buffer::{filled, unfilled, zeros};
use rayon::prelude::*;

/// `[b, c, hw]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct NormDims {
    pub b: usize,
    pub c: usize,
    pub hw: usize,
}

impl NormDims {
    fn count(&self) -> usize {
        self.b * self.hw
    }
}

/// The planes of channel `ch` in a `[b, c, hw]` buffer.
fn planes<T>(x: &[T], d: NormDims, ch: usize) -> impl Iterator<Item = &[T]> {
    (0..d.b).map(move |b| &x[(b * d.c + ch) * d.hw..(b * d.c + ch + 1) * d.hw])
}

/// Per-channel mean and biased variance (two passes, f64).
pub(crate) fn channel_stats<T: Real>(x: &[T], d: NormDims) -> (Vec<f64>, Vec<f64>) {
    let n = d.count() as f64;
    (0..d.c)
        .into_par_iter()
        .map(|ch| {
            let mut s = 0.0;
            for p in planes(x, d, ch) {
                s += p.iter().map(|v| v.to_f64()).sum::<f64>();
            }
            let mean = s / n;
            let mut q = 0.0;
            for p in planes(x, d, ch) {
                q += p
                    .iter()
                    .map(|v| {
                        let e = v.to_f64() - mean;
                        e * e
                    })
                    .sum::<f64>();
            }
            (mean, q / n)
        })
        .unzip()
}

/// Per channel: scale `γ·r` and shift `β − μ·γ·r`, so that `y = x·scale + shift`.
fn affine<T: Real>(mean: &[f64], inv_std: &[f64], gamma: &[T], beta: &[T]) -> Vec<(T, T)> {
    mean.iter()
        .zip(inv_std)
        .zip(gamma.iter().zip(beta))
        .map(|((&m, &r), (&g, &b))| {
            let a = g.to_f64() * r;
            (T::from_f64(a), T::from_f64(b.to_f64() - m * a))
        })
        .collect()
}

/// Forward: `y = γ·(x − μ)·r + β`, then ReLU with `relu`.
///
/// With `x̂ = (x − μ)·r`, `r = 1/√(σ² + ε)` and `y = γ·x̂ + β` (then ReLU), the backward with
/// batch statistics is `dx = γ·r·(g − mean(g) − x̂·mean(g·x̂))`, `dγ = Σ g·x̂`, `dβ = Σ g`, where
/// `g` is the output gradient masked by `y > 0` under ReLU; with fixed (running) statistics it
/// is `dx = γ·r·g`. Sums are accumulated in f64. One rayon task per channel.
pub(crate) fn forward<T: Real>(
    x: &[T],
    d: NormDims,
    mean: &[f64],
    inv_std: &[f64],
    gamma: &[T],
    beta: &[T],
    relu: bool,
) -> Vec<T> {
    let coef = affine(mean, inv_std, gamma, beta);
    if d.hw == 0 {
        return vec![T::ZERO; x.len()];
    }
    let mut y = unfilled(x.len());
    y.par_chunks_mut(d.hw)
        .zip(x.par_chunks(d.hw))
        .enumerate()
        .for_each(|(plane, (yp, xp))| {
            let (a, b) = coef[plane % d.c];
            assert_eq!(yp.len(), xp.len());
            for (o, &v) in yp.iter_mut().zip(xp) {
                let t = v * a + b;
                o.write(if !relu || t > T::ZERO { t } else { T::ZERO });
            }
        });
    // SAFETY: `y` and `x` have the same length, and every element of each plane was written.
    unsafe { filled(y) }
}

/// Gradients `(dx, dγ, dβ)`; `y` is the forward output (for the ReLU mask), `batch_stats`
/// whether μ and σ² were those of this batch (train mode) or constants.
#[allow(clippy::too_many_arguments)]
pub(crate) fn backward<T: Real>(
    x: &[T],
    y: &[T],
    grad: &[T],
    d: NormDims,
    mean: &[f64],
    inv_std: &[f64],
    gamma: &[T],
    relu: bool,
    batch_stats: bool,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let n = d.count() as f64;
    let masked = |yv: T, g: T| -> f64 {
        if !relu || yv > T::ZERO {
            g.to_f64()
        } else {
            0.0
        }
    };
    // Per channel Σ g and Σ g·x̂.
    let sums: Vec<(f64, f64)> = (0..d.c)
        .into_par_iter()
        .map(|ch| {
            let (m, r) = (mean[ch], inv_std[ch]);
            let (mut sg, mut sgx) = (0.0, 0.0);
            for ((xp, yp), gp) in planes(x, d, ch)
                .zip(planes(y, d, ch))
                .zip(planes(grad, d, ch))
            {
                for ((&xv, &yv), &g) in xp.iter().zip(yp).zip(gp) {
                    let g = masked(yv, g);
                    sg += g;
                    sgx += g * (xv.to_f64() - m) * r;
                }
            }
            (sg, sgx)
        })
        .collect();
    let mut dx = zeros(x.len());
    if d.hw > 0 {
        dx.par_chunks_mut(d.hw)
            .enumerate()
            .for_each(|(plane, dxp)| {
                let ch = plane % d.c;
                let off = plane * d.hw;
                let (m, r) = (mean[ch], inv_std[ch]);
                let a = gamma[ch].to_f64() * r;
                let (xp, yp, gp) = (
                    &x[off..off + d.hw],
                    &y[off..off + d.hw],
                    &grad[off..off + d.hw],
                );
                if batch_stats {
                    let (mg, mgx) = (sums[ch].0 / n, sums[ch].1 / n);
                    // dx = a·(g − mg − x̂·mgx) = g·a + x·k1 + k0 with x̂ = (x − m)·r.
                    let (ta, k1) = (T::from_f64(a), T::from_f64(-a * mgx * r));
                    let k0 = T::from_f64(a * (-mg + m * r * mgx));
                    for (((o, &xv), &yv), &g) in dxp.iter_mut().zip(xp).zip(yp).zip(gp) {
                        let g = if !relu || yv > T::ZERO { g } else { T::ZERO };
                        *o = g * ta + xv * k1 + k0;
                    }
                } else {
                    let ta = T::from_f64(a);
                    for ((o, &yv), &g) in dxp.iter_mut().zip(yp).zip(gp) {
                        let g = if !relu || yv > T::ZERO { g } else { T::ZERO };
                        *o = g * ta;
                    }
                }
            });
    }
    let dgamma = sums.iter().map(|s| T::from_f64(s.1)).collect();
    let dbeta = sums.iter().map(|s| T::from_f64(s.0)).collect();
    (dx, dgamma, dbeta)
}
