//! CPU kernels of the 2-D convolution: im2col + GEMM forward (bias and ELU fused), and the
//! backward pass as GEMMs: the weight gradient `dW = Σ_b dY_b · col_bᵀ` and the input gradient
//! `dX = col2im(Wᵀ · dY_b)`, the adjoint of im2col (no transposed convolution).
//!
//! Layouts are contiguous NCHW; the weight `[Co, Ci, kh, kw]` is the row-major `Co × K` matrix
//! with `K = Ci·kh·kw`, and `col_b` the `K × P` matrix (`P = Ho·Wo`) whose row `(ci, ky, kx)`
//! holds input pixel `(ci, oy·s + ky − p, ox·s + kx − p)` for every output pixel `(oy, ox)`.
//! Padding reads zeros, or with `reflect` mirrors the index without repeating the border pixel
//! (PyTorch `ReflectionPad2d`). A 1×1 stride-1 convolution without padding uses the input
//! itself as `col_b`. The others build `col_b` by tiles of output rows small enough to stay in the
//! L2 cache, one rayon task per tile with a buffer per worker thread, and the input gradient's
//! tiles add their columns straight onto `dx` in phases of tiles whose input rows are disjoint. The
//! deep layers (many output channels, few pixels a row) instead go image by image with the threads
//! inside the GEMM ([`Split`]). In f32 on AVX2 + FMA, the forward and input gradient of the shallow
//! 3×3 stride-1 layers go to the direct kernels of [`direct`] instead ([`uses_direct`]).

use super::conv2d_direct as direct;
use super::cpu_kernel::{has_avx2_fma, Real};
use super::elu_cpu::elu_in_place;
use super::gemm::{matmul, matmul_serial, product, View};
use super::out_buffer::{filled, unfilled, write_slice, zeros};
use rayon::prelude::*;

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    pub b: usize,
    pub ci: usize,
    pub h: usize,
    pub w: usize,
    pub co: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad: usize,
    pub reflect: bool,
}

impl ConvGeometry {
    pub fn ho(&self) -> usize {
        (self.h + 2 * self.pad - self.kh) / self.stride + 1
    }
    pub fn wo(&self) -> usize {
        (self.w + 2 * self.pad - self.kw) / self.stride + 1
    }
    fn k(&self) -> usize {
        self.ci * self.kh * self.kw
    }
    fn p(&self) -> usize {
        self.ho() * self.wo()
    }
    fn in_plane(&self) -> usize {
        self.h * self.w
    }
    /// Whether `col_b` is the input itself.
    fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == 1 && self.pad == 0
    }
}

/// Source index of padded position `i − pad` along an axis of `n`, or `None` for a zero.
#[inline]
pub(super) fn source_index(i: usize, pad: usize, n: usize, reflect: bool) -> Option<usize> {
    let j = i as isize - pad as isize;
    if j >= 0 && (j as usize) < n {
        Some(j as usize)
    } else if reflect {
        // Reflection without repeating the border: −1 → 1, n → n − 2 (pad < n is checked).
        let r = if j < 0 { -j } else { 2 * (n as isize - 1) - j };
        Some(r as usize)
    } else {
        None
    }
}

/// For each kernel offset along an axis, the source index of every output position.
fn index_tables(
    n_out: usize,
    k: usize,
    stride: usize,
    pad: usize,
    n: usize,
    reflect: bool,
) -> Vec<Vec<Option<usize>>> {
    (0..k)
        .map(|d| {
            (0..n_out)
                .map(|o| source_index(o * stride + d, pad, n, reflect))
                .collect()
        })
        .collect()
}

/// The per-axis index tables of one geometry.
struct Tables {
    rows: Vec<Vec<Option<usize>>>,
    cols: Vec<Vec<Option<usize>>>,
    /// Per kx: the output columns `[lo, hi)` that read input column `ox·stride + kx − pad` without
    /// padding (empty if none).
    inner: Vec<(usize, usize)>,
}

impl Tables {
    fn new(g: &ConvGeometry) -> Self {
        let (ho, wo) = (g.ho(), g.wo());
        let cols = index_tables(wo, g.kw, g.stride, g.pad, g.w, g.reflect);
        let inner = cols
            .iter()
            .enumerate()
            .map(|(kx, t)| {
                // ox·s + kx − pad ≥ 0 from lo on, ≤ w − 1 up to hi − 1.
                let lo = g.pad.saturating_sub(kx).div_ceil(g.stride).min(wo);
                let hi = match (g.w + g.pad).checked_sub(kx + 1) {
                    Some(last) => (last / g.stride + 1).min(wo),
                    None => 0,
                }
                .max(lo);
                debug_assert!((lo..hi).all(|ox| t[ox] == Some(ox * g.stride + kx - g.pad)));
                (lo, hi)
            })
            .collect();
        Tables {
            rows: index_tables(ho, g.kh, g.stride, g.pad, g.h, g.reflect),
            cols,
            inner,
        }
    }
}

/// im2col of one input plane into its `kh·kw` rows of `col_b`.
#[cfg(test)]
fn im2col_plane<T: Real>(src: &[T], dst: &mut [T], g: &ConvGeometry, t: &Tables) {
    im2col_plane_rows(src, dst, g, t, 0..g.ho());
}

