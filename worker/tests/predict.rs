//! `worker predict` on a folder of odd-sized RGB, grey, RGBA and JPEG images with a corrupt file among them:
//! every good image gets test_simple.py's three outputs at the network's resolution and ours at its own, the corrupt one is named, the command fails
//! at the end; grey and RGBA inputs predict exactly what their RGB equivalents predict.

mod support;

use std::path::Path;

use image::{DynamicImage, GrayImage, ImageFormat, Rgb, RgbImage, Rgba, RgbaImage};
use mdd_common::npy::read_npy;
use support::{text, tiny_checkpoint, worker, TempDir};

/// A deterministic colourful pattern.
fn pattern(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        Rgb([
            ((x * 255) / w.max(1)) as u8,
            ((y * 255) / h.max(1)) as u8,
            (((x * 7 + y * 13) % 256) as u8),
        ])
    })
}

fn save(img: DynamicImage, path: &Path, format: ImageFormat) {
    img.save_with_format(path, format).expect("save test image");
}

struct Outputs {
    depth: Vec<f32>,
    log_sigma: Vec<f32>,
}

/// Checks the outputs of `stem` at `w × h`, with the network run at `net` (w, h), and returns ours.
fn check_outputs_at(out: &Path, stem: &str, w: usize, h: usize, net: (usize, usize)) -> Outputs {
    // test_simple.py's: scaled disparity and metric depth, 1×1×h×w at the network's size, depth = 1/disp.
    let disp = read_npy(&out.join(format!("{stem}_disp.npy"))).expect("disp npy");
    assert_eq!(disp.shape, vec![1, 1, net.1, net.0], "{stem} disp shape");
    let net_depth = read_npy(&out.join(format!("{stem}_depth.npy"))).expect("depth npy");
    assert_eq!(
        net_depth.shape,
        vec![1, 1, net.1, net.0],
        "{stem} depth shape"
    );
    for (d, z) in disp
        .as_f32()
        .unwrap()
        .iter()
        .zip(net_depth.as_f32().unwrap())
    {
        assert!(
            *d >= 0.01 && *d <= 10.0,
            "{stem}: scaled disparity in [1/100, 1/0.1]"
        );
        assert!((z * d - 1.0).abs() < 1e-5, "{stem}: depth = 1/disp");
    }
    let jpeg = image::open(out.join(format!("{stem}_disp.jpeg"))).expect("disp jpeg");
    assert_eq!(
        (jpeg.width(), jpeg.height()),
        (w as u32, h as u32),
        "{stem}_disp.jpeg"
    );

    let depth = read_npy(&out.join(format!("{stem}_depth_fullres.npy"))).expect("depth npy");
    assert_eq!(depth.shape, vec![h, w], "{stem} depth shape");
    let depth = depth.as_f32().expect("float32").to_vec();
    assert!(
        depth
            .iter()
            .all(|d| d.is_finite() && *d >= 0.1 - 1e-4 && *d <= 100.0 + 1e-2),
        "{stem}: depth range"
    );
    let sigma = read_npy(&out.join(format!("{stem}_uncertainty.npy"))).expect("uncertainty npy");
    assert_eq!(sigma.shape, vec![h, w], "{stem} uncertainty shape");
    let log_sigma = sigma.as_f32().expect("float32").to_vec();

    let png16 = image::open(out.join(format!("{stem}_depth.png"))).expect("depth png");
    let DynamicImage::ImageLuma16(png16) = png16 else {
        panic!("{stem}_depth.png is not 16-bit grey");
    };
    assert_eq!(png16.dimensions(), (w as u32, h as u32));
    for (v, d) in png16.as_raw().iter().zip(&depth) {
        assert_eq!(
            *v,
            (f64::from(*d) * 256.0).round() as u16,
            "{stem}: KITTI value = round(depth·256)"
        );
    }
    let img = image::open(out.join(format!("{stem}_uncertainty_hot.png"))).expect("colour png");
    assert_eq!(
        (img.width(), img.height()),
        (w as u32, h as u32),
        "{stem}_uncertainty_hot"
    );
    Outputs { depth, log_sigma }
}

/// [`check_outputs_at`] with the tiny checkpoint's own 64×64 network size.
fn check_outputs(out: &Path, stem: &str, w: usize, h: usize) -> Outputs {
    check_outputs_at(out, stem, w, h, (64, 64))
}

