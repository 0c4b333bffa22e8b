//! Direct (register-blocked) 3×3 stride-1 convolution in f32 with AVX2 + FMA, for the shallow layers
//! (few channels, many pixels), where im2col + GEMM spends its time copying columns: the forward
//! pass and the input gradient, which is the same valid correlation run on the zero-padded output
//! gradient with the kernel flipped and its channel axes swapped.
//!
//! A band of padded input rows (all input channels, zero or reflection padding) is copied into a
//! per-thread buffer that stays in the L2 cache; each output row is then computed in blocks of
//! 4 output channels × 24 pixels held in 12 vector registers, every tap adding one broadcast weight
//! times three 8-float input loads. Bands of rows run in parallel on the rayon threads.
//!
//! Layouts are those of [`super::conv2d_cpu`] (NCHW, weight `[Co, Ci, 3, 3]`).

use super::conv2d_cpu::{row_band_tasks, source_index, ConvGeometry};
use super::cpu_kernel::has_avx2_fma;
use super::elu_cpu::elu_in_place;
use super::out_buffer::{filled, unfilled, write_slice};
use rayon::prelude::*;
use std::mem::MaybeUninit;

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_storeu_ps,
};

/// Output channels per register block.
const CB: usize = 4;
/// Vectors of 8 pixels per register block.
const NV: usize = 3;
/// Taps of the 3×3 kernel.
const TAPS: usize = 9;
/// One input channel's weights for a block of [`CB`] output channels, tap-major.
type ChanWeights = [f32; TAPS * CB];
/// Floats of one band of padded input rows (all channels): about half the core's L2 cache.
const BAND_FLOATS: usize = 65536;

/// Whether the geometry is one the direct forward takes: 3×3, stride 1, output channels in
/// blocks of [`CB`].
pub(crate) fn takes_forward(g: &ConvGeometry) -> bool {
    g.kh == 3 && g.kw == 3 && g.stride == 1 && g.co.is_multiple_of(CB) && g.co > 0 && g.ci > 0
}

/// Whether the geometry is one the direct input gradient takes (its outputs are the input
/// channels).
pub(crate) fn takes_grad_input(g: &ConvGeometry) -> bool {
    g.kh == 3 && g.kw == 3 && g.stride == 1 && g.ci.is_multiple_of(CB) && g.ci > 0 && g.co > 0
}

/// Weights packed for the kernel: `[cout / CB][cin]` blocks, `weight(o, i, tap)` the weight of
/// output channel `o`, input channel `i` and tap `ky·3 + kx`.
fn pack(cout: usize, cin: usize, weight: impl Fn(usize, usize, usize) -> f32) -> Vec<ChanWeights> {
    let mut packed = vec![[0.0; TAPS * CB]; cout / CB * cin];
    for (n, chan) in packed.iter_mut().enumerate() {
        let (block, i) = (n / cin, n % cin);
        for (j, v) in chan.iter_mut().enumerate() {
            let (tap, c) = (j / CB, j % CB);
            *v = weight(block * CB + c, i, tap);
        }
    }
    packed
}

/// A band of padded rows: `cin` planes of `rows` rows of `win` floats, as the kernel reads them.
struct Band<'a> {
    data: &'a [f32],
    cin: usize,
    rows: usize,
    win: usize,
}

/// Writes into `band` the padded rows `u0 .. u0 + rows` (padded coordinates) of every plane of
/// `src` (`planes × h × w`), padding `pad` (zeros, or mirrored with `reflect`), `win = w + 2·pad`.
#[allow(clippy::too_many_arguments)]
fn fill_band(
    band: &mut Vec<f32>,
    src: &[f32],
    (h, w): (usize, usize),
    pad: usize,
    reflect: bool,
    u0: usize,
    rows: usize,
    planes: usize,
) {
    let win = w + 2 * pad;
    band.resize(planes * rows * win, 0.0);
    for (plane, dst) in src
        .chunks_exact(h * w)
        .zip(band.chunks_exact_mut(rows * win))
    {
        for (r, out) in dst.chunks_exact_mut(win).enumerate() {
            let Some(iy) = source_index(u0 + r, pad, h, reflect) else {
                out.fill(0.0);
                continue;
            };
            let line = &plane[iy * w..(iy + 1) * w];
            out[pad..pad + w].copy_from_slice(line);
            for v in (0..pad).chain(pad + w..win) {
                out[v] = source_index(v, pad, w, reflect).map_or(0.0, |ix| line[ix]);
            }
        }
    }
}