/// im2col of output rows `oy` of one input plane: `kh·kw` rows of `oy.len()·wo` columns.
fn im2col_plane_rows<T: Real>(
    src: &[T],
    dst: &mut [T],
    g: &ConvGeometry,
    t: &Tables,
    oy: std::ops::Range<usize>,
) {
    let wo = g.wo();
    let p = oy.len() * wo;
    for (r, row) in dst.chunks_exact_mut(p).enumerate() {
        let (ky, kx) = (r / g.kw, r % g.kw);
        let cols = &t.cols[kx];
        let (lo, hi) = t.inner[kx];
        for (out, iy) in row.chunks_exact_mut(wo).zip(&t.rows[ky][oy.clone()]) {
            let Some(iy) = *iy else {
                out.fill(T::ZERO);
                continue;
            };
            let line = &src[iy * g.w..(iy + 1) * g.w];
            if hi > lo {
                // The inner columns: a shifted (strided) copy; the padded ends from the table.
                let off = lo * g.stride + kx - g.pad;
                if g.stride == 1 {
                    out[lo..hi].copy_from_slice(&line[off..off + (hi - lo)]);
                } else {
                    for (o, &v) in out[lo..hi]
                        .iter_mut()
                        .zip(line[off..].iter().step_by(g.stride))
                    {
                        *o = v;
                    }
                }
                for ox in (0..lo).chain(hi..wo) {
                    out[ox] = cols[ox].map_or(T::ZERO, |ix| line[ix]);
                }
            } else {
                for (o, ix) in out.iter_mut().zip(cols) {
                    *o = ix.map_or(T::ZERO, |ix| line[ix]);
                }
            }
        }
    }
}

/// The adjoint of [`im2col_plane`]: adds each of the plane's `kh·kw` rows of `dcol` back onto
/// the input pixels they were read from.
#[cfg(test)]
fn col2im_plane<T: Real>(src: &[T], dst: &mut [T], g: &ConvGeometry, t: &Tables) {
    dst.fill(T::ZERO);
    col2im_plane_rows(src, dst, g, t, 0..g.ho(), 0);
}

/// The adjoint of [`im2col_plane_rows`]: adds the columns of output rows `oy` onto a band of input
/// rows starting at row `r0` (`dst` holds the band; every source row of `oy` must lie in it).
fn col2im_plane_rows<T: Real>(
    src: &[T],
    dst: &mut [T],
    g: &ConvGeometry,
    t: &Tables,
    oy: std::ops::Range<usize>,
    r0: usize,
) {
    let wo = g.wo();
    let p = oy.len() * wo;
    for (r, row) in src.chunks_exact(p).enumerate() {
        let (ky, kx) = (r / g.kw, r % g.kw);
        let cols = &t.cols[kx];
        let (lo, hi) = t.inner[kx];
        for (grad, iy) in row.chunks_exact(wo).zip(&t.rows[ky][oy.clone()]) {
            let Some(iy) = *iy else { continue };
            let iy = iy - r0;
            let line = &mut dst[iy * g.w..(iy + 1) * g.w];
            if hi > lo {
                let off = lo * g.stride + kx - g.pad;
                if g.stride == 1 {
                    for (d, &s) in line[off..off + (hi - lo)].iter_mut().zip(&grad[lo..hi]) {
                        *d += s;
                    }
                } else {
                    for (d, &s) in line[off..].iter_mut().step_by(g.stride).zip(&grad[lo..hi]) {
                        *d += s;
                    }
                }
                for ox in (0..lo).chain(hi..wo) {
                    if let Some(ix) = cols[ox] {
                        line[ix] += grad[ox];
                    }
                }
            } else {
                for (&s, ix) in grad.iter().zip(cols) {
                    if let Some(ix) = *ix {
                        line[ix] += s;
                    }
                }
            }
        }
    }
}

/// Runs `f(b, col_b)` for every batch element, one after the other: a pointwise convolution's
/// `col_b` is the input itself, the others' the image's whole im2col (in one reused buffer).
fn for_each_image_col<T: Real>(x: &[T], g: &ConvGeometry, mut f: impl FnMut(usize, &[T])) {
    let in_b = g.ci * g.in_plane();
    if g.is_pointwise() {
        for (b, x_b) in x.chunks_exact(in_b).enumerate() {
            f(b, x_b);
        }
        return;
    }
    let t = Tables::new(g);
    let mut col = zeros(g.k() * g.p());
    for (b, x_b) in x.chunks_exact(in_b).enumerate() {
        im2col_image(x_b, &mut col, g, &t);
        f(b, &col);
    }
}

/// Sets every output plane (`p` pixels) of `out` to its channel's bias.
fn fill_bias<T: Real>(out: &mut [T], bias: Option<&[T]>, p: usize) {
    if let Some(bias) = bias {
        for (plane, &v) in out.chunks_exact_mut(p).zip(bias) {
            plane.fill(v);
        }
    }
}

