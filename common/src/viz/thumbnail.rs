//! The small input picture a worker sends with its metrics: the image subsampled to half size or less, at
//! most 320 pixels wide, as PNG.

use image::{Rgb, RgbImage};

use super::{encode_png, VizError};
use crate::data::Image;

/// PNG bytes of a 3-channel `[0, 1]` image taken every `max(w / 320, 2)` pixels (nearest, no filtering).
pub fn thumbnail_png(img: &Image) -> Result<Vec<u8>, VizError> {
    let expected = img
        .h
        .checked_mul(img.w)
        .and_then(|n| n.checked_mul(3))
        .ok_or(VizError::Size {
            what: "thumbnail",
            width: img.w,
            height: img.h,
        })?;
    if img.c != 3 || img.data.len() != expected {
        return Err(VizError::Shape {
            what: "thumbnail (3 channels)",
            width: img.w,
            height: img.h,
            expected,
            actual: img.data.len(),
        });
    }
    let step = (img.w / 320).max(2);
    let (tw, th) = (img.w / step, img.h / step);
    let size_err = VizError::Size {
        what: "thumbnail",
        width: tw,
        height: th,
    };
    let (Ok(tw32), Ok(th32)) = (u32::try_from(tw), u32::try_from(th)) else {
        return Err(size_err);
    };
    if tw32 == 0 || th32 == 0 {
        return Err(size_err);
    }
    let mut rgb = RgbImage::new(tw32, th32);
    let plane = img.h * img.w;
    for y in 0..th {
        for x in 0..tw {
            let i = y * step * img.w + x * step;
            let px = |c: usize| (img.data[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8;
            rgb.put_pixel(x as u32, y as u32, Rgb([px(0), px(1), px(2)]));
        }
    }
    encode_png(&rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn takes_every_second_pixel_of_a_small_image() {
        // 4x2, channel c of pixel (x, y) = (c·8 + y·4 + x)/32: the thumbnail keeps (0, 0) and (2, 0).
        let (w, h) = (4, 2);
        let data: Vec<f32> = (0..3 * w * h).map(|v| v as f32 / 32.0).collect();
        let png = thumbnail_png(&Image { c: 3, h, w, data }).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (2, 1));
        let v = |k: f32| (k / 32.0 * 255.0).round() as u8;
        assert_eq!(img.get_pixel(0, 0).0, [v(0.0), v(8.0), v(16.0)]);
        assert_eq!(img.get_pixel(1, 0).0, [v(2.0), v(10.0), v(18.0)]);
    }

    #[test]
    fn refuses_grey_and_too_small_images() {
        let grey = Image {
            c: 1,
            h: 4,
            w: 4,
            data: vec![0.5; 16],
        };
        assert!(matches!(thumbnail_png(&grey), Err(VizError::Shape { .. })));
        let one_pixel = Image {
            c: 3,
            h: 1,
            w: 1,
            data: vec![0.5; 3],
        };
        assert!(matches!(
            thumbnail_png(&one_pixel),
            Err(VizError::Size { .. })
        ));
    }
}
