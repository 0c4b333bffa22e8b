//! CPU kernels of the decoder's nearest ×2 upsampling concatenated with a skip connection: the forward
//! (each input pixel to a 2×2 block, skip planes copied after the upsampled ones) and its adjoint (2×2
//! block sums, skip planes copied back). One rayon task per output plane.

use super::cpu_kernel::Real;
use super::out_buffer::{filled, unfilled, write_slice, zeros};
use rayon::prelude::*;

/// `x` `[b, c, h, w]`, skip `[b, cs, 2h, 2w]` (cs = 0 without one).
#[derive(Clone, Copy, Debug)]
pub(crate) struct UpDims {
    pub b: usize,
    pub c: usize,
    pub cs: usize,
    pub h: usize,
    pub w: usize,
}

impl UpDims {
    fn out_plane(&self) -> usize {
        4 * self.h * self.w
    }
}

/// Forward: `[b, c + cs, 2h, 2w]`.
pub(crate) fn forward<T: Real>(x: &[T], skip: &[T], d: UpDims) -> Vec<T> {
    let (ct, op, ip) = (d.c + d.cs, d.out_plane(), d.h * d.w);
    if op == 0 {
        return Vec::new();
    }
    let mut out = unfilled(d.b * ct * op);
    out.par_chunks_mut(op).enumerate().for_each(|(plane, o)| {
        let (b, ch) = (plane / ct, plane % ct);
        if ch >= d.c {
            let s = (b * d.cs + ch - d.c) * op;
            write_slice(o, &skip[s..s + op]);
            return;
        }
        let src = &x[(b * d.c + ch) * ip..(b * d.c + ch + 1) * ip];
        // `op = 4·h·w`: the h input rows fill the plane's 2h rows of 2w.
        for (rows, line) in o.chunks_exact_mut(4 * d.w).zip(src.chunks_exact(d.w)) {
            let (top, bottom) = rows.split_at_mut(2 * d.w);
            for ((t, b), &v) in top
                .chunks_exact_mut(2)
                .zip(bottom.chunks_exact_mut(2))
                .zip(line)
            {
                for o in t.iter_mut().chain(b) {
                    o.write(v);
                }
            }
        }
    });
    // SAFETY: every plane was written whole: a skip plane by one copy of `op` elements, an
    // upsampled one by its h pairs of rows, each of whose 2·w pairs of pixels got its input value.
    unsafe { filled(out) }
}

/// Backward: the gradients of `x` (2×2 block sums of its planes) and of the skip (its planes).
pub(crate) fn backward<T: Real>(grad: &[T], d: UpDims) -> (Vec<T>, Vec<T>) {
    let (ct, op, ip) = (d.c + d.cs, d.out_plane(), d.h * d.w);
    let mut dx = zeros(d.b * d.c * ip);
    let mut dskip = zeros(d.b * d.cs * op);
    if op == 0 {
        return (dx, dskip);
    }
    let g_plane = |b: usize, ch: usize| &grad[(b * ct + ch) * op..(b * ct + ch + 1) * op];
    dx.par_chunks_mut(ip).enumerate().for_each(|(plane, o)| {
        let g = g_plane(plane / d.c, plane % d.c);
        for (line, rows) in o.chunks_exact_mut(d.w).zip(g.chunks_exact(4 * d.w)) {
            let (top, bottom) = rows.split_at(2 * d.w);
            for ((v, t), bt) in line
                .iter_mut()
                .zip(top.chunks_exact(2))
                .zip(bottom.chunks_exact(2))
            {
                *v = (t[0] + t[1]) + (bt[0] + bt[1]);
            }
        }
    });
    if d.cs > 0 {
        dskip.par_chunks_mut(op).enumerate().for_each(|(plane, o)| {
            o.copy_from_slice(g_plane(plane / d.cs, d.c + plane % d.cs));
        });
    }
    (dx, dskip)
}