/// Forward: `x` `[b, ci, h, w]`, `w` `[co, ci, kh, kw]`, optional bias `[co]`, to
/// `[b, co, ho, wo]`; with `elu`, ELU(α = 1) of the result.
pub(crate) fn forward<T: Real>(
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    g: &ConvGeometry,
    elu: bool,
) -> Vec<T> {
    if uses_direct(g, Pass::Forward) {
        let bias32 = match bias {
            None => Some(None),
            Some(b) => T::as_f32(b).map(Some),
        };
        if let (Some(x), Some(w), Some(bias)) = (T::as_f32(x), T::as_f32(w), bias32) {
            if let Some(out) = T::from_f32_vec(direct::forward(x, w, bias, g, elu)) {
                return out;
            }
        }
    }
    forward_im2col(x, w, bias, g, elu)
}

/// [`forward`] through im2col + GEMM.
pub(super) fn forward_im2col<T: Real>(
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    g: &ConvGeometry,
    elu: bool,
) -> Vec<T> {
    forward_with(x, w, bias, g, elu, Split::of(g, Pass::Forward))
}

/// Whether a pass of this geometry goes through the direct kernels ([`direct`], f32 only): the
/// shallow layers, up to [`DIRECT_MAX_CO`] output channels on rows of at least [`DIRECT_MIN_WO`]
/// pixels (the decoder's three finest scales and the encoder's first layer at 640×192). Measured
/// with `conv_layers`: there the forward and the input gradient take 0.5–0.8× the im2col time
/// (the input gradient, whose GEMM has only `Co` terms per column, 0.4×); with more channels or
/// fewer pixels a row, the GEMM is as fast or faster.
fn uses_direct(g: &ConvGeometry, pass: Pass) -> bool {
    let takes = match pass {
        Pass::Forward => direct::takes_forward(g),
        Pass::Backward => direct::takes_grad_input(g),
    };
    takes && g.co <= DIRECT_MAX_CO && g.wo() >= DIRECT_MIN_WO && has_avx2_fma()
}

/// See [`uses_direct`].
const DIRECT_MAX_CO: usize = 64;
/// See [`uses_direct`].
const DIRECT_MIN_WO: usize = 128;

fn forward_with<T: Real>(
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    g: &ConvGeometry,
    elu: bool,
    split: Split,
) -> Vec<T> {
    let (k, p) = (g.k(), g.p());
    if p == 0 || g.co == 0 {
        return vec![T::ZERO; g.b * g.co * p];
    }
    let w_mat = View::row_major(w, g.co, k);
    if let Split::Tiles { rows } = split {
        if !g.is_pointwise() {
            // The ELU is applied tile by tile.
            return forward_tiled(x, w_mat, bias, g, rows, elu);
        }
    }
    let mut out = zeros(g.b * g.co * p);
    for_each_image_col(x, g, |b, col| {
        let out_b = &mut out[b * g.co * p..(b + 1) * g.co * p];
        fill_bias(out_b, bias, p);
        matmul(
            out_b,
            w_mat,
            View::row_major(col, k, p),
            bias.is_some(),
            T::ONE,
        );
    });
    if elu {
        out.par_chunks_mut(1 << 14).for_each(elu_in_place);
    }
    out
}

/// Floats of one im2col tile that stay in the core's L2 cache (256 KiB of f32) between im2col and
/// the GEMM that reads it (the whole `K × P` matrix of a full-resolution layer is tens of MB).
const TILE_FLOATS: usize = 65536;

/// Output rows per im2col tile: [`TILE_FLOATS`] of columns, at least one row.
fn tile_rows(g: &ConvGeometry) -> usize {
    (TILE_FLOATS / (g.k() * g.wo()).max(1)).clamp(1, g.ho().max(1))
}

/// Which pass of the convolution a [`Split`] is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pass {
    Forward,
    /// The weight and input gradients.
    Backward,
}

/// How the work of a (non-pointwise) convolution is divided among the threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Split {
    /// Tiles of `rows` output rows (of every image) in parallel, each with a single-threaded GEMM.
    Tiles { rows: usize },
    /// One image after the other, its whole `col_b` at once, with the threads inside the GEMM.
    Images,
}

impl Split {
    /// Tiles of [`tile_rows`], unless a tile would have few pixels for the output channels (the
    /// deep layers: 20–80 pixels a row, 128–512 channels): then each tile's GEMM packs the `Co × K`
    /// weights (and the weight gradient adds a `Co × K` partial sum) for a product with a few dozen
    /// columns, and whole images are faster. The backward, with both costs, switches earlier
    /// (`Co ≥ pixels`) than the forward (`Co ≥ 8 × pixels`; measured with `conv_layers`).
    fn of(g: &ConvGeometry, pass: Pass) -> Split {
        let rows = tile_rows(g);
        let pixels = rows * g.wo();
        let per_pixel = match pass {
            Pass::Forward => 8,
            Pass::Backward => 1,
        };
        if g.co >= per_pixel * pixels {
            Split::Images
        } else {
            Split::Tiles { rows }
        }
    }
}

/// im2col of a whole image `x_b` into `col` (`K × P`), in parallel over input channels.
fn im2col_image<T: Real>(x_b: &[T], col: &mut [T], g: &ConvGeometry, t: &Tables) {
    let per_ci = g.kh * g.kw * g.p();
    col.par_chunks_mut(per_ci)
        .zip(x_b.par_chunks(g.in_plane()))
        .for_each(|(dst, src)| im2col_plane_rows(src, dst, g, t, 0..g.ho()));
}

