//! The direct 3×3 stride-1 convolution without im2col, for convolutions with fewer output channels than
//! one register block (the networks' disparity and uncertainty heads: 1 channel at each scale). There the
//! im2col + GEMM path multiplies a 1-row matrix (forward) or forms an outer product (input gradient), which
//! the GEMM's microkernels handle badly; the direct kernel took the heads' forward + backward about 2×
//! faster (bench/README.md, "The direct kernel").
//!
//! The kernel is a *valid* convolution of a padded stack: `ci` planes of `hp` rows with row stride `rs`
//! (`hp − 2` output rows of `wo` columns; row stride `rs ≥ round_up(wo, 8) + 2`, the columns past the data
//! zero), with weights `[co, ci, 3, 3]`, into `co` output planes of `(hp − 2) × wo`. The padding of the
//! layer is done when the stack is built: the forward pads the input by 1 (zeros or reflection), and the
//! input gradient is the same valid convolution of the output gradient padded by 2 with zeros, with the
//! weights flipped and transposed, followed by folding the padded border back onto the pixels it was read
//! from (the adjoint of the padding). The weight gradient is a dot product of whole rows per output
//! channel, input channel and tap.
//!
//! On x86-64 with AVX2 and FMA, f32 runs a register-blocked kernel: 4 output channels × 16 columns in
//! 8 vector accumulators, one broadcast weight per channel and tap and 2 unaligned input loads per tap.
//! Every other case runs the scalar loops of [`valid3x3_scalar`], which the tests compare it with.
//!
//! `MDD_CONV3X3_DIRECT=0` turns the direct kernel off (every convolution through im2col + GEMM) and
//! `MDD_CONV3X3_DIRECT=1` uses it for every 3×3 stride-1 padding-1 convolution: switches for benchmarking
//! the two paths against each other, read once per process.

use super::conv2d_cpu::{source_index, ConvGeometry};
use super::cpu_kernel::Real;
use rayon::prelude::*;

/// Output channels of one register block.
pub(crate) const CB: usize = 4;
/// Columns of one wide tile (two 8-lane vectors).
const TILE: usize = 16;

/// A padded stack of planes: `planes` of `hp` rows with row stride `rs`.
pub(crate) struct Padded<T> {
    pub data: Vec<T>,
    pub planes: usize,
    pub hp: usize,
    pub rs: usize,
    /// Output columns of the valid convolution of this stack.
    pub wo: usize,
}

impl<T: Real> Padded<T> {
    /// A zeroed stack for a valid convolution with `wo` output columns.
    fn zeros(planes: usize, hp: usize, wo: usize) -> Self {
        let rs = wo.div_ceil(8) * 8 + 2;
        Padded {
            data: vec![T::ZERO; planes * hp * rs],
            planes,
            hp,
            rs,
            wo,
        }
    }

    fn plane(&self) -> usize {
        self.hp * self.rs
    }
}

/// The weights in the order the kernel reads them: per block of `CB` output channels, per input channel
/// and tap, the block's `CB` values (channels past `co` zero).
fn pack<T: Real>(w: &[T], co: usize, ci: usize) -> Vec<T> {
    let blocks = co.div_ceil(CB);
    let mut out = vec![T::ZERO; blocks * ci * 9 * CB];
    for o in 0..co {
        let (blk, lane) = (o / CB, o % CB);
        for c in 0..ci {
            for t in 0..9 {
                out[((blk * ci + c) * 9 + t) * CB + lane] = w[(o * ci + c) * 9 + t];
            }
        }
    }
    out
}

/// One block of up to `CB` output planes (`out`, `n·(hp−2)·wo` values for `n = out.len()/plane` channels
/// starting at channel `blk·CB`), each starting from its bias.
fn block<T: Real>(x: &Padded<T>, wpk: &[T], blk: usize, bias: Option<&[T]>, out: &mut [T]) {
    let ho = x.hp - 2;
    let oplane = ho * x.wo;
    let n = out.len() / oplane;
    let ci = x.planes;
    let wblk = &wpk[blk * ci * 9 * CB..(blk + 1) * ci * 9 * CB];
    let mut b = [T::ZERO; CB];
    if let Some(bias) = bias {
        b[..n].copy_from_slice(&bias[blk * CB..blk * CB + n]);
    }
    T::valid3x3_block(x, wblk, &b, out, n);
}

