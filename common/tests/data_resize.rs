//! Image and depth resizing.

use mdd_common::data::resize::{resize_depth_nearest, resize_image, resize_mask_nearest};
use mdd_common::data::{DepthMap, Image, Mask};

#[test]
fn constant_image_stays_constant() {
    let img = Image {
        c: 3,
        h: 12,
        w: 20,
        data: vec![0.3; 3 * 12 * 20],
    };
    for (w, h) in [(10, 6), (7, 5), (40, 24)] {
        let r = resize_image(&img, w, h);
        assert_eq!((r.w, r.h, r.c), (w, h, 3));
        assert!(r.data.iter().all(|v| (v - 0.3).abs() < 1e-5));
    }
    assert_eq!(resize_image(&img, 20, 12), img);
}

#[test]
fn downsampling_averages_fine_stripes() {
    // Alternating 0/1 columns halved: antialiasing gives ≈ 0.5, not aliased 0s or 1s.
    let (w, h) = (64, 8);
    let mut data = vec![0.0; 3 * w * h];
    for (i, v) in data.iter_mut().enumerate() {
        *v = ((i % w) % 2) as f32;
    }
    let img = Image { c: 3, h, w, data };
    let r = resize_image(&img, 16, 8);
    for x in 2..14 {
        assert!((r.at(0, 4, x) - 0.5).abs() < 0.02, "{}", r.at(0, 4, x));
    }
}

#[test]
fn nearest_resizing_picks_the_covering_pixel() {
    let d = DepthMap {
        h: 2,
        w: 4,
        data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
    };
    let r = resize_depth_nearest(&d, 2, 1);
    // Output pixel 0 centre maps to input x = 1, pixel 1 to x = 3; row centre to y = 1.
    assert_eq!(r.data, vec![6.0, 8.0]);
    let m = Mask {
        h: 1,
        w: 2,
        data: vec![3, 9],
    };
    assert_eq!(resize_mask_nearest(&m, 4, 1).data, vec![3, 3, 9, 9]);
}
