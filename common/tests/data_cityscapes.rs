//! The Cityscapes loader on a tree written here in Cityscapes' layout, with ground truth worked out by hand:
//! disparity PNG value p gives d = (p − 1)/256 px, depth = baseline·fx/d, p ≤ 1 is invalid; the bottom 25 %
//! of the rows (the car hood) is cropped from the image and the ground truth.

use std::path::Path;

use image::{ImageBuffer, Luma, Rgb, RgbImage};
use mdd_common::data::{
    CityscapesDataset, DataConfig, DataError, Dataset, FrameId, GtSource, SparseSource,
};

const W: u32 = 64;
const H: u32 = 32;

/// One frame under `root/<folder>/val/<city>/`; `camera = false` leaves its camera file out.
fn write_frame(root: &Path, city: &str, stem: &str, camera: bool) {
    let dir = |folder: &str| {
        let d = root.join(folder).join("val").join(city);
        std::fs::create_dir_all(&d).unwrap();
        d
    };
    let left = RgbImage::from_fn(W, H, |x, y| Rgb([(x * 4) as u8, (y * 8) as u8, 100]));
    left.save(dir("leftImg8bit").join(format!("{stem}_leftImg8bit.png")))
        .unwrap();
    // p = 257 (d = 1 px) everywhere, except: (3, 2) p = 513 (d = 2), (5, 4) p = 0 and (6, 4) p = 1
    // (both invalid), (0, 30) p = 257 but in the cropped bottom quarter.
    let disp: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(W, H, |x, y| {
        Luma([match (x, y) {
            (3, 2) => 513,
            (5, 4) => 0,
            (6, 4) => 1,
            _ => 257,
        }])
    });
    disp.save(dir("disparity").join(format!("{stem}_disparity.png")))
        .unwrap();
    if camera {
        let json = r#"{"extrinsic": {"baseline": 0.209313, "pitch": 0.038, "roll": 0.0, "x": 1.7,
            "y": 0.1, "yaw": -0.0195, "z": 1.22}, "intrinsic": {"fx": 2262.52, "fy": 2265.3017905988554,
            "u0": 1096.98, "v0": 513.137}}"#;
        std::fs::write(dir("camera").join(format!("{stem}_camera.json")), json).unwrap();
    }
}

fn cfg() -> DataConfig {
    let mut c = DataConfig::new(32, 32);
    c.frames = vec![FrameId::Cur];
    c.sparse_source = SparseSource::None;
    c.gt_source = GtSource::Auto;
    c.instances = false;
    c
}

#[test]
fn depth_from_disparity_with_the_hood_cropped() {
    let tmp = tempfile::tempdir().unwrap();
    write_frame(tmp.path(), "aachen", "aachen_000000_000019", true);
    write_frame(tmp.path(), "bochum", "bochum_000000_000313", true);
    write_frame(tmp.path(), "bochum", "bochum_000000_000600", false);
    let ds = CityscapesDataset::open(tmp.path(), "val", cfg()).expect("open");
    assert_eq!(ds.len(), 2, "the frame without a camera file is skipped");
    assert_eq!(ds.skip_report().total, 3);

    let s = ds.get(0).expect("sample");
    assert_eq!(s.id, "val/aachen/aachen_000000_000019");
    let gt = s.gt_depth.expect("ground truth");
    // 32 rows × 0.75 = 24 rows kept, at the native width.
    assert_eq!((gt.w, gt.h), (64, 24));
    // baseline · fx / d = 0.209313 · 2262.52 / d.
    let bf = 0.209313f64 * 2262.52;
    let at = |x: usize, y: usize| gt.data[y * 64 + x];
    assert!((f64::from(at(0, 0)) - bf).abs() < 1e-3 * bf, "{}", at(0, 0));
    assert!(
        (f64::from(at(3, 2)) - bf / 2.0).abs() < 1e-3 * bf,
        "{}",
        at(3, 2)
    );
    assert_eq!(at(5, 4), 0.0, "p = 0 is invalid");
    assert_eq!(at(6, 4), 0.0, "p = 1 is a disparity of 0");
    assert_eq!(s.baseline, 0.209313f32);
    // The image: the top 24 rows resized to the network's 32 × 32.
    let img = &s.frames[&FrameId::Cur];
    assert_eq!((img.w, img.h), (32, 32));
    // The intrinsics scaled from 64 × 24 to 32 × 32: fx/2, fy·32/24.
    let (fx, fy) = (f64::from(s.k[0][0]), f64::from(s.k[1][1]));
    assert!((fx - 2262.52 / 2.0).abs() < 1e-3, "{:?}", s.k);
    assert!(
        (fy - 2265.3017905988554 * 32.0 / 24.0).abs() < 1e-3,
        "{:?}",
        s.k
    );
}

#[test]
fn no_lidar_no_sequences_and_bad_split_names() {
    let tmp = tempfile::tempdir().unwrap();
    write_frame(tmp.path(), "aachen", "aachen_000000_000019", true);
    let mut c = cfg();
    c.sparse_source = SparseSource::Velodyne;
    assert!(matches!(
        CityscapesDataset::open(tmp.path(), "val", c),
        Err(DataError::Config(_))
    ));
    let mut c = cfg();
    c.frames = vec![FrameId::Cur, FrameId::Prev];
    assert!(CityscapesDataset::open(tmp.path(), "val", c).is_err());
    assert!(CityscapesDataset::open(tmp.path(), "../val", cfg()).is_err());
    assert!(CityscapesDataset::open(tmp.path(), "test", cfg()).is_err());
}
