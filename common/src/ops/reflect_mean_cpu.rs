//! CPU kernels of the reflection-padded 3×3 mean (`AvgPool2d(3, 1)` after `ReflectionPad2d(1)`,
//! output the size of the input): a linear map `y = V·H·x / 9`, with `H` the 3-tap horizontal sum
//! over reflected neighbours (column −1 reads column 1, column w reads column w−2) and `V` the
//! same vertically. The backward is the adjoint `x̄ = Hᵀ·Vᵀ·ȳ / 9`.

use super::cpu_kernel::Real;
use super::out_buffer::zeros;
use rayon::prelude::*;

/// Sizes: `planes` of `h × w`, both at least 2.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MeanDims {
    pub planes: usize,
    pub h: usize,
    pub w: usize,
}

/// Reflected index of `k ∈ [−1, n]` into `[0, n)`.
#[inline(always)]
fn reflect(k: isize, n: usize) -> usize {
    if k < 0 {
        1
    } else if k as usize >= n {
        n - 2
    } else {
        k as usize
    }
}

/// `t[j] = x[r(j−1)] + x[j] + x[r(j+1)]` along a row.
fn sum3_row<T: Real>(x: &[T], t: &mut [T]) {
    let n = x.len();
    t[0] = x[0] + x[1] + x[1];
    t[n - 1] = x[n - 1] + x[n - 2] + x[n - 2];
    for j in 1..n - 1 {
        t[j] = x[j - 1] + x[j] + x[j + 1];
    }
}

/// The adjoint of [`sum3_row`]: `x̄[k] = Σ_j t[j]·#{d ∈ {−1, 0, 1} : r(j+d) = k}`. Interior
/// elements get `t[k−1] + t[k] + t[k+1]`; the reflection adds `t[0]` to element 1 and `t[n−1]`
/// to element `n−2`.
fn sum3_row_adjoint<T: Real>(t: &[T], g: &mut [T]) {
    let n = t.len();
    g[0] = t[0] + t[1];
    g[n - 1] = t[n - 2] + t[n - 1];
    for k in 1..n - 1 {
        g[k] = t[k - 1] + t[k] + t[k + 1];
    }
    g[1] += t[0];
    g[n - 2] += t[n - 1];
}

/// `out = scale·(a + b + c)` elementwise over rows.
fn add3_rows<T: Real>(a: &[T], b: &[T], c: &[T], scale: T, out: &mut [T]) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o = (a + b + c) * scale;
    }
}

/// The reflect-padded 3×3 mean of one `h × w` plane into `out`; `t` is scratch of the same size.
pub(crate) fn mean_plane<T: Real>(plane: &[T], out: &mut [T], t: &mut [T], h: usize, w: usize) {
    let ninth = <T as candle_core::WithDType>::from_f64(1.0 / 9.0);
    for (tr, xr) in t.chunks_exact_mut(w).zip(plane.chunks_exact(w)) {
        sum3_row(xr, tr);
    }
    for (i, orow) in out.chunks_exact_mut(w).enumerate() {
        let (up, down) = (reflect(i as isize - 1, h), reflect(i as isize + 1, h));
        let row = |r: usize| &t[r * w..(r + 1) * w];
        add3_rows(row(up), row(i), row(down), ninth, orow);
    }
}

/// The adjoint of [`mean_plane`]: the input gradient of one plane from its output gradient `go`.
pub(crate) fn mean_plane_adjoint<T: Real>(go: &[T], g: &mut [T], t: &mut [T], h: usize, w: usize) {
    let ninth = <T as candle_core::WithDType>::from_f64(1.0 / 9.0);
    // t = Vᵀ·ȳ / 9, row by row: the row-level form of `sum3_row_adjoint`.
    let row = |r: usize| &go[r * w..(r + 1) * w];
    let zero = vec![T::ZERO; w];
    for (k, trow) in t.chunks_exact_mut(w).enumerate() {
        let above = if k >= 1 { row(k - 1) } else { &zero };
        let below = if k + 1 < h { row(k + 1) } else { &zero };
        add3_rows(above, row(k), below, ninth, trow);
    }
    for (k, extra) in [(1, 0), (h - 2, h - 1)] {
        for (tv, &gv) in t[k * w..(k + 1) * w].iter_mut().zip(row(extra)) {
            *tv += gv * ninth;
        }
    }
    // x̄ = Hᵀ·t.
    for (gr, tr) in g.chunks_exact_mut(w).zip(t.chunks_exact(w)) {
        sum3_row_adjoint(tr, gr);
    }
}

/// Forward: `x` `[planes, h, w]` to the same shape.
pub(crate) fn forward<T: Real>(x: &[T], d: MeanDims) -> Vec<T> {
    let (h, w) = (d.h, d.w);
    let mut out = zeros(d.planes * h * w);
    out.par_chunks_mut(h * w)
        .zip(x.par_chunks(h * w))
        .for_each(|(o, plane)| {
            let mut t = vec![T::ZERO; h * w];
            mean_plane(plane, o, &mut t, h, w);
        });
    out
}

/// Backward: the input gradient `[planes, h, w]` from the output gradient.
pub(crate) fn backward<T: Real>(grad_out: &[T], d: MeanDims) -> Vec<T> {
    let (h, w) = (d.h, d.w);
    let mut grad = zeros(d.planes * h * w);
    grad.par_chunks_mut(h * w)
        .zip(grad_out.par_chunks(h * w))
        .for_each(|(g, go)| {
            let mut t = vec![T::ZERO; h * w];
            mean_plane_adjoint(go, g, &mut t, h, w);
        });
    grad
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The adjoint identity ⟨H x, y⟩ = ⟨x, Hᵀ y⟩ on small rows, including n = 2 and 3.
    #[test]
    fn row_sum_adjoint_is_the_transpose() {
        for n in 2..7 {
            let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin() + 0.1).collect();
            let y: Vec<f64> = (0..n).map(|i| (i as f64 * 1.3).cos()).collect();
            let (mut hx, mut hty) = (vec![0.0; n], vec![0.0; n]);
            sum3_row(&x, &mut hx);
            sum3_row_adjoint(&y, &mut hty);
            let lhs: f64 = hx.iter().zip(&y).map(|(a, b)| a * b).sum();
            let rhs: f64 = x.iter().zip(&hty).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-12, "n = {n}: {lhs} vs {rhs}");
        }
    }

    #[test]
    fn reflect_indices() {
        assert_eq!(reflect(-1, 5), 1);
        assert_eq!(reflect(5, 5), 3);
        assert_eq!(reflect(2, 5), 2);
        assert_eq!(reflect(2, 2), 0);
    }
}