/// The forward over tiles of output rows, in parallel: each task builds its tile's columns,
/// multiplies them on its own thread into a tile buffer, applies the ELU while the tile is in the
/// cache (with `elu`), and copies it into its disjoint pieces of the output.
fn forward_tiled<T: Real>(
    x: &[T],
    w_mat: View<'_, T>,
    bias: Option<&[T]>,
    g: &ConvGeometry,
    rows: usize,
    elu: bool,
) -> Vec<T> {
    let (k, wo, in_b) = (g.k(), g.wo(), g.ci * g.in_plane());
    let t = Tables::new(g);
    let tile_oy = |i: usize| i * rows..((i + 1) * rows).min(g.ho());
    let mut out = unfilled(g.b * g.co * g.p());
    // Each task's piece of every output plane, as disjoint slices of `out`: together they
    // partition it.
    let mut tasks = row_band_tasks(&mut out, g.co, (g.ho(), wo), rows);
    tasks.par_iter_mut().for_each_init(
        || (Vec::new(), Vec::new()),
        |(col, o): &mut (Vec<T>, Vec<T>), (b, i, pieces)| {
            let oy = tile_oy(*i);
            let pt = oy.len() * wo;
            col.resize(k * pt, T::ZERO);
            let x_b = &x[*b * in_b..(*b + 1) * in_b];
            let per_ci = g.kh * g.kw * pt;
            for (dst, src) in col
                .chunks_exact_mut(per_ci)
                .zip(x_b.chunks_exact(g.in_plane()))
            {
                im2col_plane_rows(src, dst, g, &t, oy.clone());
            }
            o.resize(g.co * pt, T::ZERO);
            fill_bias(o, bias, pt);
            matmul_serial(
                o,
                w_mat,
                View::row_major(col, k, pt),
                bias.is_some(),
                T::ONE,
            );
            if elu {
                elu_in_place(o);
            }
            assert_eq!(pieces.len(), g.co, "conv forward: a band per output plane");
            for (piece, src) in pieces.iter_mut().zip(o.chunks_exact(pt)) {
                // Panics unless the piece is the tile's `pt` pixels of its plane.
                write_slice(piece, src);
            }
        },
    );
    // SAFETY: the tasks partition `out`, and each wrote every one of its `co` pieces whole.
    unsafe { filled(out) }
}

/// Splits every plane of `data` (planes of `rows_total × width`) into the bands of `band` rows,
/// one task per `(image, band)`, each holding its piece of every plane of its image.
pub(super) fn row_band_tasks<T>(
    data: &mut [T],
    planes: usize,
    (rows_total, width): (usize, usize),
    band: usize,
) -> Vec<(usize, usize, Vec<&mut [T]>)> {
    let n_bands = rows_total.div_ceil(band);
    let mut tasks = Vec::with_capacity(data.len() / (planes * rows_total * width).max(1) * n_bands);
    for (b, image) in data
        .chunks_exact_mut(planes * rows_total * width)
        .enumerate()
    {
        let first = tasks.len();
        tasks.extend((0..n_bands).map(|i| (b, i, Vec::with_capacity(planes))));
        for plane in image.chunks_exact_mut(rows_total * width) {
            let mut rest = plane;
            for (task, i) in tasks[first..].iter_mut().zip(0..n_bands) {
                let n = (band.min(rows_total - i * band)) * width;
                let (piece, tail) = std::mem::take(&mut rest).split_at_mut(n);
                task.2.push(piece);
                rest = tail;
            }
        }
    }
    tasks
}

/// The gradient before the fused ELU, from the output gradient and the ELU's output `y`:
/// `dz = dy` where `y > 0`, `dy·(y + 1)` (= `dy·exp(z)`) elsewhere.
pub(crate) fn grad_before_elu<T: Real>(grad: &[T], y: &[T]) -> Vec<T> {
    // Collected in parallel straight into the result (no zero-filled buffer first).
    grad.par_iter()
        .with_min_len(1 << 14)
        .zip(y.par_iter())
        .map(|(&g, &y)| if y > T::ZERO { g } else { g * (y + T::ONE) })
        .collect()
}

/// Bias gradient `[co]`: the output gradient summed over batch and pixels, channels in parallel
/// (each channel's sum in a fixed order: the result does not depend on the thread count).
pub(crate) fn grad_bias<T: Real>(grad: &[T], g: &ConvGeometry) -> Vec<T> {
    let p = g.p();
    if p == 0 {
        return vec![T::ZERO; g.co];
    }
    (0..g.co)
        .into_par_iter()
        .with_min_len((1 << 16) / p.saturating_mul(g.b).max(1))
        .map(|o| {
            let mut s = T::ZERO;
            for grad_b in grad.chunks_exact(g.co * p) {
                s += sum_in_lanes(&grad_b[o * p..(o + 1) * p]);
            }
            s
        })
        .collect()
}

/// The sum of `v` in 8 interleaved partial sums (which the compiler keeps in one vector register
/// per 8 lanes), added pairwise at the end, then the remainder.
fn sum_in_lanes<T: Real>(v: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for &x in chunks.remainder() {
        s += x;
    }
    s
}

/// Partial sums of a tiled weight gradient: enough runs of tiles for the threads to share, few
/// enough that their `Co × K` buffers stay small (the tiled layers have few output channels).
const WEIGHT_PARTIALS: usize = 16;

