//! Image and depth resizing.

use mdd_common::data::resize::{resize_depth_nearest, resize_mask_nearest, resize_rgb8};
use mdd_common::data::{DepthMap, Mask, Rgb8};

#[test]
fn constant_image_stays_constant() {
    let img = Rgb8 {
        h: 12,
        w: 20,
        data: vec![77; 3 * 12 * 20],
    };
    for (w, h) in [(10, 6), (7, 5), (40, 24)] {
        let r = resize_rgb8(&img, w, h);
        assert_eq!((r.w, r.h), (w, h));
        assert!(r.data.iter().all(|&v| v == 77));
    }
    assert_eq!(resize_rgb8(&img, 20, 12), img);
}

#[test]
fn downsampling_averages_fine_stripes() {
    // Alternating 0/255 columns shrunk 4×: antialiasing gives ≈ 128, not aliased 0s or 255s.
    let (w, h) = (64, 8);
    let data = (0..w * h * 3)
        .map(|i| if (i / 3) % w % 2 == 0 { 0 } else { 255 })
        .collect();
    let img = Rgb8 { h, w, data };
    let r = resize_rgb8(&img, 16, 8).to_image();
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