/// The scalar kernel of one block (any float type, any CPU): row by row, one tap at a time over a whole
/// output row, which compilers vectorise.
pub(crate) fn valid3x3_scalar<T: Real>(
    x: &Padded<T>,
    wblk: &[T],
    bias: &[T; CB],
    out: &mut [T],
    n: usize,
) {
    let (ho, wo, rs, plane) = (x.hp - 2, x.wo, x.rs, x.plane());
    for (lane, op) in out.chunks_exact_mut(ho * wo).take(n).enumerate() {
        for (y, orow) in op.chunks_exact_mut(wo).enumerate() {
            orow.fill(bias[lane]);
            for c in 0..x.planes {
                for ky in 0..3 {
                    let r = c * plane + (y + ky) * rs;
                    for kx in 0..3 {
                        let wv = wblk[(c * 9 + ky * 3 + kx) * CB + lane];
                        let src = &x.data[r + kx..r + kx + wo];
                        for (o, &s) in orow.iter_mut().zip(src) {
                            *o += wv * s;
                        }
                    }
                }
            }
        }
    }
}

/// The AVX2 + FMA kernel of one block (f32).
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2 {
    use super::{Padded, CB, TILE};
    use std::arch::x86_64::*;

    /// Whether this CPU can run [`valid3x3_block`].
    pub fn available() -> bool {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }

    /// The block of [`super::valid3x3_scalar`], in tiles of `XV` vectors of 8 columns; the last tile of
    /// each row is computed in full (the stack's row stride leaves room for it) and stored in part.
    /// Callable only where AVX2 and FMA are available ([`available`]).
    #[target_feature(enable = "avx2,fma")]
    pub fn valid3x3_block(
        x: &Padded<f32>,
        wblk: &[f32],
        bias: &[f32; CB],
        out: &mut [f32],
        n: usize,
    ) {
        let wo = x.wo;
        assert!(x.rs >= wo.div_ceil(8) * 8 + 2 && x.data.len() >= x.planes * x.hp * x.rs);
        assert!(wblk.len() >= x.planes * 9 * CB && out.len() >= n * (x.hp - 2) * wo && n <= CB);
        let mut buf = [[0f32; TILE]; CB];
        // Row by row, so that the three input rows of each channel stream through the cache once and the
        // next output row finds two of them there.
        for y in 0..x.hp - 2 {
            let mut x0 = 0;
            while x0 < wo {
                // x0 is a multiple of 8, so a tile of 8·XV columns never passes round_up(wo, 8).
                if wo - x0 > 8 {
                    tile::<2>(x, wblk, bias, out, n, y, x0, &mut buf);
                    x0 += TILE;
                } else {
                    tile::<1>(x, wblk, bias, out, n, y, x0, &mut buf);
                    x0 += 8;
                }
            }
        }
    }

    /// 8 values from the start of `v` (which the type says has them).
    #[target_feature(enable = "avx2,fma")]
    fn load(v: &[f32; 8]) -> __m256 {
        // SAFETY: `v` holds the 8 floats read (unaligned loads need no alignment).
        unsafe { _mm256_loadu_ps(v.as_ptr()) }
    }

    /// Columns `x0..x0 + 8·XV` (clipped to `wo` when stored) of output row `y` of the block.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    fn tile<const XV: usize>(
        x: &Padded<f32>,
        wblk: &[f32],
        bias: &[f32; CB],
        out: &mut [f32],
        n: usize,
        y: usize,
        x0: usize,
        buf: &mut [[f32; TILE]; CB],
    ) {
        let (ho, wo, rs, plane) = (x.hp - 2, x.wo, x.rs, x.hp * x.rs);
        let keep = (wo - x0).min(8 * XV);
        let mut acc = [[_mm256_setzero_ps(); XV]; CB];
        for (a, &b) in acc.iter_mut().zip(bias) {
            *a = [_mm256_set1_ps(b); XV];
        }
        let [mut a0, mut a1, mut a2, mut a3] = acc;
        for c in 0..x.planes {
            let wc: &[f32; 9 * CB] = wblk[c * 9 * CB..(c + 1) * 9 * CB]
                .try_into()
                .expect("36 weights per channel");
            for ky in 0..3 {
                let at = c * plane + (y + ky) * rs + x0;
                // The 8·XV + 2 columns the three taps of this row read.
                let row = &x.data[at..at + 8 * XV + 2];
                for kx in 0..3 {
                    let t = (ky * 3 + kx) * CB;
                    let w0 = _mm256_broadcast_ss(&wc[t]);
                    let w1 = _mm256_broadcast_ss(&wc[t + 1]);
                    let w2 = _mm256_broadcast_ss(&wc[t + 2]);
                    let w3 = _mm256_broadcast_ss(&wc[t + 3]);
                    for j in 0..XV {
                        let s = kx + 8 * j;
                        let v = load(row[s..s + 8].try_into().expect("8 columns"));
                        a0[j] = _mm256_fmadd_ps(w0, v, a0[j]);
                        a1[j] = _mm256_fmadd_ps(w1, v, a1[j]);
                        a2[j] = _mm256_fmadd_ps(w2, v, a2[j]);
                        a3[j] = _mm256_fmadd_ps(w3, v, a3[j]);
                    }
                }
            }
        }
        let acc = [a0, a1, a2, a3];
        for (o, acc) in acc.iter().enumerate().take(n) {
            for (j, a) in acc.iter().enumerate() {
                let dst: &mut [f32; 8] = (&mut buf[o][8 * j..8 * j + 8])
                    .try_into()
                    .expect("8 columns");
                // SAFETY: `dst` holds the 8 floats written.
                unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), *a) };
            }
            let at = o * ho * wo + y * wo + x0;
            out[at..at + keep].copy_from_slice(&buf[o][..keep]);
        }
    }
}