/// Weight gradient `[co, ci, kh, kw]` = `Σ_b dY_b · col_bᵀ`, over the forward's tiles of output rows
/// in parallel ([`WEIGHT_PARTIALS`] runs of tiles, each with its own partial sum; the partials are
/// added at the end, in order).
pub(crate) fn grad_weight<T: Real>(x: &[T], grad: &[T], g: &ConvGeometry) -> Vec<T> {
    grad_weight_with(x, grad, g, Split::of(g, Pass::Backward))
}

fn grad_weight_with<T: Real>(x: &[T], grad: &[T], g: &ConvGeometry, split: Split) -> Vec<T> {
    let (k, p) = (g.k(), g.p());
    if p == 0 {
        return vec![T::ZERO; g.co * k];
    }
    let rows = match split {
        Split::Tiles { rows } if !g.is_pointwise() => rows,
        _ => {
            // The first image's product is a new matrix (not zero-filled first), the others are added.
            let mut dw: Option<Vec<T>> = None;
            for_each_image_col(x, g, |b, col| {
                let dy_b = View::row_major(&grad[b * g.co * p..(b + 1) * g.co * p], g.co, p);
                let col_t = View::row_major(col, k, p).t();
                match dw.as_mut() {
                    Some(dw) => matmul(dw, dy_b, col_t, true, T::ONE),
                    None => dw = Some(product(dy_b, col_t, T::ONE)),
                }
            });
            return dw.unwrap_or_else(|| vec![T::ZERO; g.co * k]);
        }
    };
    let (wo, in_b) = (g.wo(), g.ci * g.in_plane());
    let t = Tables::new(g);
    let n_tiles = g.ho().div_ceil(rows);
    let tasks: Vec<(usize, usize)> = (0..g.b)
        .flat_map(|b| (0..n_tiles).map(move |i| (b, i)))
        .collect();
    let partial = |(mut acc, mut col): (Vec<T>, Vec<T>), &(b, i): &(usize, usize)| {
        let oy = i * rows..((i + 1) * rows).min(g.ho());
        let (p0, pt) = (oy.start * wo, oy.len() * wo);
        col.resize(k * pt, T::ZERO);
        let x_b = &x[b * in_b..(b + 1) * in_b];
        let per_ci = g.kh * g.kw * pt;
        for (dst, src) in col
            .chunks_exact_mut(per_ci)
            .zip(x_b.chunks_exact(g.in_plane()))
        {
            im2col_plane_rows(src, dst, g, &t, oy.clone());
        }
        let dy_b = &grad[b * g.co * p + p0..(b + 1) * g.co * p];
        let dy_tile = View {
            data: dy_b,
            rows: g.co,
            cols: pt,
            rs: p,
            cs: 1,
        };
        matmul_serial(
            &mut acc,
            dy_tile,
            View::row_major(&col, k, pt).t(),
            true,
            T::ONE,
        );
        (acc, col)
    };
    // A fixed number of partial sums, each over a fixed run of tasks, added in order: the result
    // does not depend on how the threads happened to share the work (runs are reproducible).
    let per_sum = tasks.len().div_ceil(WEIGHT_PARTIALS).max(1);
    let mut sums = tasks
        .par_chunks(per_sum)
        .map(|run| {
            run.iter()
                .fold((vec![T::ZERO; g.co * k], Vec::new()), partial)
                .0
        })
        .collect::<Vec<Vec<T>>>()
        .into_iter();
    // The first partial sum is the result's buffer (no zeroed buffer to add it to).
    let mut dw = sums.next().unwrap_or_else(|| vec![T::ZERO; g.co * k]);
    for s in sums {
        for (d, v) in dw.iter_mut().zip(s) {
            *d += v;
        }
    }
    dw
}

/// Input gradient `[b, ci, h, w]` = `col2im(Wᵀ · dY_b)` per batch element.
pub(crate) fn grad_input<T: Real>(w: &[T], grad: &[T], g: &ConvGeometry) -> Vec<T> {
    if uses_direct(g, Pass::Backward) {
        if let (Some(w), Some(dz)) = (T::as_f32(w), T::as_f32(grad)) {
            if let Some(dx) = T::from_f32_vec(direct::grad_input(w, dz, g)) {
                return dx;
            }
        }
    }
    grad_input_im2col(w, grad, g)
}

/// [`grad_input`] through GEMM + col2im.
pub(super) fn grad_input_im2col<T: Real>(w: &[T], grad: &[T], g: &ConvGeometry) -> Vec<T> {
    grad_input_with(w, grad, g, Split::of(g, Pass::Backward))
}

