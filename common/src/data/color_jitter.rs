//! Colour jitter with torchvision `ColorJitter` semantics on float RGB images in [0, 1].

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::image::Image;

/// One colour-jitter draw.
///
/// One draw ([`JitterParams`]) holds a brightness, contrast and saturation factor, a hue shift
/// and the order the four adjustments are applied in (torchvision's `get_params` draws a random
/// permutation). Each adjustment clamps to [0, 1]:
/// - brightness `f`: `x·f`;
/// - contrast `f`: `f·x + (1 − f)·m`, `m` the mean grey level of the whole image;
/// - saturation `f`: `f·x + (1 − f)·g`, `g` the pixel's grey level;
/// - hue `h` (fraction of a turn): rotate the HSV hue by `h`.
///
/// Grey is ITU-R 601 luma `0.299 R + 0.587 G + 0.114 B`, as in torchvision.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JitterParams {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
    /// Order of the adjustments: 0 brightness, 1 contrast, 2 saturation, 3 hue.
    pub order: [u8; 4],
}

impl JitterParams {
    /// Draws factors uniformly from `[1 − b, 1 + b]`, `[1 − c, 1 + c]`, `[1 − s, 1 + s]`, a hue
    /// shift from `[−h, h]`, and a random order. Always consumes the same number of draws.
    pub fn draw<R: Rng>(rng: &mut R, b: f32, c: f32, s: f32, h: f32) -> Self {
        let mut factor = |spread: f32| {
            let u: f32 = rng.gen();
            1.0 + spread * (2.0 * u - 1.0)
        };
        let brightness = factor(b);
        let contrast = factor(c);
        let saturation = factor(s);
        let u: f32 = rng.gen();
        let hue = h * (2.0 * u - 1.0);
        let mut order = [0u8, 1, 2, 3];
        for i in (1..4).rev() {
            let j = rng.gen_range(0..=i);
            order.swap(i, j);
        }
        Self {
            brightness,
            contrast,
            saturation,
            hue,
            order,
        }
    }

    /// The identity draw.
    pub fn identity() -> Self {
        Self {
            brightness: 1.0,
            contrast: 1.0,
            saturation: 1.0,
            hue: 0.0,
            order: [0, 1, 2, 3],
        }
    }

    /// Applies the draw to an RGB image (3 channels).
    pub fn apply(&self, img: &Image) -> Image {
        let mut out = img.clone();
        for &op in &self.order {
            match op {
                0 => adjust_brightness(&mut out, self.brightness),
                1 => adjust_contrast(&mut out, self.contrast),
                2 => adjust_saturation(&mut out, self.saturation),
                _ => adjust_hue(&mut out, self.hue),
            }
        }
        out
    }
}

#[inline]
fn luma(r: f32, g: f32, b: f32) -> f32 {
    0.299 * r + 0.587 * g + 0.114 * b
}

/// Splits a 3-channel image into its planes.
fn planes(img: &mut Image) -> (&mut [f32], &mut [f32], &mut [f32]) {
    assert_eq!(img.c, 3, "colour jitter needs an RGB image");
    let n = img.h * img.w;
    let (r, rest) = img.data.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    (r, g, b)
}

pub fn adjust_brightness(img: &mut Image, f: f32) {
    if f == 1.0 {
        return;
    }
    for v in &mut img.data {
        *v = (*v * f).clamp(0.0, 1.0);
    }
}

pub fn adjust_contrast(img: &mut Image, f: f32) {
    if f == 1.0 {
        return;
    }
    let (r, g, b) = planes(img);
    let n = r.len().max(1);
    let mean = r
        .iter()
        .zip(g.iter())
        .zip(b.iter())
        .map(|((&r, &g), &b)| f64::from(luma(r, g, b)))
        .sum::<f64>()
        / n as f64;
    let m = (1.0 - f) * mean as f32;
    for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
        *v = (f * *v + m).clamp(0.0, 1.0);
    }
}

