//! Colourised depth and uncertainty images, and the input thumbnail a worker sends with its metrics.
//!
//! Depth follows Monodepth2's visualisation (`test_simple.py`): colour the *disparity* with magma,
//! normalised between its minimum and its 95th percentile (`numpy.percentile(disp, 95)`), so that
//! near things are bright and the few nearest pixels saturate. Uncertainty (`log σ`) is coloured with
//! hot between its minimum and maximum per image, as mono-uncertainty normalises its maps min–max.

mod colormap;
mod thumbnail;

use std::io::Cursor;

use image::{ImageFormat, Rgb, RgbImage};

pub use colormap::Colormap;
pub use thumbnail::thumbnail_png;

use crate::metrics::quantile::percentile;

/// What can go wrong when making a picture.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The value count does not match the size.
    #[error("{what}: {width}x{height} needs {expected} values but {actual} were given")]
    Shape {
        what: &'static str,
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    /// A size the image format cannot hold (zero or above u32).
    #[error("{what}: size {width}x{height} cannot be an image")]
    Size {
        what: &'static str,
        width: usize,
        height: usize,
    },
    /// A colour range with vmin > vmax or a non-finite bound.
    #[error("colour range ({vmin}, {vmax}) is invalid: need finite vmin ≤ vmax")]
    Range { vmin: f32, vmax: f32 },
    /// PNG encoding failed.
    #[error("encoding the PNG failed: {0}")]
    Encode(#[from] image::ImageError),
}

fn check_shape(
    what: &'static str,
    values: &[f32],
    width: usize,
    height: usize,
) -> Result<(u32, u32), VizError> {
    let size_err = VizError::Size {
        what,
        width,
        height,
    };
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(size_err);
    };
    if w == 0 || h == 0 {
        return Err(size_err);
    }
    let expected = width.checked_mul(height).ok_or(VizError::Size {
        what,
        width,
        height,
    })?;
    if values.len() != expected {
        return Err(VizError::Shape {
            what,
            width,
            height,
            expected,
            actual: values.len(),
        });
    }
    Ok((w, h))
}

/// Monodepth2's range for a map: (minimum, 95th percentile) of its finite values; `None` if it has
/// none.
pub fn monodepth2_range(values: &[f32]) -> Option<(f32, f32)> {
    let finite: Vec<f64> = values
        .iter()
        .filter(|v| v.is_finite())
        .map(|&v| f64::from(v))
        .collect();
    let vmin = finite.iter().copied().reduce(f64::min)?;
    let vmax = percentile(&finite, 95.0).ok()?;
    Some((vmin as f32, vmax as f32))
}

/// (minimum, maximum) of the finite values; `None` if there are none.
pub fn min_max_range(values: &[f32]) -> Option<(f32, f32)> {
    let mut finite = values.iter().copied().filter(|v| v.is_finite());
    let first = finite.next()?;
    Some(finite.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
}

/// Colours a row-major `width × height` map with `cmap`, normalising `(v − vmin)/(vmax − vmin)` as
/// matplotlib's `Normalize` does (all 0 when vmin = vmax). `vmin_vmax = None` takes Monodepth2's
/// range ([`monodepth2_range`]). Non-finite values are black.
pub fn colorize(
    values: &[f32],
    width: usize,
    height: usize,
    cmap: Colormap,
    vmin_vmax: Option<(f32, f32)>,
) -> Result<RgbImage, VizError> {
    let (w, h) = check_shape("colorize", values, width, height)?;
    let range = match vmin_vmax {
        Some((vmin, vmax)) => {
            if !(vmin.is_finite() && vmax.is_finite() && vmin <= vmax) {
                return Err(VizError::Range { vmin, vmax });
            }
            Some((vmin, vmax))
        }
        None => monodepth2_range(values),
    };
    let mut img = RgbImage::new(w, h);
    for (pixel, &v) in img.pixels_mut().zip(values) {
        let t = match range {
            _ if !v.is_finite() => f32::NAN,
            Some((vmin, vmax)) if vmax > vmin => (v - vmin) / (vmax - vmin),
            Some(_) => 0.0,
            None => f32::NAN,
        };
        *pixel = Rgb(cmap.rgb(t));
    }
    Ok(img)
}

/// PNG bytes of an RGB image.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, VizError> {
    let mut bytes = Vec::new();
    img.write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)?;
    Ok(bytes)
}

/// JPEG bytes of an RGB image at `quality` (1–100).
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, VizError> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality).encode_image(img)?;
    Ok(bytes)
}

/// Colourised depth, Monodepth2-style: magma on the disparity `1/depth`, range (min, 95th
/// percentile). Pixels with no positive finite depth are black.
pub fn depth_to_color(depth: &[f32], width: usize, height: usize) -> Result<RgbImage, VizError> {
    check_shape("depth_to_color", depth, width, height)?;
    let disp: Vec<f32> = depth
        .iter()
        .map(|&d| {
            if d.is_finite() && d > 0.0 {
                1.0 / d
            } else {
                f32::NAN
            }
        })
        .collect();
    colorize(&disp, width, height, Colormap::Magma, None)
}

