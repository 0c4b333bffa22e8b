//! CPU kernels of the 3×3 / stride 2 / padding 1 max-pool: the forward pass and its backward,
//! which sends each output's gradient to its window's maximum (the first one in row-major order
//! on ties, as PyTorch does; a NaN in the window is the maximum, so NaN propagates).

use super::cpu_kernel::Real;
use super::out_buffer::zeros;
use rayon::prelude::*;
use std::ops::Range;

/// Sizes: `planes` = batch × channels of `h × w` inputs, `ho × wo` outputs.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PoolDims {
    pub planes: usize,
    pub h: usize,
    pub w: usize,
    pub ho: usize,
    pub wo: usize,
}

impl PoolDims {
    pub(crate) fn new(planes: usize, h: usize, w: usize) -> Self {
        PoolDims {
            planes,
            h,
            w,
            ho: (h - 1) / 2 + 1,
            wo: (w - 1) / 2 + 1,
        }
    }
}

/// Input rows (or columns) of output row `i`'s window, the −∞ padding left out.
#[inline(always)]
fn window(i: usize, n: usize) -> Range<usize> {
    (2 * i).saturating_sub(1)..(2 * i + 2).min(n)
}

/// Whether `v` replaces the running maximum `best` when scanning in order: strictly greater (so
/// the first maximum is kept on ties), or NaN (so NaN propagates). Written to compile to selects.
#[inline(always)]
fn replaces<T: Real>(v: T, best: T) -> bool {
    #[allow(clippy::eq_op)] // v != v: the NaN test without a float trait
    let nan = v != v;
    (v > best) | nan
}

/// The maximum (first on ties, NaN wins) of `row[lo..hi]` and its index.
#[inline(always)]
fn max_in<T: Real>(row: &[T], lo: usize, hi: usize) -> (T, usize) {
    let (mut best, mut at) = (row[lo], lo);
    for (k, &v) in row.iter().enumerate().take(hi).skip(lo + 1) {
        let take = replaces(v, best);
        best = if take { v } else { best };
        at = if take { k } else { at };
    }
    (best, at)
}

/// Separable pass 1: for each input row and output column, the maximum over the window's
/// columns and its column index (first on ties). `vals`, `cols`: `[h, wo]`. Interior windows
/// (three columns) are unrolled so that neighbouring outputs do not wait on each other.
fn row_maxima<T: Real>(plane: &[T], d: PoolDims, vals: &mut [T], cols: &mut [u32]) {
    // Outputs 1..interior_end have all three columns inside the row.
    let interior_end = (d.w / 2).max(1).min(d.wo);
    for ((row, vrow), crow) in plane
        .chunks_exact(d.w)
        .zip(vals.chunks_exact_mut(d.wo))
        .zip(cols.chunks_exact_mut(d.wo))
    {
        for j in (0..1).chain(interior_end..d.wo) {
            let win = window(j, d.w);
            let (v, at) = max_in(row, win.start, win.end);
            vrow[j] = v;
            crow[j] = at as u32;
        }
        for j in 1..interior_end {
            let k = 2 * j - 1;
            let (a, b, c) = (row[k], row[k + 1], row[k + 2]);
            let take_b = replaces(b, a);
            let (m, at) = if take_b { (b, k + 1) } else { (a, k) };
            let take_c = replaces(c, m);
            vrow[j] = if take_c { c } else { m };
            crow[j] = if take_c { k + 2 } else { at } as u32;
        }
    }
}

/// Forward: `x` `[planes, h, w]` to `[planes, ho, wo]`.
pub(crate) fn forward<T: Real>(x: &[T], d: PoolDims) -> Vec<T> {
    let (hw, howo) = (d.h * d.w, d.ho * d.wo);
    let mut out = zeros(d.planes * howo);
    out.par_chunks_mut(howo)
        .zip(x.par_chunks(hw))
        .for_each_init(
            || (vec![T::ZERO; d.h * d.wo], vec![0u32; d.h * d.wo]),
            |(vals, cols), (o, plane)| {
                row_maxima(plane, d, vals, cols);
                for (i, orow) in o.chunks_exact_mut(d.wo).enumerate() {
                    let win = window(i, d.h);
                    orow.copy_from_slice(&vals[win.start * d.wo..(win.start + 1) * d.wo]);
                    for r in win.start + 1..win.end {
                        for (best, &v) in orow.iter_mut().zip(&vals[r * d.wo..(r + 1) * d.wo]) {
                            *best = if replaces(v, *best) { v } else { *best };
                        }
                    }
                }
            },
        );
    out
}

/// Backward: the input gradient `[planes, h, w]` from the input and the output gradient; each
/// output's gradient goes to the first maximum of its window in row-major order.
pub(crate) fn backward<T: Real>(x: &[T], grad_out: &[T], d: PoolDims) -> Vec<T> {
    let (hw, howo) = (d.h * d.w, d.ho * d.wo);
    let mut grad = zeros(d.planes * hw);
    grad.par_chunks_mut(hw)
        .zip(x.par_chunks(hw))
        .zip(grad_out.par_chunks(howo))
        .for_each_init(
            || (vec![T::ZERO; d.h * d.wo], vec![0u32; d.h * d.wo]),
            |(vals, cols), ((g, plane), go)| {
                row_maxima(plane, d, vals, cols);
                for i in 0..d.ho {
                    let win = window(i, d.h);
                    for j in 0..d.wo {
                        // The first row holding the window maximum, then its first column.
                        let (mut best, mut row) = (vals[win.start * d.wo + j], win.start);
                        for r in win.start + 1..win.end {
                            let v = vals[r * d.wo + j];
                            let take = replaces(v, best);
                            best = if take { v } else { best };
                            row = if take { r } else { row };
                        }
                        let col = cols[row * d.wo + j] as usize;
                        g[row * d.w + col] += go[i * d.wo + j];
                    }
                }
            },
        );
    grad
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_leave_out_the_padding() {
        assert_eq!(window(0, 5), 0..2);
        assert_eq!(window(1, 5), 1..4);
        assert_eq!(window(2, 5), 3..5);
        assert_eq!(window(2, 6), 3..6);
        assert_eq!(window(0, 1), 0..1);
    }

    /// The unrolled interior agrees with the generic window scan, for all small widths.
    #[test]
    fn row_maxima_interior_matches_generic_scan() {
        for w in 1..9 {
            let d = PoolDims::new(1, 1, w);
            let row: Vec<f64> = (0..w).map(|k| ((k * 7 + 3) % 5) as f64).collect();
            let (mut vals, mut cols) = (vec![0.0; d.wo], vec![0u32; d.wo]);
            row_maxima(&row, d, &mut vals, &mut cols);
            for j in 0..d.wo {
                let win = window(j, w);
                let (v, at) = max_in(&row, win.start, win.end);
                assert_eq!((vals[j], cols[j] as usize), (v, at), "w = {w}, j = {j}");
            }
        }
    }

    #[test]
    fn nan_replaces_and_ties_do_not() {
        assert!(replaces(f64::NAN, 1.0));
        assert!(!replaces(1.0, 1.0));
        assert!(replaces(2.0, 1.0));
        assert!(!replaces(1.0, f64::NAN));
    }
}