fn grad_input_with<T: Real>(w: &[T], grad: &[T], g: &ConvGeometry, split: Split) -> Vec<T> {
    let (k, p, in_b) = (g.k(), g.p(), g.ci * g.in_plane());
    let mut dx = zeros(g.b * in_b);
    if p == 0 {
        return dx;
    }
    let wt = View::row_major(w, g.co, k).t();
    let rows = match split {
        Split::Tiles { rows } if !g.is_pointwise() => rows,
        _ if g.is_pointwise() => {
            for (dx_b, dy_b) in dx.chunks_exact_mut(in_b).zip(grad.chunks_exact(g.co * p)) {
                matmul(dx_b, wt, View::row_major(dy_b, g.co, p), false, T::ONE);
            }
            return dx;
        }
        _ => {
            // Image by image: the whole dcol, then col2im in parallel over input channels.
            let t = Tables::new(g);
            let per_ci = g.kh * g.kw * p;
            let mut dcol: Option<Vec<T>> = None;
            for (dx_b, dy_b) in dx.chunks_exact_mut(in_b).zip(grad.chunks_exact(g.co * p)) {
                let dy_b = View::row_major(dy_b, g.co, p);
                let dcol = match dcol.as_mut() {
                    Some(dcol) => {
                        matmul(dcol, wt, dy_b, false, T::ONE);
                        dcol
                    }
                    None => dcol.insert(product(wt, dy_b, T::ONE)),
                };
                dx_b.par_chunks_mut(g.in_plane())
                    .zip(dcol.par_chunks(per_ci))
                    .for_each(|(dst, src)| col2im_plane_rows(src, dst, g, &t, 0..g.ho(), 0));
            }
            return dx;
        }
    };
    // Tiles of output rows in parallel: each multiplies its columns into a local dcol and adds them
    // straight onto the band of input rows it reads. Bands of neighbouring tiles overlap, so the
    // tiles run in phases (tile i in phase i mod m) whose bands are disjoint.
    let (wo, ip) = (g.wo(), g.in_plane());
    let t = Tables::new(g);
    let n_tiles = g.ho().div_ceil(rows);
    let tile_oy = |i: usize| i * rows..((i + 1) * rows).min(g.ho());
    // The input rows [r0, r1) each tile's columns were read from (empty if none).
    let bands: Vec<(usize, usize)> = (0..n_tiles)
        .map(|i| {
            let src = t.rows.iter().flat_map(|r| r[tile_oy(i)].iter().flatten());
            let (r0, r1) = src.fold((usize::MAX, 0), |(a, z), &r| (a.min(r), z.max(r + 1)));
            (r0.min(r1), r1)
        })
        .collect();
    let overlaps = |m: usize| (0..n_tiles.saturating_sub(m)).any(|i| bands[i].1 > bands[i + m].0);
    let phases = (1..n_tiles.max(1))
        .find(|&m| !overlaps(m))
        .unwrap_or(n_tiles.max(1));
    for phase in 0..phases {
        // Each task's band of every input plane, as disjoint slices of dx.
        let mut tasks: Vec<(usize, usize, Vec<&mut [T]>)> = Vec::new();
        for (b, dx_b) in dx.chunks_exact_mut(in_b).enumerate() {
            let first = tasks.len();
            let ids: Vec<usize> = (phase..n_tiles).step_by(phases).collect();
            tasks.extend(ids.iter().map(|&i| (b, i, Vec::with_capacity(g.ci))));
            for plane in dx_b.chunks_exact_mut(ip) {
                let mut rest = plane;
                let mut at = 0;
                for (task, &i) in tasks[first..].iter_mut().zip(&ids) {
                    let (r0, r1) = bands[i];
                    let (_, tail) = std::mem::take(&mut rest).split_at_mut((r0 - at) * g.w);
                    let (band, tail) = tail.split_at_mut((r1 - r0) * g.w);
                    task.2.push(band);
                    rest = tail;
                    at = r1;
                }
            }
        }
        tasks
            .par_iter_mut()
            .for_each_init(Vec::new, |dcol: &mut Vec<T>, (b, i, planes)| {
                let oy = tile_oy(*i);
                let (p0, pt) = (oy.start * wo, oy.len() * wo);
                if bands[*i].0 >= bands[*i].1 {
                    return;
                }
                dcol.resize(k * pt, T::ZERO);
                let dy_b = &grad[*b * g.co * p + p0..(*b + 1) * g.co * p];
                let dy_tile = View {
                    data: dy_b,
                    rows: g.co,
                    cols: pt,
                    rs: p,
                    cs: 1,
                };
                matmul_serial(dcol, wt, dy_tile, false, T::ONE);
                let per_ci = g.kh * g.kw * pt;
                for (dst, src) in planes.iter_mut().zip(dcol.chunks_exact(per_ci)) {
                    col2im_plane_rows(src, dst, g, &t, oy.clone(), bands[*i].0);
                }
            });
    }
    dx
}

