//! Resizing images to the training resolution, and depth maps / masks by nearest neighbour.
//!
//! Images ([`resize_rgb8`], for the datasets and `predict`) go through Pillow's `ANTIALIAS` (`Image.LANCZOS`)
//! resampler, the one Monodepth2 resizes its inputs with, reproduced in Pillow's own integer arithmetic:
//! coefficients computed in f64 and rounded to 22-bit fixed point, a horizontal then a vertical pass, each
//! rounded and clamped to 8 bits. So the frames are the bytes Monodepth2's `ToTensor` sees, divided by 255;
//! `common/tests/data_resize_pillow.rs` checks them against Pillow's output on a fixture Pillow made.
//!
//! The filter is a separable Lanczos-3: output pixel `i` is centred on input coordinate `(i + 0.5)·in/out`
//! (pixel-area alignment, the `align_corners = False` convention), and when shrinking the kernel is widened by
//! `in/out` so it averages over the input pixels it covers. Equal sizes return the input unchanged.
//!
//! Intrinsics scale consistently with this alignment: `fx' = fx·s` and `cx' = (cx + 0.5)·s − 0.5`
//! (see [`crate::data::calib::scale_intrinsics`]).

use super::image::{DepthMap, Mask, Rgb8};

const LANCZOS_SUPPORT: f64 = 3.0;

/// Pillow's `sinc_filter` (exactly 1 at 0).
fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = x * std::f64::consts::PI;
        px.sin() / px
    }
}

/// Pillow's `lanczos_filter`: the window is `[-3, 3)`.
fn lanczos3(x: f64) -> f64 {
    if (-LANCZOS_SUPPORT..LANCZOS_SUPPORT).contains(&x) {
        sinc(x) * sinc(x / LANCZOS_SUPPORT)
    } else {
        0.0
    }
}

/// Fixed-point bits of Pillow's 8-bit resampling (`PRECISION_BITS` of `libImaging/Resample.c`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// One pass's coefficients as Pillow computes them (`precompute_coeffs` + `normalize_coeffs_8bpc`): for
/// output index `i`, taps `k[i·ksize ..][..len[i]]` apply to input indices `first[i] ..`.
struct FixedTaps {
    ksize: usize,
    first: Vec<usize>,
    len: Vec<usize>,
    k: Vec<i32>,
}

fn fixed_taps(input: usize, output: usize) -> FixedTaps {
    let scale = input as f64 / output as f64;
    let filterscale = scale.max(1.0);
    let support = LANCZOS_SUPPORT * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut first = Vec::with_capacity(output);
    let mut len = Vec::with_capacity(output);
    let mut k = vec![0i32; output * ksize];
    let ss = 1.0 / filterscale;
    let mut w = vec![0f64; ksize];
    for i in 0..output {
        let center = (i as f64 + 0.5) * scale;
        // C's `(int)` truncates towards zero, as `as i64` does.
        let lo = ((center - support + 0.5) as i64).max(0) as usize;
        let hi = ((center + support + 0.5) as i64).min(input as i64) as usize;
        let n = hi.saturating_sub(lo).min(ksize);
        let mut sum = 0.0;
        for (x, wx) in w[..n].iter_mut().enumerate() {
            *wx = lanczos3(((x + lo) as f64 - center + 0.5) * ss);
            sum += *wx;
        }
        let one = f64::from(1u32 << PRECISION_BITS);
        for (dst, &wx) in k[i * ksize..][..n].iter_mut().zip(&w[..n]) {
            let wx = if sum != 0.0 { wx / sum } else { wx };
            *dst = if wx < 0.0 {
                (-0.5 + wx * one) as i32
            } else {
                (0.5 + wx * one) as i32
            };
        }
        first.push(lo);
        len.push(n);
    }
    FixedTaps {
        ksize,
        first,
        len,
        k,
    }
}

// The sums below never wrap: the taps of one output sum to 1 (2^22 in fixed point) and their absolute values
// to less than 2 (Lanczos-3's negative lobes; the unit test below checks it), so |sum| < 255 · 2 · 2^22 + 2^21
// < 2^31. They are written as wrapping operations so that builds with overflow checks vectorise them too.

/// Pillow's `clip8`: a fixed-point sum back to 8 bits, clamped.
#[inline]
fn clip8(v: i32) -> u8 {
    if v >= (1 << PRECISION_BITS << 8) {
        255
    } else if v <= 0 {
        0
    } else {
        (v >> PRECISION_BITS) as u8
    }
}

/// Input rows the horizontal pass takes at once: their pixels are regrouped column by column, so that each
/// tap multiplies `ROWS × 3` neighbouring values (one vector operation) instead of 3.
const ROWS: usize = 8;

/// The horizontal pass over rows `rows` of `src` (interleaved RGB, `sw` wide): `rows.len() × w` pixels.
fn horizontal_rgb8(src: &[u8], sw: usize, rows: std::ops::Range<usize>, w: usize) -> Vec<u8> {
    let t = fixed_taps(sw, w);
    let nrows = rows.len();
    let mut out = vec![0u8; nrows * w * 3];
    // cols[(x · ROWS + r) · 3 + c]: pixel x of the block's row r.
    let mut cols = vec![0u8; sw * ROWS * 3];
    let half = 1i32 << (PRECISION_BITS - 1);
    for block in (0..nrows).step_by(ROWS) {
        let n = ROWS.min(nrows - block);
        for r in 0..n {
            let y = rows.start + block + r;
            let line = &src[y * sw * 3..(y + 1) * sw * 3];
            for (x, px) in line.chunks_exact(3).enumerate() {
                cols[(x * ROWS + r) * 3..][..3].copy_from_slice(px);
            }
        }
        // Rows n.. of a last, partial block hold stale values; their sums are not written.
        for x in 0..w {
            let k = &t.k[x * t.ksize..][..t.len[x]];
            let taps = &cols[t.first[x] * ROWS * 3..][..k.len() * ROWS * 3];
            let mut acc = [half; ROWS * 3];
            for (&kx, col) in k.iter().zip(taps.chunks_exact(ROWS * 3)) {
                for (a, &p) in acc.iter_mut().zip(col) {
                    *a = a.wrapping_add(i32::from(p).wrapping_mul(kx));
                }
            }
            for (r, sums) in acc.chunks_exact(3).take(n).enumerate() {
                let px = &mut out[((block + r) * w + x) * 3..][..3];
                for (o, &v) in px.iter_mut().zip(sums) {
                    *o = clip8(v);
                }
            }
        }
    }
    out
}