pub fn adjust_saturation(img: &mut Image, f: f32) {
    if f == 1.0 {
        return;
    }
    let (r, g, b) = planes(img);
    for i in 0..r.len() {
        let grey = (1.0 - f) * luma(r[i], g[i], b[i]);
        r[i] = (f * r[i] + grey).clamp(0.0, 1.0);
        g[i] = (f * g[i] + grey).clamp(0.0, 1.0);
        b[i] = (f * b[i] + grey).clamp(0.0, 1.0);
    }
}

/// RGB in [0, 1] to (hue in [0, 1), saturation, value).
fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let v = max;
    let s = if max > 0.0 { delta / max } else { 0.0 };
    if delta <= 0.0 {
        return (0.0, s, v);
    }
    let h = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    };
    (h / 6.0, s, v)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h.rem_euclid(1.0) * 6.0;
    let sector = (h6.floor() as i32).rem_euclid(6);
    let f = h6 - h6.floor();
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match sector {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

pub fn adjust_hue(img: &mut Image, shift: f32) {
    if shift == 0.0 {
        return;
    }
    let (r, g, b) = planes(img);
    for i in 0..r.len() {
        let (h, s, v) = rgb_to_hsv(r[i], g[i], b[i]);
        let (nr, ng, nb) = hsv_to_rgb(h + shift, s, v);
        r[i] = nr.clamp(0.0, 1.0);
        g[i] = ng.clamp(0.0, 1.0);
        b[i] = nb.clamp(0.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_pixel(r: f32, g: f32, b: f32) -> Image {
        Image {
            c: 3,
            h: 1,
            w: 1,
            data: vec![r, g, b],
        }
    }

    #[test]
    fn hsv_round_trip() {
        for &(r, g, b) in &[
            (0.2, 0.5, 0.9),
            (0.9, 0.1, 0.3),
            (0.4, 0.4, 0.4),
            (1.0, 0.0, 0.0),
        ] {
            let (h, s, v) = rgb_to_hsv(r, g, b);
            let (r2, g2, b2) = hsv_to_rgb(h, s, v);
            assert!((r - r2).abs() < 1e-5 && (g - g2).abs() < 1e-5 && (b - b2).abs() < 1e-5);
        }
    }

    #[test]
    fn hue_third_turn_rotates_primaries() {
        let mut img = one_pixel(1.0, 0.0, 0.0);
        adjust_hue(&mut img, 1.0 / 3.0);
        assert!((img.data[0]).abs() < 1e-5);
        assert!((img.data[1] - 1.0).abs() < 1e-5);
        assert!((img.data[2]).abs() < 1e-5);
    }

    #[test]
    fn saturation_zero_gives_luma() {
        let mut img = one_pixel(0.5, 0.25, 1.0);
        adjust_saturation(&mut img, 0.0);
        let y = 0.299 * 0.5 + 0.587 * 0.25 + 0.114 * 1.0;
        for v in &img.data {
            assert!((v - y).abs() < 1e-6);
        }
    }

    #[test]
    fn contrast_blends_with_mean_grey() {
        // Two grey pixels 0.2 and 0.6: mean 0.4; factor 0.5 gives 0.3 and 0.5.
        let mut img = Image {
            c: 3,
            h: 1,
            w: 2,
            data: vec![0.2, 0.6, 0.2, 0.6, 0.2, 0.6],
        };
        adjust_contrast(&mut img, 0.5);
        assert!((img.data[0] - 0.3).abs() < 1e-6);
        assert!((img.data[1] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn brightness_scales_and_clamps() {
        let mut img = one_pixel(0.5, 0.9, 0.1);
        adjust_brightness(&mut img, 1.2);
        assert!((img.data[0] - 0.6).abs() < 1e-6);
        assert_eq!(img.data[1], 1.0);
        assert!((img.data[2] - 0.12).abs() < 1e-6);
    }
}
