//! CPU kernels of bilinear sampling with border padding: the forward pass and the two halves of
//! the backward pass (gradient w.r.t. the coordinates, gradient w.r.t. the image).

use super::cpu_kernel::Real;
use super::out_buffer::zeros;
use rayon::prelude::*;

/// Output rows per parallel task.
const ROWS_PER_TASK: usize = 16;

/// Sizes of one sampling problem: image `[b, c, h, w]`, coordinates `[b, ho, wo, 2]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Dims {
    pub b: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub ho: usize,
    pub wo: usize,
}

impl Dims {
    fn hw_in(&self) -> usize {
        self.h * self.w
    }
    fn hw_out(&self) -> usize {
        self.ho * self.wo
    }
}

/// One axis of a tap: left index, step to the right neighbour (0 for a 1-pixel axis), weight of
/// the right neighbour, and whether the coordinate was inside `[0, n-1]` (gradient passes).
#[inline(always)]
fn axis<T: Real>(x: T, n: usize) -> (usize, usize, T, bool) {
    let max = T::from_usize(n - 1);
    let inside = x >= T::ZERO && x <= max;
    let xc = if x < T::ZERO {
        T::ZERO
    } else if x > max {
        max
    } else {
        x
    };
    let i0 = xc
        .floor_index_nonneg()
        .clamp(0, n.saturating_sub(2) as isize) as usize;
    let step = usize::from(n > 1);
    (i0, step, xc - T::from_usize(i0), inside)
}

/// The four pixels and two weights one output sample uses.
#[derive(Clone, Copy)]
struct Tap<T> {
    base: usize,
    du: usize,
    dv: usize,
    ax: T,
    ay: T,
    inside_u: bool,
    inside_v: bool,
}

impl<T: Real> Tap<T> {
    #[inline(always)]
    fn new(u: T, v: T, d: Dims) -> Self {
        let (u0, su, ax, inside_u) = axis(u, d.w);
        let (v0, sv, ay, inside_v) = axis(v, d.h);
        Tap {
            base: v0 * d.w + u0,
            du: su,
            dv: sv * d.w,
            ax,
            ay,
            inside_u,
            inside_v,
        }
    }

    #[inline(always)]
    fn corners(&self, plane: &[T]) -> (T, T, T, T) {
        (
            plane[self.base],
            plane[self.base + self.du],
            plane[self.base + self.dv],
            plane[self.base + self.dv + self.du],
        )
    }

    #[inline(always)]
    fn interp(&self, plane: &[T]) -> T {
        // Convex-combination form: exact at integer coordinates (weights 0 and 1), so the
        // identity grid returns the image bit for bit, the last row/column included.
        let (a, b, c, d) = self.corners(plane);
        let (bx, by) = (T::ONE - self.ax, T::ONE - self.ay);
        let top = a * bx + b * self.ax;
        let bottom = c * bx + d * self.ax;
        top * by + bottom * self.ay
    }

    /// d sample / d u and d sample / d v (before the border mask).
    #[inline(always)]
    fn derivatives(&self, plane: &[T]) -> (T, T) {
        let (a, b, c, d) = self.corners(plane);
        let top_slope = b - a;
        let bottom_slope = d - c;
        let du = top_slope + self.ay * (bottom_slope - top_slope);
        let dv = (c + self.ax * bottom_slope) - (a + self.ax * top_slope);
        (du, dv)
    }

    #[inline(always)]
    fn scatter(&self, plane: &mut [T], g: T) {
        let bottom = g * self.ay;
        let top = g - bottom;
        let top_right = top * self.ax;
        let bottom_right = bottom * self.ax;
        plane[self.base] += top - top_right;
        plane[self.base + self.du] += top_right;
        plane[self.base + self.dv] += bottom - bottom_right;
        plane[self.base + self.dv + self.du] += bottom_right;
    }
}

/// Splits a `[b, c, ho·wo]` buffer into parallel tasks of `ROWS_PER_TASK` output rows of one
/// batch element, each holding that row range of all `c` channel planes (disjoint borrows).
/// Returns `(batch, first output pixel, per-channel slices)`.
fn row_tasks<T>(buf: &mut [T], d: Dims) -> Vec<(usize, usize, Vec<&mut [T]>)> {
    let hw_out = d.hw_out();
    let chunk = ROWS_PER_TASK * d.wo;
    let mut tasks = Vec::with_capacity(d.b * hw_out.div_ceil(chunk));
    for (b, buf_b) in buf.chunks_mut(d.c * hw_out).enumerate() {
        let mut channels: Vec<_> = buf_b
            .chunks_mut(hw_out)
            .map(|p| p.chunks_mut(chunk))
            .collect();
        for k0 in (0..hw_out).step_by(chunk) {
            let slices = channels
                .iter_mut()
                .map(|rows| rows.next().expect("every plane has the same row chunks"))
                .collect();
            tasks.push((b, k0, slices));
        }
    }
    tasks
}