/// The valid 3×3 convolution of a padded stack with `w` `[co, ci, 3, 3]` into `out` (`co` planes of
/// `(hp − 2) × wo`, overwritten), each plane starting from its bias; blocks of output channels in parallel.
fn valid3x3<T: Real>(x: &Padded<T>, w: &[T], co: usize, bias: Option<&[T]>, out: &mut [T]) {
    let oplane = (x.hp - 2) * x.wo;
    debug_assert_eq!(out.len(), co * oplane);
    let wpk = pack(w, co, x.planes);
    out.par_chunks_mut(CB * oplane)
        .enumerate()
        .for_each(|(blk, o)| block(x, &wpk, blk, bias, o));
}

/// Whether the direct kernel runs this convolution: 3×3, stride 1, padding 1, and at most one register
/// block of output channels (unless `MDD_CONV3X3_DIRECT` says otherwise). With more channels the direct
/// kernel was not faster than im2col + GEMM (16 → 16 channels at 640×192: about the same).
pub(crate) fn applies(g: &ConvGeometry) -> bool {
    let shape = g.kh == 3 && g.kw == 3 && g.stride == 1 && g.pad == 1;
    static MODE: std::sync::OnceLock<Option<bool>> = std::sync::OnceLock::new();
    let mode = *MODE.get_or_init(|| match std::env::var("MDD_CONV3X3_DIRECT").as_deref() {
        Ok("0") => Some(false),
        Ok("1") => Some(true),
        _ => None,
    });
    shape && mode.unwrap_or(g.co <= CB)
}

/// One batch element `[ci, h, w]` padded by 1 (zeros or reflection, as the layer pads).
fn pad_input<T: Real>(x_b: &[T], g: &ConvGeometry) -> Padded<T> {
    let plane = g.h * g.w;
    let rows: Vec<Option<usize>> = (0..g.h + 2)
        .map(|r| source_index(r, 1, g.h, g.reflect))
        .collect();
    let cols = [
        source_index(0, 1, g.w, g.reflect),
        source_index(g.w + 1, 1, g.w, g.reflect),
    ];
    let mut xp = Padded::zeros(g.ci, g.h + 2, g.w);
    let (rs, pp) = (xp.rs, xp.plane());
    xp.data
        .par_chunks_mut(pp)
        .zip(x_b.par_chunks(plane))
        .for_each(|(dst, src)| {
            for (r, sr) in rows.iter().enumerate() {
                let Some(sr) = *sr else { continue };
                let line = &src[sr * g.w..(sr + 1) * g.w];
                let d = &mut dst[r * rs..r * rs + g.w + 2];
                d[1..=g.w].copy_from_slice(line);
                for (c, sc) in [0, g.w + 1].into_iter().zip(cols) {
                    d[c] = sc.map_or(T::ZERO, |sc| line[sc]);
                }
            }
        });
    xp
}

