//! CPU kernels of the fused photometric error `pe = Σ_c [α·s_c + (1 − α)·|y_c − x_c|] / C` with
//! `s = clamp((1 − SSIM(x, y))/2, 0, 1)` (Monodepth2: 3×3 reflect-padded means, C1 = 0.01², C2 = 0.03²),
//! `x` the prediction and `y` the target, and its backward.

use super::cpu_kernel::Real;
use super::out_buffer::zeros;
use super::reflect_mean_cpu::{mean_plane, mean_plane_adjoint};
use rayon::prelude::*;

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// Images `[b, c, h, w]` (h, w ≥ 2); the error is `[b, 1, h, w]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PhotoDims {
    pub b: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

/// The five local means of one plane pair.
struct Moments<T> {
    mx: Vec<T>,
    my: Vec<T>,
    qx: Vec<T>,
    qy: Vec<T>,
    qxy: Vec<T>,
}

fn moments<T: Real>(x: &[T], y: &[T], h: usize, w: usize, t: &mut [T]) -> Moments<T> {
    let n = h * w;
    let mean = |src: &[T], t: &mut [T]| {
        let mut out = vec![T::ZERO; n];
        mean_plane(src, &mut out, t, h, w);
        out
    };
    let sq = |a: &[T], b: &[T]| a.iter().zip(b).map(|(&u, &v)| u * v).collect::<Vec<T>>();
    Moments {
        mx: mean(x, t),
        my: mean(y, t),
        qx: mean(&sq(x, x), t),
        qy: mean(&sq(y, y), t),
        qxy: mean(&sq(x, y), t),
    }
}

/// Per pixel: (A1, A2, B1, B2) in f64.
#[inline]
fn terms(mx: f64, my: f64, qx: f64, qy: f64, qxy: f64) -> (f64, f64, f64, f64) {
    (
        2.0 * mx * my + C1,
        2.0 * (qxy - mx * my) + C2,
        mx * mx + my * my + C1,
        (qx - mx * mx) + (qy - my * my) + C2,
    )
}

/// Forward: the per-pixel error `[b, 1, h, w]`.
///
/// With the local means `mx, my, qx = M(x²), qy = M(y²), qxy = M(xy)`: `A1 = 2·mx·my + C1`,
/// `A2 = 2(qxy − mx·my) + C2`, `B1 = mx² + my² + C1`, `B2 = qx − mx² + qy − my² + C2`, `SSIM = N/D` with
/// `N = A1·A2`, `D = B1·B2`. The backward takes `∂SSIM/∂(mx, my, qx, qy, qxy)` per pixel as
/// `(∂N − SSIM·∂D)/D` and sends each through the adjoint of the mean; the L1 term's derivative w.r.t. `x`
/// is `−sign(y − x)` with `sign(0) = 1` (candle's `abs`). One rayon task per (image, channel) plane.
pub(crate) fn forward<T: Real>(x: &[T], y: &[T], d: PhotoDims, alpha: f64) -> Vec<T> {
    let n = d.h * d.w;
    let per_c = 1.0 / d.c as f64;
    // Each plane's contribution, then the sum over channels.
    let parts: Vec<Vec<f64>> = x
        .par_chunks(n)
        .zip(y.par_chunks(n))
        .map(|(xp, yp)| {
            let mut t = vec![T::ZERO; n];
            let m = moments(xp, yp, d.h, d.w, &mut t);
            (0..n)
                .map(|i| {
                    let f = |v: &Vec<T>| v[i].to_f64();
                    let (a1, a2, b1, b2) = terms(f(&m.mx), f(&m.my), f(&m.qx), f(&m.qy), f(&m.qxy));
                    let s = ((1.0 - a1 * a2 / (b1 * b2)) / 2.0).clamp(0.0, 1.0);
                    let l1 = (yp[i].to_f64() - xp[i].to_f64()).abs();
                    (alpha * s + (1.0 - alpha) * l1) * per_c
                })
                .collect()
        })
        .collect();
    let mut out = zeros(d.b * n);
    out.par_chunks_mut(n).enumerate().for_each(|(b, o)| {
        for (i, v) in o.iter_mut().enumerate() {
            *v = T::from_f64((0..d.c).map(|c| parts[b * d.c + c][i]).sum());
        }
    });
    out
}