/// Loads `row[at..at + 8]`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load8(row: &[f32], at: usize) -> __m256 {
    let v = &row[at..at + 8];
    // SAFETY: `v` holds the 8 floats read.
    unsafe { _mm256_loadu_ps(v.as_ptr()) }
}

/// Stores `x` into `row[at..at + 8]`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store8(row: &mut [f32], at: usize, x: __m256) {
    let v = &mut row[at..at + 8];
    // SAFETY: `v` holds the 8 floats written.
    unsafe { _mm256_storeu_ps(v.as_mut_ptr(), x) }
}

/// One register block: output row `r` of the band, pixels `ox .. ox + 8·nv`, output channels
/// `c0 .. c0 + CB` (`w` their packed weights, one entry per input channel), written to `out`
/// (`[cout][rows − 2][win − 2]`).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn block<const V: usize>(
    band: &Band<'_>,
    w: &[ChanWeights],
    bias: [f32; CB],
    (r, ox, c0): (usize, usize, usize),
    out: &mut [f32],
) {
    let (win, wout, rows_out) = (band.win, band.win - 2, band.rows - 2);
    let mut acc = [[_mm256_set1_ps(0.0); V]; CB];
    for (a, &b) in acc.iter_mut().zip(&bias) {
        *a = [_mm256_set1_ps(b); V];
    }
    let plane = band.rows * win;
    for (chan, wc) in band.data.chunks_exact(plane).zip(w) {
        for ky in 0..3 {
            let row = &chan[(r + ky) * win + ox..][..8 * V + 2];
            for kx in 0..3 {
                let mut xs = [_mm256_set1_ps(0.0); V];
                for (j, x) in xs.iter_mut().enumerate() {
                    *x = load8(row, kx + 8 * j);
                }
                let taps = &wc[(ky * 3 + kx) * CB..][..CB];
                for (a, &wv) in acc.iter_mut().zip(taps) {
                    let wv = _mm256_set1_ps(wv);
                    for (a, &x) in a.iter_mut().zip(&xs) {
                        *a = _mm256_fmadd_ps(x, wv, *a);
                    }
                }
            }
        }
    }
    for (c, a) in acc.iter().enumerate() {
        let dst = &mut out[((c0 + c) * rows_out + r) * wout + ox..][..8 * V];
        for (j, &v) in a.iter().enumerate() {
            store8(dst, 8 * j, v);
        }
    }
}

/// The bias of output-channel block `b` (zeros without a bias).
fn block_bias(bias: Option<&[f32]>, b: usize) -> [f32; CB] {
    let mut v = [0.0; CB];
    if let Some(bias) = bias {
        v.copy_from_slice(&bias[b * CB..(b + 1) * CB]);
    }
    v
}

/// The register blocks of `8·V` pixels at `ox` of output row `r`, one per block of output channels
/// (`w` holds `cin` entries per block).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn blocks_at<const V: usize>(
    band: &Band<'_>,
    w: &[ChanWeights],
    bias: Option<&[f32]>,
    (r, ox): (usize, usize),
    out: &mut [f32],
) {
    for (b, wb) in w.chunks_exact(band.cin).enumerate() {
        block::<V>(band, wb, block_bias(bias, b), (r, ox, b * CB), out);
    }
}

