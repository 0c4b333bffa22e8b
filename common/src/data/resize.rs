//! Resizing images to the training resolution, and depth maps / masks by nearest neighbour.
//!
//! Images use a separable antialiased Lanczos-3 filter, the filter of PIL's `ANTIALIAS` that
//! Monodepth2 resizes with: output pixel `i` is centred on input coordinate `(i + 0.5)·in/out`
//! (pixel-area alignment, the `align_corners = False` convention), and when shrinking the
//! kernel is widened by `in/out` so it averages over the input pixels it covers. Results are
//! clamped to [0, 1] like PIL's 8-bit output. Equal sizes return the input unchanged.
//!
//! Intrinsics scale consistently with this alignment: `fx' = fx·s` and `cx' = (cx + 0.5)·s − 0.5`
//! (see [`crate::data::calib::scale_intrinsics`]).

use super::image::{DepthMap, Image, Mask};

const LANCZOS_SUPPORT: f64 = 3.0;

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

fn lanczos3(x: f64) -> f64 {
    if x.abs() >= LANCZOS_SUPPORT {
        0.0
    } else {
        sinc(x) * sinc(x / LANCZOS_SUPPORT)
    }
}

/// For each output index, the first input index and the normalised weights it takes.
struct Taps {
    start: Vec<usize>,
    weights: Vec<Vec<f32>>,
}

fn taps(input: usize, output: usize) -> Taps {
    let scale = output as f64 / input as f64;
    let filter_scale = (1.0 / scale).max(1.0);
    let support = LANCZOS_SUPPORT * filter_scale;
    let mut start = Vec::with_capacity(output);
    let mut weights = Vec::with_capacity(output);
    for i in 0..output {
        let centre = (i as f64 + 0.5) / scale;
        let lo = ((centre - support).floor().max(0.0)) as usize;
        let hi = ((centre + support).ceil() as usize).min(input);
        let mut w: Vec<f64> = (lo..hi)
            .map(|j| lanczos3((j as f64 + 0.5 - centre) / filter_scale))
            .collect();
        let sum: f64 = w.iter().sum();
        if sum.abs() > 1e-12 {
            for x in &mut w {
                *x /= sum;
            }
        }
        start.push(lo);
        weights.push(w.into_iter().map(|x| x as f32).collect());
    }
    Taps { start, weights }
}

/// Resizes an image to `w × h` (antialiased Lanczos-3, clamped to [0, 1]).
pub fn resize_image(img: &Image, w: usize, h: usize) -> Image {
    if img.w == w && img.h == h {
        return img.clone();
    }
    let tx = taps(img.w, w);
    let ty = taps(img.h, h);
    let mut out = Image::zeros(img.c, h, w);
    let mut tmp = vec![0.0f32; img.h * w];
    for ch in 0..img.c {
        let src = img.channel(ch);
        // Horizontal pass: img.h × w.
        for y in 0..img.h {
            let row = &src[y * img.w..(y + 1) * img.w];
            for x in 0..w {
                let s = tx.start[x];
                let acc: f32 = tx.weights[x]
                    .iter()
                    .zip(&row[s..])
                    .map(|(a, b)| a * b)
                    .sum();
                tmp[y * w + x] = acc;
            }
        }
        // Vertical pass: h × w.
        let dst = &mut out.data[ch * h * w..(ch + 1) * h * w];
        for y in 0..h {
            let s = ty.start[y];
            for (k, &wt) in ty.weights[y].iter().enumerate() {
                let src_row = &tmp[(s + k) * w..(s + k + 1) * w];
                let dst_row = &mut dst[y * w..(y + 1) * w];
                for (d, v) in dst_row.iter_mut().zip(src_row) {
                    *d += wt * v;
                }
            }
            for d in &mut dst[y * w..(y + 1) * w] {
                *d = d.clamp(0.0, 1.0);
            }
        }
    }
    out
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