/// Backward: `(dx, dy)` from the error's gradient `g` `[b, 1, h, w]`; `dy` only when `need_y`.
pub(crate) fn backward<T: Real>(
    x: &[T],
    y: &[T],
    g: &[T],
    d: PhotoDims,
    alpha: f64,
    need_y: bool,
) -> (Vec<T>, Option<Vec<T>>) {
    let n = d.h * d.w;
    let per_c = 1.0 / d.c as f64;
    let mut dx = zeros(x.len());
    let mut dy = zeros(if need_y { y.len() } else { 0 });
    let mut dy_planes: Vec<Option<&mut [T]>> = if need_y {
        dy.chunks_mut(n).map(Some).collect()
    } else {
        (0..d.b * d.c).map(|_| None).collect()
    };
    dx.par_chunks_mut(n)
        .zip(dy_planes.par_iter_mut())
        .enumerate()
        .for_each(|(plane, (dxp, dyp))| {
            let (xp, yp) = (
                &x[plane * n..(plane + 1) * n],
                &y[plane * n..(plane + 1) * n],
            );
            let gp = &g[(plane / d.c) * n..(plane / d.c + 1) * n];
            let mut t = vec![T::ZERO; n];
            let m = moments(xp, yp, d.h, d.w, &mut t);
            // Gradients on the five local means.
            let (mut g_mx, mut g_my, mut g_q, mut g_qxy) = (
                vec![T::ZERO; n],
                vec![T::ZERO; n],
                vec![T::ZERO; n],
                vec![T::ZERO; n],
            );
            for i in 0..n {
                let f = |v: &Vec<T>| v[i].to_f64();
                let (mx, my) = (f(&m.mx), f(&m.my));
                let (a1, a2, b1, b2) = terms(mx, my, f(&m.qx), f(&m.qy), f(&m.qxy));
                let (num, den) = (a1 * a2, b1 * b2);
                let ssim = num / den;
                let s_raw = (1.0 - ssim) / 2.0;
                if !(s_raw > 0.0 && s_raw < 1.0) {
                    continue;
                }
                // dL/dSSIM
                let gs = gp[i].to_f64() * alpha * per_c * -0.5;
                let k = gs / den;
                let dn_mx = 2.0 * my * a2 - 2.0 * my * a1;
                let dd_mx = 2.0 * mx * b2 - 2.0 * mx * b1;
                let dn_my = 2.0 * mx * a2 - 2.0 * mx * a1;
                let dd_my = 2.0 * my * b2 - 2.0 * my * b1;
                g_mx[i] = T::from_f64(k * (dn_mx - ssim * dd_mx));
                g_my[i] = T::from_f64(k * (dn_my - ssim * dd_my));
                g_q[i] = T::from_f64(-k * ssim * b1);
                g_qxy[i] = T::from_f64(k * 2.0 * a1);
            }
            let adj = |src: &[T], t: &mut [T]| {
                let mut out = vec![T::ZERO; n];
                mean_plane_adjoint(src, &mut out, t, d.h, d.w);
                out
            };
            let (a_mx, a_q, a_qxy) = (adj(&g_mx, &mut t), adj(&g_q, &mut t), adj(&g_qxy, &mut t));
            let l1 = T::from_f64((1.0 - alpha) * per_c);
            let two = T::from_f64(2.0);
            for i in 0..n {
                // d|y − x|/dx = −sign(y − x), sign(0) = 1.
                let sgn = if yp[i] - xp[i] >= T::ZERO {
                    T::ONE
                } else {
                    T::ZERO - T::ONE
                };
                dxp[i] = a_mx[i] + two * xp[i] * a_q[i] + yp[i] * a_qxy[i] - gp[i] * l1 * sgn;
            }
            if let Some(dyp) = dyp.as_deref_mut() {
                let a_my = adj(&g_my, &mut t);
                for i in 0..n {
                    let sgn = if yp[i] - xp[i] >= T::ZERO {
                        T::ONE
                    } else {
                        T::ZERO - T::ONE
                    };
                    dyp[i] = a_my[i] + two * yp[i] * a_q[i] + xp[i] * a_qxy[i] + gp[i] * l1 * sgn;
                }
            }
        });
    drop(dy_planes);
    (dx, need_y.then_some(dy))
}