/// Forward of a 3×3 stride-1 padding-1 convolution by the direct kernel: `x` `[b, ci, h, w]` to
/// `[b, co, h, w]` (before any activation).
pub(crate) fn forward<T: Real>(x: &[T], w: &[T], bias: Option<&[T]>, g: &ConvGeometry) -> Vec<T> {
    let plane = g.h * g.w;
    let mut out = vec![T::ZERO; g.b * g.co * plane];
    for (x_b, out_b) in x
        .chunks_exact(g.ci * plane)
        .zip(out.chunks_exact_mut(g.co * plane))
    {
        valid3x3(&pad_input(x_b, g), w, g.co, bias, out_b);
    }
    out
}

/// `Σ a·b` over two rows of equal length, in 8 partial sums (which compilers vectorise).
fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    let mut lanes = [T::ZERO; 8];
    let (ac, ar) = a.as_chunks::<8>();
    let (bc, br) = b.as_chunks::<8>();
    for (ca, cb) in ac.iter().zip(bc) {
        for ((l, &x), &y) in lanes.iter_mut().zip(ca).zip(cb) {
            *l += x * y;
        }
    }
    let mut s = T::ZERO;
    for (&x, &y) in ar.iter().zip(br) {
        s += x * y;
    }
    lanes.into_iter().fold(s, |acc, l| acc + l)
}

/// Weight gradient `[co, ci, 3, 3]` of a 3×3 stride-1 padding-1 convolution from the input and the
/// gradient `dz` before the activation: `dW[o, c, ky, kx] = Σ_(y, x) dz[o, y, x]·xp[c, y + ky, x + kx]`,
/// each as dot products of whole rows (no im2col columns), the input channels in parallel.
pub(crate) fn grad_weight<T: Real>(x: &[T], dz: &[T], g: &ConvGeometry) -> Vec<T> {
    let plane = g.h * g.w;
    let mut dw = vec![T::ZERO; g.co * g.ci * 9];
    for (x_b, dz_b) in x
        .chunks_exact(g.ci * plane)
        .zip(dz.chunks_exact(g.co * plane))
    {
        let xp = pad_input(x_b, g);
        let (rs, pp) = (xp.rs, xp.plane());
        let per_channel: Vec<Vec<T>> = xp
            .data
            .par_chunks(pp)
            .map(|xc| {
                let mut acc = vec![T::ZERO; g.co * 9];
                for (o, dzo) in dz_b.chunks_exact(plane).enumerate() {
                    for (y, dzr) in dzo.chunks_exact(g.w).enumerate() {
                        for ky in 0..3 {
                            let r = (y + ky) * rs;
                            for kx in 0..3 {
                                acc[o * 9 + ky * 3 + kx] += dot(dzr, &xc[r + kx..r + kx + g.w]);
                            }
                        }
                    }
                }
                acc
            })
            .collect();
        for (c, acc) in per_channel.iter().enumerate() {
            for o in 0..g.co {
                for t in 0..9 {
                    dw[(o * g.ci + c) * 9 + t] += acc[o * 9 + t];
                }
            }
        }
    }
    dw
}