#[test]
fn folder_with_odd_sizes_grey_rgba_jpeg_and_a_corrupt_file() {
    let tmp = TempDir::new("predict");
    let ckpt = tiny_checkpoint(tmp.path());
    let images = tmp.path().join("images");
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&images).unwrap();

    // 333 wide × 517 high and the transpose; grey; RGBA with a varying alpha; a JPEG.
    save(
        DynamicImage::ImageRgb8(pattern(333, 517)),
        &images.join("tall.png"),
        ImageFormat::Png,
    );
    let grey = GrayImage::from_fn(517, 333, |x, y| image::Luma([((x + 2 * y) % 256) as u8]));
    save(
        DynamicImage::ImageLuma8(grey.clone()),
        &images.join("wide_grey.png"),
        ImageFormat::Png,
    );
    let rgb = pattern(97, 61);
    let rgba = RgbaImage::from_fn(97, 61, |x, y| {
        let p = rgb.get_pixel(x, y).0;
        Rgba([p[0], p[1], p[2], ((x * 3 + y) % 256) as u8])
    });
    save(
        DynamicImage::ImageRgba8(rgba),
        &images.join("alpha.png"),
        ImageFormat::Png,
    );
    save(
        DynamicImage::ImageRgb8(pattern(120, 90)),
        &images.join("photo.jpg"),
        ImageFormat::Jpeg,
    );
    std::fs::write(
        images.join("broken.png"),
        b"\x89PNG\r\n\x1a\n definitely not a png",
    )
    .unwrap();
    std::fs::write(images.join("notes.txt"), b"not an image, not picked up").unwrap();

    let o = worker(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        images.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let log = text(&o);
    assert!(
        !o.status.success(),
        "a failed input must fail the command\n{log}"
    );
    assert!(
        log.contains("broken.png"),
        "the corrupt file is named\n{log}"
    );
    assert!(
        log.contains("predicted 4 of 5") && log.contains("1 failed"),
        "summary\n{log}"
    );
    assert!(!log.contains("notes.txt"), "{log}");

    check_outputs(&out, "tall", 333, 517);
    let grey_out = check_outputs(&out, "wide_grey", 517, 333);
    let alpha_out = check_outputs(&out, "alpha", 97, 61);
    check_outputs(&out, "photo", 120, 90);
    assert!(!out.join("broken_depth.npy").exists());
    assert!(!out.join("broken_disp.npy").exists());

    // Grey and RGBA predict what their RGB equivalents predict.
    let equiv = tmp.path().join("equiv");
    std::fs::create_dir_all(&equiv).unwrap();
    let grey_rgb = RgbImage::from_fn(517, 333, |x, y| {
        let v = grey.get_pixel(x, y).0[0];
        Rgb([v, v, v])
    });
    save(
        DynamicImage::ImageRgb8(grey_rgb),
        &equiv.join("grey_as_rgb.png"),
        ImageFormat::Png,
    );
    save(
        DynamicImage::ImageRgb8(rgb),
        &equiv.join("alpha_dropped.png"),
        ImageFormat::Png,
    );
    let out2 = tmp.path().join("out2");
    let o = worker(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        equiv.join("grey_as_rgb.png").to_str().unwrap(),
        equiv.join("alpha_dropped.png").to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("predicted 2 of 2"), "{}", text(&o));
    let g = check_outputs(&out2, "grey_as_rgb", 517, 333);
    let a = check_outputs(&out2, "alpha_dropped", 97, 61);
    assert_eq!(g.depth, grey_out.depth);
    assert_eq!(g.log_sigma, grey_out.log_sigma);
    assert_eq!(a.depth, alpha_out.depth);
    assert_eq!(a.log_sigma, alpha_out.log_sigma);
}

#[test]
fn missing_file_and_bad_network_size_are_reported() {
    let tmp = TempDir::new("predict-errors");
    let ckpt = tiny_checkpoint(tmp.path());
    let good = tmp.path().join("good.png");
    save(
        DynamicImage::ImageRgb8(pattern(40, 30)),
        &good,
        ImageFormat::Png,
    );
    let missing = tmp.path().join("missing.jpg");
    let out = tmp.path().join("out");
    let o = worker(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        missing.to_str().unwrap(),
        good.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--width",
        "96",
        "--height",
        "64",
    ]);
    let log = text(&o);
    assert!(!o.status.success(), "{log}");
    assert!(
        log.contains("missing.jpg") && log.contains("predicted 1 of 2"),
        "{log}"
    );
    check_outputs_at(&out, "good", 40, 30, (96, 64));

    let o = worker(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        good.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--width",
        "100",
        "--height",
        "64",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("multiples of 32"),
        "{}",
        text(&o)
    );
}