/// The vertical pass: `src` (interleaved RGB, `w` wide, its row 0 is input row `offset`) to `h` rows.
fn vertical_rgb8(src: &[u8], w: usize, sh: usize, offset: usize, h: usize) -> Vec<u8> {
    let t = fixed_taps(sh, h);
    let n = w * 3;
    let mut out = vec![0u8; h * n];
    let mut acc = vec![0i32; n];
    for (y, row) in out.chunks_exact_mut(n).enumerate() {
        acc.fill(1 << (PRECISION_BITS - 1));
        let k = &t.k[y * t.ksize..][..t.len[y]];
        for (j, &ky) in k.iter().enumerate() {
            let line = &src[(t.first[y] + j - offset) * n..][..n];
            for (a, &p) in acc.iter_mut().zip(line) {
                *a = a.wrapping_add(i32::from(p).wrapping_mul(ky));
            }
        }
        for (o, &a) in row.iter_mut().zip(&acc) {
            *o = clip8(a);
        }
    }
    out
}

/// Resizes an 8-bit RGB image to `w × h` the way Pillow's `Image.resize(size, Image.LANCZOS)` does, to the
/// byte (see the module docs). A dimension that keeps its size is not resampled, as in Pillow.
pub fn resize_rgb8(img: &Rgb8, w: usize, h: usize) -> Rgb8 {
    if (img.w, img.h) == (w, h) {
        return img.clone();
    }
    if img.w == 0 || img.h == 0 || w == 0 || h == 0 {
        return Rgb8 {
            w,
            h,
            data: vec![0; w * h * 3],
        };
    }
    let data = if img.w == w {
        vertical_rgb8(&img.data, w, img.h, 0, h)
    } else if img.h == h {
        horizontal_rgb8(&img.data, img.w, 0..img.h, w)
    } else {
        // Only the input rows the vertical pass reads go through the horizontal one (as in Pillow).
        let tv = fixed_taps(img.h, h);
        let first = tv.first[0];
        let last = tv.first[h - 1] + tv.len[h - 1];
        let tmp = horizontal_rgb8(&img.data, img.w, first..last, w);
        vertical_rgb8(&tmp, w, img.h, first, h)
    };
    Rgb8 { w, h, data }
}

/// The input index sampled by output index `i` under nearest-neighbour resizing.
#[inline]
fn nearest_index(i: usize, input: usize, output: usize) -> usize {
    (((i as f64 + 0.5) * input as f64 / output as f64).floor() as usize).min(input - 1)
}

/// Nearest-neighbour resampling of a row-major plane.
fn resize_nearest_plane<T: Copy>(src: &[T], sw: usize, sh: usize, w: usize, h: usize) -> Vec<T> {
    let cols: Vec<usize> = (0..w).map(|x| nearest_index(x, sw, w)).collect();
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &src[nearest_index(y, sh, h) * sw..][..sw];
        out.extend(cols.iter().map(|&x| row[x]));
    }
    out
}

/// Resizes a depth map by nearest neighbour (no interpolation across depth edges or holes).
pub fn resize_depth_nearest(depth: &DepthMap, w: usize, h: usize) -> DepthMap {
    if depth.w == w && depth.h == h {
        return depth.clone();
    }
    DepthMap {
        h,
        w,
        data: resize_nearest_plane(&depth.data, depth.w, depth.h, w, h),
    }
}

/// Resizes an instance mask by nearest neighbour.
pub fn resize_mask_nearest(mask: &Mask, w: usize, h: usize) -> Mask {
    if mask.w == w && mask.h == h {
        return mask.clone();
    }
    Mask {
        h,
        w,
        data: resize_nearest_plane(&mask.data, mask.w, mask.h, w, h),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixed_point_taps_sum_to_one_and_their_magnitudes_stay_below_the_wrap_bound() {
        let one = 1i64 << PRECISION_BITS;
        for (input, output) in [
            (1242, 640),
            (375, 192),
            (1242, 416),
            (320, 640),
            (96, 192),
            (7, 3),
        ] {
            let t = fixed_taps(input, output);
            for i in 0..output {
                let k = &t.k[i * t.ksize..][..t.len[i]];
                let sum: i64 = k.iter().map(|&v| i64::from(v)).sum();
                let abs: i64 = k.iter().map(|&v| i64::from(v).abs()).sum();
                assert!(
                    (sum - one).abs() <= k.len() as i64,
                    "{input}->{output} [{i}]: {sum}"
                );
                // No sum of 8-bit values times these taps can wrap an i32.
                assert!(abs < 2 * one, "{input}->{output} [{i}]: {abs}");
                assert!(255 * 2 * one + (one >> 1) < i64::from(i32::MAX));
                assert!(t.first[i] + t.len[i] <= input);
            }
        }
    }
}