/// The valid 3×3 correlation of a band (`cin` planes of `rows` rows of `win` floats) with packed
/// weights, plus `bias`, into `out` `[cout][rows − 2][win − 2]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn correlate(band: &Band<'_>, w: &[ChanWeights], bias: Option<&[f32]>, out: &mut [f32]) {
    let (cin, win) = (band.cin, band.win);
    let (rows_out, wout) = (band.rows - 2, win - 2);
    let blocks = w.len() / cin;
    assert!(band.data.len() >= cin * band.rows * win && out.len() >= blocks * CB * rows_out * wout);
    for r in 0..rows_out {
        let mut ox = 0;
        // Pixel blocks outside, channel blocks inside: the block's input stays in the L1 cache.
        while ox + 8 * NV <= wout {
            blocks_at::<NV>(band, w, bias, (r, ox), out);
            ox += 8 * NV;
        }
        // The rest in blocks of 16 and 8 pixels (fewer independent sums: slower per pixel).
        if ox + 16 <= wout {
            blocks_at::<2>(band, w, bias, (r, ox), out);
            ox += 16;
        }
        if ox + 8 <= wout {
            blocks_at::<1>(band, w, bias, (r, ox), out);
            ox += 8;
        }
        // The last pixels of the row, fewer than 8, one at a time.
        for px in ox..wout {
            for b in 0..blocks {
                let mut acc = block_bias(bias, b);
                for (chan, wc) in band.data.chunks_exact(band.rows * win).zip(&w[b * cin..]) {
                    for tap in 0..TAPS {
                        let x = chan[(r + tap / 3) * win + px + tap % 3];
                        for (a, &wv) in acc.iter_mut().zip(&wc[tap * CB..(tap + 1) * CB]) {
                            *a += x * wv;
                        }
                    }
                }
                for (c, a) in acc.into_iter().enumerate() {
                    out[((b * CB + c) * rows_out + r) * wout + px] = a;
                }
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn correlate(_: &Band<'_>, _: &[ChanWeights], _: Option<&[f32]>, _: &mut [f32]) {
    unreachable!("the direct kernels run only where `has_avx2_fma()`")
}

/// Output rows per band: the band's padded rows (all channels) fill about [`BAND_FLOATS`], at least
/// one row, at most 8.
fn band_rows(cin: usize, win: usize, rows: usize) -> usize {
    (BAND_FLOATS / (cin * win).max(1))
        .saturating_sub(2)
        .clamp(1, 8)
        .min(rows.max(1))
}

/// Runs [`correlate`], which needs AVX2 and FMA.
fn correlate_checked(band: &Band<'_>, w: &[ChanWeights], bias: Option<&[f32]>, out: &mut [f32]) {
    assert!(has_avx2_fma(), "the direct convolution needs AVX2 and FMA");
    // SAFETY: the CPU has AVX2 and FMA (asserted above), the only requirement of `correlate`.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        correlate(band, w, bias, out)
    };
    #[cfg(not(target_arch = "x86_64"))]
    correlate(band, w, bias, out);
}

/// Forward: `x` `[b, ci, h, w]`, `w` `[co, ci, 3, 3]`, optional bias `[co]`, to `[b, co, ho, wo]`;
/// with `elu`, ELU(α = 1) of the result. The geometry must be one [`takes_forward`] accepts.
pub(crate) fn forward(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    g: &ConvGeometry,
    elu: bool,
) -> Vec<f32> {
    assert!(
        takes_forward(g),
        "direct forward: unsupported geometry {g:?}"
    );
    let (ho, wo, win) = (g.ho(), g.wo(), g.w + 2 * g.pad);
    if ho == 0 || wo == 0 {
        return Vec::new();
    }
    let mut out = unfilled(g.b * g.co * ho * wo);
    let packed = pack(g.co, g.ci, |o, i, tap| w[(o * g.ci + i) * TAPS + tap]);
    let rows = band_rows(g.ci, win, ho);
    let in_b = g.ci * g.h * g.w;
    // One task per (image, band of rows), holding that band of every output plane: together
    // they partition `out`.
    let mut tasks = row_band_tasks(&mut out, g.co, (ho, wo), rows);
    tasks.par_iter_mut().for_each_init(
        || (Vec::new(), Vec::new()),
        |(band, tile): &mut (Vec<f32>, Vec<f32>), (b, i, pieces)| {
            let oy0 = *i * rows;
            let n = rows.min(ho - oy0);
            let x_b = &x[*b * in_b..(*b + 1) * in_b];
            fill_band(band, x_b, (g.h, g.w), g.pad, g.reflect, oy0, n + 2, g.ci);
            tile.resize(g.co * n * wo, 0.0);
            let view = Band {
                data: band,
                cin: g.ci,
                rows: n + 2,
                win,
            };
            correlate_checked(&view, &packed, bias, tile);
            assert_eq!(
                pieces.len(),
                g.co,
                "direct forward: a band per output plane"
            );
            for (piece, src) in pieces.iter_mut().zip(tile.chunks_exact(n * wo)) {
                // Panics unless the piece is the tile's `n × wo` pixels of its plane.
                let piece = write_slice(piece, src);
                if elu {
                    elu_in_place(piece);
                }
            }
        },
    );
    // SAFETY: the tasks partition `out`, and each wrote every one of its `co` pieces whole
    // (`write_slice` of an equally long tile row).
    unsafe { filled(out) }
}

/// Adds the gradient of one padded row `src` (`w + 2·pad` floats) onto the input row `dst` (`w`
/// floats) it was padded from: the inner columns directly, the padding columns onto the columns
/// they mirror (nothing for zeros).
fn fold_row(src: &[f32], dst: &mut [f32], pad: usize, reflect: bool) {
    let w = dst.len();
    for (d, &s) in dst.iter_mut().zip(&src[pad..pad + w]) {
        *d += s;
    }
    fold_padding_columns(src, dst, pad, reflect);
}

/// [`fold_row`] into a row not yet written: its inner columns, then the padding columns.
fn write_row(src: &[f32], dst: &mut [MaybeUninit<f32>], pad: usize, reflect: bool) {
    let w = dst.len();
    let dst = write_slice(dst, &src[pad..pad + w]);
    fold_padding_columns(src, dst, pad, reflect);
}

/// Adds the padding columns of the padded row `src` onto the columns of `dst` they mirror.
fn fold_padding_columns(src: &[f32], dst: &mut [f32], pad: usize, reflect: bool) {
    let w = dst.len();
    if reflect {
        for v in (0..pad).chain(pad + w..w + 2 * pad) {
            if let Some(ix) = source_index(v, pad, w, true) {
                dst[ix] += src[v];
            }
        }
    }
}

/// Input gradient `[b, ci, h, w]` from the gradient `dz` `[b, co, ho, wo]` before the activation:
/// the gradient of the padded input is the valid correlation of `dz` zero-padded by 2 with the
/// flipped kernel (input and output channels swapped), folded back onto the input (reflection
/// padding adds the padded rows and columns onto the pixels they mirror). The geometry must be one
/// [`takes_grad_input`] accepts.
pub(crate) fn grad_input(w: &[f32], dz: &[f32], g: &ConvGeometry) -> Vec<f32> {
    assert!(
        takes_grad_input(g),
        "direct input gradient: unsupported geometry {g:?}"
    );
    let (ho, wo) = (g.ho(), g.wo());
    let (hp, wp) = (g.h + 2 * g.pad, g.w + 2 * g.pad);
    if ho == 0 || wo == 0 || g.h == 0 || g.w == 0 {
        return vec![0.0; g.b * g.ci * g.h * g.w];
    }
    let mut dx = unfilled(g.b * g.ci * g.h * g.w);
    // Output channel o = input channel of the convolution, input channel i = its output channel,
    // tap flipped in both axes.
    let packed = pack(g.ci, g.co, |o, i, tap| {
        w[(i * g.ci + o) * TAPS + (TAPS - 1 - tap)]
    });
    let win = wo + 4;
    let out_b = g.co * ho * wo;
    // The padded row u = iy + pad of every input row iy, by bands of input rows.
    let rows = band_rows(g.co, win, g.h);
    let mut tasks = row_band_tasks(&mut dx, g.ci, (g.h, g.w), rows);
    let padded_rows = |band: &mut Vec<f32>, tile: &mut Vec<f32>, b: usize, u0: usize, n: usize| {
        // Padded-input rows u0 .. u0 + n read dz rows u0 − 2 .. u0 + n (zero outside).
        let dz_b = &dz[b * out_b..(b + 1) * out_b];
        fill_band(band, dz_b, (ho, wo), 2, false, u0, n + 2, g.co);
        tile.resize(g.ci * n * wp, 0.0);
        let view = Band {
            data: band,
            cin: g.co,
            rows: n + 2,
            win,
        };
        correlate_checked(&view, &packed, None, tile);
    };
    tasks.par_iter_mut().for_each_init(
        || (Vec::new(), Vec::new()),
        |(band, tile): &mut (Vec<f32>, Vec<f32>), (b, i, pieces)| {
            let iy0 = *i * rows;
            let n = rows.min(g.h - iy0);
            padded_rows(band, tile, *b, iy0 + g.pad, n);
            assert_eq!(
                pieces.len(),
                g.ci,
                "direct input gradient: a band per input plane"
            );
            for (piece, src) in pieces.iter_mut().zip(tile.chunks_exact(n * wp)) {
                assert_eq!(
                    piece.len(),
                    n * g.w,
                    "direct input gradient: band of n rows"
                );
                for (dst, s) in piece.chunks_exact_mut(g.w).zip(src.chunks_exact(wp)) {
                    write_row(s, dst, g.pad, g.reflect);
                }
            }
        },
    );
    // SAFETY: the tasks partition `dx`, and each wrote every row of each of its `ci` pieces
    // (`n` rows of `w`, each written whole by `write_row`).
    let mut dx = unsafe { filled(dx) };
    // With reflection, the padding rows' gradients go onto the rows they mirror: each padding row's
    // gradient computed in parallel, then added in a fixed order (the same as one at a time).
    if g.reflect {
        let rows: Vec<(usize, usize, usize)> = (0..g.b)
            .flat_map(|b| {
                (0..g.pad)
                    .chain(g.pad + g.h..hp)
                    .filter_map(move |u| Some((b, u, source_index(u, g.pad, g.h, true)?)))
            })
            .collect();
        let tiles: Vec<Vec<f32>> = rows
            .par_iter()
            .map_init(Vec::new, |band, &(b, u, _)| {
                let mut tile = Vec::new();
                padded_rows(band, &mut tile, b, u, 1);
                tile
            })
            .collect();
        let plane = g.h * g.w;
        for (&(b, _, iy), tile) in rows.iter().zip(&tiles) {
            let dx_b = &mut dx[b * g.ci * plane..(b + 1) * g.ci * plane];
            for (dst, s) in dx_b.chunks_exact_mut(plane).zip(tile.chunks_exact(wp)) {
                fold_row(s, &mut dst[iy * g.w..(iy + 1) * g.w], g.pad, true);
            }
        }
    }
    dx
}

#[cfg(test)]
mod tests {
    use super::super::conv2d_cpu::{self, square};
    use super::*;

    fn values(n: usize, f: f64) -> Vec<f32> {
        (0..n).map(|i| ((i as f64 * f).sin()) as f32).collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    }

    /// The direct forward and input gradient give the im2col + GEMM results: widths with 24-pixel
    /// blocks, 8-pixel blocks and single pixels left over, zero and reflection padding 0–2, several
    /// bands, the padding rows of the reflection folded back.
    #[test]
    fn direct_kernels_match_im2col() {
        if !has_avx2_fma() {
            eprintln!("no AVX2 + FMA: the direct kernels are not used on this CPU");
            return;
        }
        for (dims, hw, pad, reflect) in [
            ((2, 4, 8), (9, 7), 1, true),
            ((1, 8, 4), (6, 35), 1, false),
            ((2, 12, 4), (5, 57), 1, true),
            ((1, 4, 4), (4, 26), 0, false),
            ((1, 8, 12), (7, 33), 2, true),
            ((1, 4, 4), (3, 3), 1, true),
            ((1, 16, 8), (40, 50), 1, true),
        ] {
            let g = square(dims, hw, 3, (1, pad, reflect));
            let x = values(g.b * g.ci * g.h * g.w, 0.37);
            let w = values(g.co * g.ci * 9, 0.53);
            let bias = values(g.co, 0.9);
            let dz = values(g.b * g.co * g.ho() * g.wo(), 0.71);
            let scale = (g.ci * 9) as f32 * 1e-6;
            for elu in [false, true] {
                let want = conv2d_cpu::forward_im2col(&x, &w, Some(&bias), &g, elu);
                let got = forward(&x, &w, Some(&bias), &g, elu);
                let d = max_diff(&got, &want);
                assert!(d < scale, "forward {g:?} elu {elu}: {d}");
            }
            let want = conv2d_cpu::grad_input_im2col(&w, &dz, &g);
            let got = grad_input(&w, &dz, &g);
            let d = max_diff(&got, &want);
            assert!(d < (g.co * 9) as f32 * 4e-6, "input gradient {g:?}: {d}");
        }
    }

    /// The direct kernels give the same bits on 1, 2, 3 or 8 threads (every output is computed by
    /// one task, the reflection's padding rows added in a fixed order).
    #[test]
    fn direct_results_do_not_depend_on_the_thread_count() {
        if !has_avx2_fma() {
            eprintln!("no AVX2 + FMA: the direct kernels are not used on this CPU");
            return;
        }
        let g = square((3, 8, 8), (30, 40), 3, (1, 1, true));
        let x = values(g.b * g.ci * g.h * g.w, 0.37);
        let w = values(g.co * g.ci * 9, 0.53);
        let dz: Vec<f32> = values(g.b * g.co * g.ho() * g.wo(), 0.71)
            .into_iter()
            .map(|v| v * 1e3)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("thread pool");
            pool.install(|| (forward(&x, &w, None, &g, true), grad_input(&w, &dz, &g)))
        };
        let one = run(1);
        for threads in [2, 3, 8] {
            let other = run(threads);
            assert!(one.0 == other.0, "forward on {threads} threads");
            assert!(one.1 == other.1, "input gradient on {threads} threads");
        }
    }

    #[test]
    fn bands_cover_the_rows() {
        assert_eq!(band_rows(16, 642, 192), 4);
        assert_eq!(band_rows(512, 322, 96), 1);
        assert_eq!(band_rows(1, 10, 3), 3);
        let mut data = vec![0.0; 2 * 3 * 5 * 4];
        let tasks = row_band_tasks(&mut data, 3, (5, 4), 2);
        assert_eq!(tasks.len(), 2 * 3);
        assert!(tasks
            .iter()
            .all(|(_, i, p)| p.len() == 3
                && p.iter().all(|s| s.len() == if *i == 2 { 4 } else { 8 })));
    }
}