/// Input gradient `[b, ci, h, w]` of a 3×3 stride-1 padding-1 convolution from the gradient `dz`
/// `[b, co, h, w]` before the activation: the valid convolution of `dz` padded by 2 with zeros, with the
/// weights flipped and transposed, gives the gradient of the padded input, whose border is then added onto
/// the pixels the padding copied (nothing, for zero padding).
pub(crate) fn grad_input<T: Real>(w: &[T], dz: &[T], g: &ConvGeometry) -> Vec<T> {
    let (h, wd) = (g.h, g.w);
    let (plane, pplane) = (h * wd, (h + 2) * (wd + 2));
    // W'[ci, co, a, b] = W[co, ci, 2 − a, 2 − b].
    let mut wt = vec![T::ZERO; w.len()];
    for o in 0..g.co {
        for c in 0..g.ci {
            for t in 0..9 {
                wt[(c * g.co + o) * 9 + (8 - t)] = w[(o * g.ci + c) * 9 + t];
            }
        }
    }
    let rows: Vec<Option<usize>> = (0..h + 2)
        .map(|r| source_index(r, 1, h, g.reflect))
        .collect();
    let cols: Vec<Option<usize>> = (0..wd + 2)
        .map(|c| source_index(c, 1, wd, g.reflect))
        .collect();
    let mut dx = vec![T::ZERO; g.b * g.ci * plane];
    let mut dxp = vec![T::ZERO; g.ci * pplane];
    for (dz_b, dx_b) in dz
        .chunks_exact(g.co * plane)
        .zip(dx.chunks_exact_mut(g.ci * plane))
    {
        let mut dyp = Padded::zeros(g.co, h + 4, wd + 2);
        let (rs, pp) = (dyp.rs, dyp.plane());
        dyp.data
            .par_chunks_mut(pp)
            .zip(dz_b.par_chunks(plane))
            .for_each(|(dst, src)| {
                for y in 0..h {
                    let at = (y + 2) * rs + 2;
                    dst[at..at + wd].copy_from_slice(&src[y * wd..(y + 1) * wd]);
                }
            });
        valid3x3(&dyp, &wt, g.ci, None, &mut dxp);
        dx_b.par_chunks_mut(plane)
            .zip(dxp.par_chunks(pplane))
            .for_each(|(dst, src)| {
                for (r, sr) in rows.iter().enumerate() {
                    let Some(sr) = *sr else { continue };
                    let line = &src[r * (wd + 2)..(r + 1) * (wd + 2)];
                    let d = &mut dst[sr * wd..(sr + 1) * wd];
                    for (c, sc) in cols.iter().enumerate() {
                        if let Some(sc) = *sc {
                            d[sc] += line[c];
                        }
                    }
                }
            });
    }
    dx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stack(planes: usize, hp: usize, wo: usize, seed: f64) -> Padded<f32> {
        let mut p = Padded::<f32>::zeros(planes, hp, wo);
        let (rs, n) = (p.rs, wo + 2);
        for (i, v) in p.data.iter_mut().enumerate() {
            if i % rs < n {
                *v = ((i as f64 * 0.37 + seed).sin()) as f32;
            }
        }
        p
    }

    /// The vector kernel gives the scalar kernel's values for every tile it uses (16 and 8 columns, rows
    /// that end in part of one: widths 20, 53, 5) and for partial channel blocks.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_kernel_matches_the_scalar_one() {
        if !avx2::available() {
            eprintln!("no AVX2 + FMA on this CPU: the vector kernel is not used here");
            return;
        }
        for (ci, hp, wo, n) in [
            (3, 5, 24, 4),
            (5, 4, 20, 3),
            (2, 6, 53, 1),
            (7, 3, 5, 2),
            (1, 7, 70, 4),
        ] {
            let x = stack(ci, hp, wo, 0.1);
            let w: Vec<f32> = (0..ci * 9 * CB).map(|i| (i as f32 * 0.71).cos()).collect();
            let bias = [0.5, -0.25, 0.125, 1.0];
            let mut want = vec![0f32; n * (hp - 2) * wo];
            let mut got = vec![f32::NAN; want.len()];
            valid3x3_scalar(&x, &w, &bias, &mut want, n);
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { avx2::valid3x3_block(&x, &w, &bias, &mut got, n) };
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - e).abs() <= 1e-5 * (1.0 + e.abs()),
                    "{ci} {hp} {wo} {n} @{i}: {g} vs {e}"
                );
            }
        }
    }

    /// A 1-channel case worked by hand: a 3×3 stack of ones with weights 1..9 gives 45 plus the bias.
    #[test]
    fn one_pixel_by_hand() {
        let mut x = Padded::<f64>::zeros(1, 3, 1);
        for r in 0..3 {
            for c in 0..3 {
                x.data[r * x.rs + c] = 1.0;
            }
        }
        let w: Vec<f64> = (1..=9).map(f64::from).collect();
        let mut out = vec![0.0];
        valid3x3(&x, &w, 1, Some(&[0.5]), &mut out);
        assert_eq!(out, [45.5]);
    }
}