/// Forward: `img` `[b,c,h,w]`, `pix` `[b,ho,wo,2]` (both contiguous) to `[b,c,ho,wo]`. Each tap
/// is computed once per output pixel and applied to all channels.
///
/// Semantics (shared with `grid_sample_composite`): a coordinate `u` (column, pixels) is clamped
/// to `[0, W-1]`, `v` (row) to `[0, H-1]`. The left/top tap is `i0 = min(floor(x), n-2)` (0 when
/// `n == 1`), the weight of the right/bottom tap is `x - i0`. So a coordinate exactly on the upper
/// border samples the last pixel with weight 1 and its derivative is the one-sided one from inside
/// (`I[n-1] - I[n-2]`); exactly on the lower border (0) it is `I[1] - I[0]`. Coordinates strictly
/// outside the image are clamped and get a zero gradient. At interior integer coordinates (where
/// bilinear interpolation has a kink) the derivative is the right-hand one. A NaN coordinate gives
/// a NaN sample.
pub(crate) fn forward<T: Real>(img: &[T], pix: &[T], d: Dims) -> Vec<T> {
    let (hw_in, hw_out) = (d.hw_in(), d.hw_out());
    let mut out = zeros(d.b * d.c * hw_out);
    if hw_out == 0 || d.c == 0 {
        return out;
    }
    row_tasks(&mut out, d)
        .into_par_iter()
        .for_each(|(b, k0, mut outs)| {
            let planes: Vec<&[T]> = img[b * d.c * hw_in..(b + 1) * d.c * hw_in]
                .chunks_exact(hw_in)
                .collect();
            let n = outs[0].len();
            let coords = &pix[(b * hw_out + k0) * 2..(b * hw_out + k0 + n) * 2];
            for (j, uv) in coords.chunks_exact(2).enumerate() {
                let tap = Tap::new(uv[0], uv[1], d);
                for (o, plane) in outs.iter_mut().zip(&planes) {
                    o[j] = tap.interp(plane);
                }
            }
        });
    out
}

/// Gradient w.r.t. the coordinates, `[b,ho,wo,2]`, given the output gradient `[b,c,ho,wo]`.
pub(crate) fn grad_coords<T: Real>(img: &[T], pix: &[T], grad_out: &[T], d: Dims) -> Vec<T> {
    let (hw_in, hw_out) = (d.hw_in(), d.hw_out());
    let mut grad = zeros(d.b * hw_out * 2);
    if hw_out == 0 {
        return grad;
    }
    grad.par_chunks_mut(hw_out * 2)
        .zip(pix.par_chunks(hw_out * 2))
        .enumerate()
        .for_each(|(b, (grad_b, pix_b))| {
            let planes = &img[b * d.c * hw_in..(b + 1) * d.c * hw_in];
            let grads_out = &grad_out[b * d.c * hw_out..(b + 1) * d.c * hw_out];
            let chunk = ROWS_PER_TASK * d.wo * 2;
            grad_b
                .par_chunks_mut(chunk)
                .zip(pix_b.par_chunks(chunk))
                .enumerate()
                .for_each(|(task, (grad_rows, coord_rows))| {
                    let k0 = task * ROWS_PER_TASK * d.wo;
                    for (j, (g, uv)) in grad_rows
                        .chunks_exact_mut(2)
                        .zip(coord_rows.chunks_exact(2))
                        .enumerate()
                    {
                        let tap = Tap::new(uv[0], uv[1], d);
                        if !(tap.inside_u || tap.inside_v) {
                            continue;
                        }
                        let k = k0 + j;
                        let (mut gu, mut gv) = (T::ZERO, T::ZERO);
                        for c in 0..d.c {
                            let plane = &planes[c * hw_in..(c + 1) * hw_in];
                            let go = grads_out[c * hw_out + k];
                            let (du, dv) = tap.derivatives(plane);
                            gu += go * du;
                            gv += go * dv;
                        }
                        if tap.inside_u {
                            g[0] = gu;
                        }
                        if tap.inside_v {
                            g[1] = gv;
                        }
                    }
                });
        });
    grad
}

/// Gradient w.r.t. the image, `[b,c,h,w]`, given the output gradient `[b,c,ho,wo]`: each image
/// plane is owned by one task, which scatters every output sample's gradient into it.
pub(crate) fn grad_image<T: Real>(pix: &[T], grad_out: &[T], d: Dims) -> Vec<T> {
    let (hw_in, hw_out) = (d.hw_in(), d.hw_out());
    let mut grad = zeros(d.b * d.c * hw_in);
    if hw_in == 0 || hw_out == 0 {
        return grad;
    }
    grad.par_chunks_mut(hw_in)
        .enumerate()
        .for_each(|(plane, grad_plane)| {
            let b = plane / d.c;
            let coords = &pix[b * hw_out * 2..(b + 1) * hw_out * 2];
            let go = &grad_out[plane * hw_out..(plane + 1) * hw_out];
            for (uv, &g) in coords.chunks_exact(2).zip(go) {
                Tap::new(uv[0], uv[1], d).scatter(grad_plane, g);
            }
        });
    grad
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_conventions_at_borders() {
        // Exactly on the upper border: left tap n-2 with full weight on n-1, gradient passes.
        assert_eq!(axis(4.0f64, 5), (3, 1, 1.0, true));
        // Exactly on the lower border.
        assert_eq!(axis(0.0f64, 5), (0, 1, 0.0, true));
        // Outside: clamped, gradient stopped.
        assert_eq!(axis(-0.5f64, 5), (0, 1, 0.0, false));
        assert_eq!(axis(7.5f64, 5), (3, 1, 1.0, false));
        // A one-pixel axis.
        assert_eq!(axis(0.3f64, 1), (0, 0, 0.0, false));
        assert_eq!(axis(0.0f64, 1), (0, 0, 0.0, true));
        // Interior integer: right-hand tap pair.
        assert_eq!(axis(2.0f64, 5), (2, 1, 0.0, true));
        // NaN keeps a valid index and a NaN weight.
        let (i0, step, w, inside) = axis(f64::NAN, 5);
        assert_eq!((i0, step, inside), (0, 1, false));
        assert!(w.is_nan());
    }
}