/// The geometry of a square `k × k` kernel: `b` images of `ci` channels `h × w` to `co` channels
/// (for the tests).
#[cfg(test)]
pub(super) fn square(
    (b, ci, co): (usize, usize, usize),
    (h, w): (usize, usize),
    k: usize,
    (stride, pad, reflect): (usize, usize, bool),
) -> ConvGeometry {
    ConvGeometry {
        b,
        ci,
        h,
        w,
        co,
        kh: k,
        kw: k,
        stride,
        pad,
        reflect,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_gradient_sums_over_images_and_pixels() {
        // Widths with every remainder of the 8 lanes, one and several images, one and many
        // channels (several rayon tasks), against the sum in f64 and bit for bit in f64 on
        // integers (exact in any order).
        for (b, co, h, w) in [(1, 1, 1, 1), (2, 3, 3, 5), (1, 16, 7, 13), (3, 2, 64, 67)] {
            let g = square((b, 1, co), (h, w), 1, (1, 0, false));
            let n = b * co * h * w;
            let grad: Vec<f32> = (0..n)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
                .collect();
            let got = grad_bias(&grad, &g);
            let ints: Vec<f64> = (0..n).map(|i| (i * 37 % 101) as f64 - 50.0).collect();
            let got_ints = grad_bias(&ints, &g);
            for o in 0..co {
                let idx = (0..b).flat_map(|bi| (0..h * w).map(move |j| (bi * co + o) * h * w + j));
                let want: f64 = idx.clone().map(|i| grad[i] as f64).sum();
                assert!(
                    (got[o] as f64 - want).abs() < 1e-4,
                    "{b} {co} {h} {w}: {} {want}",
                    got[o]
                );
                assert_eq!(got_ints[o], idx.map(|i| ints[i]).sum::<f64>());
            }
        }
    }

    #[test]
    fn source_indices_zero_and_reflect() {
        // n = 4, pad 2: padded positions 0..8 map to −2..6.
        let zero: Vec<_> = (0..8).map(|i| source_index(i, 2, 4, false)).collect();
        assert_eq!(
            zero,
            [None, None, Some(0), Some(1), Some(2), Some(3), None, None]
        );
        let refl: Vec<_> = (0..8)
            .map(|i| source_index(i, 2, 4, true).unwrap())
            .collect();
        assert_eq!(refl, [2, 1, 0, 1, 2, 3, 2, 1]);
    }

    /// Every tiling gives the whole-image result, forward and both gradients: tiles of 1–3 rows
    /// (input-gradient phases of 1–3 tiles), strides 1 and 2, zero and reflection padding.
    #[test]
    fn tiles_of_any_height_match_whole_images() {
        for (stride, pad, reflect, k, ho_in) in [
            (1, 1, true, 3, 7),
            (1, 1, false, 3, 6),
            (2, 1, false, 3, 9),
            (2, 3, false, 7, 11),
            (1, 2, true, 5, 8),
        ] {
            let g = square((2, 3, 4), (ho_in, 10), k, (stride, pad, reflect));
            let n_x = g.b * g.ci * g.in_plane();
            let x: Vec<f64> = (0..n_x).map(|i| (i as f64 * 0.37).sin()).collect();
            let w: Vec<f64> = (0..g.co * g.k()).map(|i| (i as f64 * 0.53).cos()).collect();
            let bias = [0.1, -0.2, 0.3, 0.0];
            let dy: Vec<f64> = (0..g.b * g.co * g.p())
                .map(|i| (i as f64 * 0.71).sin())
                .collect();
            let whole = (
                forward_with(&x, &w, Some(&bias), &g, true, Split::Images),
                grad_weight_with(&x, &dy, &g, Split::Images),
                grad_input_with(&w, &dy, &g, Split::Images),
            );
            for rows in 1..=3 {
                let split = Split::Tiles { rows };
                let tiled = (
                    forward_with(&x, &w, Some(&bias), &g, true, split),
                    grad_weight_with(&x, &dy, &g, split),
                    grad_input_with(&w, &dy, &g, split),
                );
                for (name, a, b) in [
                    ("forward", &whole.0, &tiled.0),
                    ("weight gradient", &whole.1, &tiled.1),
                    ("input gradient", &whole.2, &tiled.2),
                ] {
                    let err = a
                        .iter()
                        .zip(b)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(err < 1e-12, "{name}, {g:?}, {rows} rows: {err}");
                }
            }
        }
    }

    /// Every pass gives the same bits on 1, 2, 3 or 8 threads (seeded runs are reproducible): in
    /// f32, on a layer of 24 one-row tiles, whose weight gradient adds many tiles' products.
    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let g = square((2, 5, 3), (12, 9), 3, (1, 1, true));
        let split = Split::Tiles { rows: 1 };
        let n_x = g.b * g.ci * g.in_plane();
        let x: Vec<f32> = (0..n_x).map(|i| (i as f32 * 0.37).sin()).collect();
        let w: Vec<f32> = (0..g.co * g.k()).map(|i| (i as f32 * 0.53).cos()).collect();
        let dy: Vec<f32> = (0..g.b * g.co * g.p())
            .map(|i| (i as f32 * 0.71).sin() * 1e3)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            pool.install(|| {
                (
                    forward_with(&x, &w, None, &g, true, split),
                    grad_weight_with(&x, &dy, &g, split),
                    grad_input_with(&w, &dy, &g, split),
                )
            })
        };
        let one = run(1);
        for threads in [2, 3, 8] {
            for _ in 0..4 {
                let other = run(threads);
                assert!(one.0 == other.0, "forward on {threads} threads");
                assert!(one.1 == other.1, "weight gradient on {threads} threads");
                assert!(one.2 == other.2, "input gradient on {threads} threads");
            }
        }
    }

    /// The deep layers (many channels, few pixels a row) go image by image, the shallow ones by tiles.
    #[test]
    fn deep_layers_split_by_images_and_shallow_ones_by_tiles() {
        let layer = |ci, co, h, w| square((1, ci, co), (h, w), 3, (1, 1, true));
        let enc_l4 = layer(512, 512, 6, 20);
        assert_eq!(Split::of(&enc_l4, Pass::Forward), Split::Images);
        assert_eq!(Split::of(&enc_l4, Pass::Backward), Split::Images);
        let dec4_1 = layer(512, 256, 12, 40);
        assert_eq!(Split::of(&dec4_1, Pass::Forward), Split::Tiles { rows: 1 });
        assert_eq!(Split::of(&dec4_1, Pass::Backward), Split::Images);
        let dec0_1 = layer(16, 16, 192, 640);
        assert_eq!(Split::of(&dec0_1, Pass::Forward), Split::Tiles { rows: 1 });
        assert_eq!(Split::of(&dec0_1, Pass::Backward), Split::Tiles { rows: 1 });
    }

    /// The direct kernels take the forward and input gradient of the shallow 3×3 stride-1 layers
    /// (the decoder's finest three scales and the encoder's first at 640×192), not the deep ones,
    /// the narrow images or other kernels.
    #[test]
    fn shallow_layers_on_wide_rows_use_the_direct_kernels() {
        let layer = |ci, co, h, w| square((1, ci, co), (h, w), 3, (1, 1, true));
        let want = has_avx2_fma();
        for g in [
            layer(16, 16, 192, 640),
            layer(96, 32, 96, 320),
            layer(128, 64, 48, 160),
            layer(64, 64, 48, 160),
        ] {
            assert_eq!(uses_direct(&g, Pass::Forward), want, "{g:?}");
            assert_eq!(uses_direct(&g, Pass::Backward), want, "{g:?}");
        }
        for g in [
            layer(256, 128, 24, 80),
            layer(128, 64, 24, 80),
            layer(16, 1, 192, 640),
            square((1, 3, 64), (192, 640), 7, (2, 3, false)),
            square((1, 64, 64), (96, 320), 3, (2, 1, false)),
        ] {
            assert!(!uses_direct(&g, Pass::Forward), "{g:?}");
        }
    }

    /// im2col, with its shifted and strided copies of the unpadded columns, gives the definition's
    /// values (every element from [`source_index`]) for strides 1–3, zero and reflection padding,
    /// odd and even widths, and kernels wider than the padding.
    #[test]
    fn im2col_matches_its_definition() {
        for (stride, pad, reflect, k, w) in [
            (1, 1, true, 3, 7),
            (1, 0, false, 3, 6),
            (2, 1, false, 3, 9),
            (2, 1, false, 3, 10),
            (2, 3, false, 7, 11),
            (2, 3, false, 7, 12),
            (2, 2, true, 5, 9),
            (3, 1, false, 3, 13),
            (2, 0, false, 1, 8),
            (2, 2, false, 7, 3),
        ] {
            let g = square((1, 1, 1), (5, w), k, (stride, pad, reflect));
            let t = Tables::new(&g);
            let x: Vec<f64> = (0..g.in_plane()).map(|i| i as f64 + 1.0).collect();
            let mut col = vec![f64::NAN; k * k * g.p()];
            im2col_plane(&x, &mut col, &g, &t);
            let (ho, wo) = (g.ho(), g.wo());
            for (ky, kx, oy, ox) in (0..k).flat_map(|ky| {
                (0..k).flat_map(move |kx| {
                    (0..ho).flat_map(move |oy| (0..wo).map(move |ox| (ky, kx, oy, ox)))
                })
            }) {
                let iy = source_index(oy * stride + ky, pad, g.h, reflect);
                let ix = source_index(ox * stride + kx, pad, g.w, reflect);
                let want = match (iy, ix) {
                    (Some(iy), Some(ix)) => x[iy * w + ix],
                    _ => 0.0,
                };
                let got = col[((ky * k + kx) * ho + oy) * wo + ox];
                assert_eq!(got, want, "{g:?} at ky {ky} kx {kx} oy {oy} ox {ox}");
            }
            // A tile of output rows (as the tiled kernels ask for) is the same part of every row.
            for oy in [0..1, 1..ho, ho / 2..ho, 1..ho.min(3)] {
                let n = oy.len() * wo;
                let mut tile = vec![f64::NAN; k * k * n];
                im2col_plane_rows(&x, &mut tile, &g, &t, oy.clone());
                for (r, got) in tile.chunks_exact(n).enumerate() {
                    let want = &col[r * ho * wo + oy.start * wo..][..n];
                    assert_eq!(got, want, "{g:?} rows {oy:?}, kernel offset {r}");
                }
            }
        }
    }

    /// ⟨im2col(x), c⟩ = ⟨x, col2im(c)⟩ for strides 1 and 2, zero and reflection padding.
    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        for (stride, pad, reflect, k) in [
            (1, 1, true, 3),
            (2, 3, false, 7),
            (2, 1, false, 3),
            (2, 2, true, 5),
            (3, 1, false, 3),
        ] {
            let g = square((1, 1, 1), (5, 6), k, (stride, pad, reflect));
            let t = Tables::new(&g);
            let x: Vec<f64> = (0..30).map(|i| (i as f64 * 0.3).sin()).collect();
            let n = k * k * g.p();
            let c: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).cos()).collect();
            let mut col = vec![0.0; n];
            im2col_plane(&x, &mut col, &g, &t);
            let mut back = vec![0.0; 30];
            col2im_plane(&c, &mut back, &g, &t);
            let lhs: f64 = col.iter().zip(&c).map(|(a, b)| a * b).sum();
            let rhs: f64 = x.iter().zip(&back).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-10, "{stride} {pad} {reflect}");
        }
    }
}