/// [`depth_to_color`] as PNG bytes.
pub fn depth_to_png(depth: &[f32], width: usize, height: usize) -> Result<Vec<u8>, VizError> {
    encode_png(&depth_to_color(depth, width, height)?)
}

/// Colourised uncertainty: hot on `log σ` between its minimum and maximum (black = most certain).
pub fn log_sigma_to_color(
    log_sigma: &[f32],
    width: usize,
    height: usize,
) -> Result<RgbImage, VizError> {
    check_shape("log_sigma_to_color", log_sigma, width, height)?;
    match min_max_range(log_sigma) {
        Some(range) => colorize(log_sigma, width, height, Colormap::Hot, Some(range)),
        // Nothing finite: every pixel is black.
        None => colorize(log_sigma, width, height, Colormap::Hot, None),
    }
}

/// [`log_sigma_to_color`] as PNG bytes.
pub fn log_sigma_to_png(
    log_sigma: &[f32],
    width: usize,
    height: usize,
) -> Result<Vec<u8>, VizError> {
    encode_png(&log_sigma_to_color(log_sigma, width, height)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colorize_with_explicit_range() {
        // Range (2, 4): 2 → t 0, 3 → t 0.5 (entry 128), 4 → t 1, 5 → above (last entry), NaN → black.
        let v = [2.0, 3.0, 4.0, 5.0, f32::NAN, 1.0];
        let img = colorize(&v, 3, 2, Colormap::Magma, Some((2.0, 4.0))).unwrap();
        assert_eq!(img.dimensions(), (3, 2));
        let t = Colormap::Magma.table();
        assert_eq!(img.get_pixel(0, 0).0, t[0]);
        assert_eq!(img.get_pixel(1, 0).0, t[128]);
        assert_eq!(img.get_pixel(2, 0).0, t[255]);
        assert_eq!(img.get_pixel(0, 1).0, t[255]);
        assert_eq!(img.get_pixel(1, 1).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(2, 1).0, t[0]);
    }

    #[test]
    fn default_range_is_min_and_95th_percentile() {
        // Values 0..=20: min 0, percentile 95 at index 20·0.95 = 19 → 19. So 19 and 20 saturate
        // and 9.5 sits at t = 0.5.
        let v: Vec<f32> = (0..=20).map(|i| i as f32).collect();
        assert_eq!(monodepth2_range(&v), Some((0.0, 19.0)));
        let img = colorize(&v, 21, 1, Colormap::Hot, None).unwrap();
        let t = Colormap::Hot.table();
        assert_eq!(img.get_pixel(0, 0).0, t[0]);
        assert_eq!(img.get_pixel(19, 0).0, t[255]);
        assert_eq!(img.get_pixel(20, 0).0, t[255]);
        // 10/19 = 0.5263 → entry floor(134.7) = 134.
        assert_eq!(img.get_pixel(10, 0).0, t[134]);
    }

    #[test]
    fn constant_map_takes_the_low_colour() {
        let img = colorize(&[3.0; 4], 2, 2, Colormap::Magma, None).unwrap();
        assert!(img.pixels().all(|p| p.0 == [0, 0, 4]));
    }

    #[test]
    fn depth_png_colours_near_bright_and_far_dark() {
        // Depths 1..=20 m in one row: disparity 1/d, the nearest (1 m) is the largest disparity,
        // above the 95th percentile → the last magma entry; the farthest (20 m) is the minimum →
        // the first entry. A zero depth (no value) is black.
        let mut depth: Vec<f32> = (1..=20).map(|i| i as f32).collect();
        depth.push(0.0);
        let png = depth_to_png(&depth, 21, 1).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (21, 1));
        assert_eq!(img.get_pixel(0, 0).0, [252, 253, 191]);
        assert_eq!(img.get_pixel(19, 0).0, [0, 0, 4]);
        assert_eq!(img.get_pixel(20, 0).0, [0, 0, 0]);
    }

    #[test]
    fn log_sigma_png_spans_hot_min_to_max() {
        let s = [-2.0, 0.0, 2.0, 1.0];
        let png = log_sigma_to_png(&s, 2, 2).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(0, 0).0, [11, 0, 0]);
        assert_eq!(img.get_pixel(0, 1).0, [255, 255, 255]);
        assert_eq!(img.get_pixel(1, 0).0, Colormap::Hot.table()[128]);
    }

    #[test]
    fn rejects_wrong_shapes_and_ranges() {
        let err = colorize(&[1.0; 5], 3, 2, Colormap::Magma, None).unwrap_err();
        assert!(
            err.to_string().contains("3x2") && err.to_string().contains('5'),
            "{err}"
        );
        assert!(matches!(
            colorize(&[], 0, 0, Colormap::Magma, None),
            Err(VizError::Size { .. })
        ));
        assert!(matches!(
            colorize(&[1.0], 1, 1, Colormap::Magma, Some((2.0, 1.0))),
            Err(VizError::Range { .. })
        ));
        assert!(depth_to_png(&[1.0; 3], 2, 2).is_err());
    }
}
