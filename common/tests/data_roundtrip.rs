//! Writes a tiny synthetic dataset, loads it back through the KITTI loaders and checks it
//! against the in-memory generator: identical samples, velodyne sparse depth that matches the
//! dense depth, annotated PNGs that decode to the generator's values, K and baseline of the rig.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mdd_common::data::calib::Calibration;
use mdd_common::data::image_io::read_depth_png;
use mdd_common::data::kitti::KittiLayout;
use mdd_common::data::synthetic::writer::{split_dir, write_dataset};
use mdd_common::data::{
    DataConfig, DataError, Dataset, FrameId, GtSource, KittiDataset, Sample, SparseSource, Split,
    SyntheticConfig, SyntheticDataset,
};

fn tiny_config() -> SyntheticConfig {
    SyntheticConfig {
        drives: 3,
        frames_per_drive: 5,
        width: 320,
        height: 96,
        seed: 7,
        ..SyntheticConfig::default()
    }
}

fn write(cfg: &SyntheticConfig) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    write_dataset(cfg, dir.path(), &|_, _| {}).expect("write synthetic dataset");
    dir
}

fn split_file(root: &Path, split: Split) -> PathBuf {
    split_dir(root).join(split.file_name())
}

fn all_files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read dir") {
            let path = entry.expect("dir entry").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(root).expect("under root").to_path_buf();
                out.insert(rel, std::fs::read(&path).expect("read file"));
            }
        }
    }
    out
}

fn samples(ds: &dyn Dataset) -> Vec<Sample> {
    (0..ds.len()).map(|i| ds.get(i).expect("sample")).collect()
}

#[test]
fn round_trip_through_kitti_loaders() {
    let cfg = tiny_config();
    let dir = write(&cfg);
    let root = dir.path();

    // 1. Velodyne sparse depth and dense GT: the loaded samples equal the in-memory ones.
    let data = DataConfig::new(cfg.width, cfg.height);
    let mem = SyntheticDataset::new(cfg.clone(), Split::Train, data.clone()).expect("memory");
    let disk =
        KittiDataset::open(root, &split_file(root, Split::Train), data.clone()).expect("disk");
    assert_eq!(disk.skip_report().skipped_count(), 0);
    assert_eq!(disk.gt_source(), GtSource::Dense);
    assert_eq!(mem.len(), 3);
    assert_eq!(disk.len(), mem.len());
    let mem_samples = samples(&mem);
    let disk_samples = samples(&disk);
    assert_eq!(mem_samples, disk_samples);

    // 2. K and baseline are the rig's.
    for s in &disk_samples {
        assert_eq!(s.frames.len(), 4);
        for f in [FrameId::Prev, FrameId::Cur, FrameId::Next, FrameId::Stereo] {
            assert!(s.frames.contains_key(&f));
        }
        assert!((s.k[0][0] - 0.58 * 320.0).abs() < 1e-3);
        assert!((s.k[1][1] - 1.92 * 96.0).abs() < 1e-3);
        assert!((s.k[0][2] - 160.0).abs() < 1e-3);
        assert!((s.k[1][2] - 48.0).abs() < 1e-3);
        assert!((s.baseline - 0.54).abs() < 1e-6);
        assert!(s
            .instances
            .as_ref()
            .is_some_and(|m| m.data.iter().any(|&v| v > 0)));
    }

    // 3. The projected velodyne depth matches the dense depth at those pixels, apart from
    //    occlusion boundaries (where the 3×3 neighbourhood spans a depth jump).
    let mut checked = 0usize;
    let mut good = 0usize;
    let mut rel_errors = Vec::new();
    for s in &disk_samples {
        let sparse = s.sparse_depth.as_ref().expect("sparse");
        let dense = s.gt_depth.as_ref().expect("dense");
        assert!(
            sparse.density() > 0.03,
            "sparse density {}",
            sparse.density()
        );
        for v in 1..sparse.h - 1 {
            for u in 1..sparse.w - 1 {
                let z = sparse.at(v, u);
                if z <= 0.0 {
                    continue;
                }
                let centre = dense.at(v, u);
                let mut lo = f32::MAX;
                let mut hi = 0.0f32;
                for dv in [-1i64, 0, 1] {
                    for du in [-1i64, 0, 1] {
                        let d = dense.at((v as i64 + dv) as usize, (u as i64 + du) as usize);
                        lo = lo.min(d);
                        hi = hi.max(d);
                    }
                }
                assert!(
                    hi > 0.0,
                    "a LiDAR return at ({u}, {v}) in the middle of the sky"
                );
                if lo <= 0.0 || hi / lo > 1.5 {
                    continue; // a silhouette against the sky, or an occlusion boundary
                }
                checked += 1;
                rel_errors.push(((z - centre) / centre).abs());
                if z >= lo * 0.97 - 0.05 && z <= hi * 1.03 + 0.05 {
                    good += 1;
                }
            }
        }
    }
    assert!(checked > 1000, "only {checked} sparse pixels checked");
    let frac = good as f64 / checked as f64;
    assert!(
        frac > 0.97,
        "only {frac:.3} of sparse pixels agree with the dense depth"
    );
    rel_errors.sort_by(f32::total_cmp);
    let median = rel_errors[rel_errors.len() / 2];
    assert!(median < 0.02, "median relative error {median}");

    // 4. Annotated depth: the PNGs decode to the generator's values, and annotated sparse
    //    depth agrees between memory and disk.
    let annotated = DataConfig {
        sparse_source: SparseSource::Annotated,
        gt_source: GtSource::Annotated,
        ..data.clone()
    };
    let mem_a = SyntheticDataset::new(cfg.clone(), Split::Train, annotated.clone()).expect("mem");
    let disk_a =
        KittiDataset::open(root, &split_file(root, Split::Train), annotated).expect("disk");
    let mem_a = samples(&mem_a);
    assert_eq!(mem_a, samples(&disk_a));
    let layout = KittiLayout {
        root: root.to_path_buf(),
        ext: "png".into(),
    };
    for (s, line) in mem_a.iter().zip(disk_a.lines()) {
        let png = read_depth_png(&layout.annotated(&line.folder, line.frame, line.side))
            .expect("annotated png");
        assert_eq!(Some(&png), s.gt_depth.as_ref());
        let density = png.density();
        assert!(
            density > 0.2 && density < 0.9,
            "annotated density {density}"
        );
    }

    // 5. The calibration files give the rig's intrinsics and baseline.
    let calib = Calibration::load(&root.join("2011_09_26")).expect("calib");
    assert_eq!(calib.image_size, (320, 96));
    let k = calib.intrinsics(2);
    assert!((k[0][0] - 185.6).abs() < 1e-9 && (k[0][2] - 160.0).abs() < 1e-9);
    assert!((calib.baseline() - 0.54).abs() < 1e-12);

    // 6. gt_depths.npz holds the dense GT of the test lines.
    let npz = mdd_common::npy::read_npz(&split_dir(root).join("gt_depths.npz")).expect("npz");
    let gt = &npz["data"];
    let test = SyntheticDataset::new(cfg.clone(), Split::Test, data.clone()).expect("test");
    assert_eq!(gt.shape, vec![test.len(), 96, 320]);
    let first = test.get(0).expect("test sample");
    let plane = 96 * 320;
    assert_eq!(
        &gt.as_f32().expect("f32")[..plane],
        &first.gt_depth.expect("gt").data[..]
    );

    // 7. At another training size the K scales and the samples still agree.
    let small = DataConfig::new(160, 48);
    let mem_s = SyntheticDataset::new(cfg, Split::Val, small.clone()).expect("mem");
    let disk_s = KittiDataset::open(root, &split_file(root, Split::Val), small).expect("disk");
    let ms = samples(&mem_s);
    assert_eq!(ms, samples(&disk_s));
    assert!((ms[0].k[0][0] - 0.58 * 160.0).abs() < 1e-3);
    assert!((ms[0].k[0][2] - 79.75).abs() < 1e-4);
    assert_eq!(ms[0].cur().w, 160);
    assert_eq!(ms[0].gt_depth.as_ref().map(|d| d.w), Some(320));
}

#[test]
fn same_arguments_give_byte_identical_files() {
    let cfg = SyntheticConfig {
        drives: 1,
        frames_per_drive: 5,
        width: 64,
        height: 24,
        seed: 3,
        lidar_azimuth_step_deg: 0.5,
        test_drives: 1,
        ..SyntheticConfig::default()
    };
    let a = all_files(write(&cfg).path());
    let b = all_files(write(&cfg).path());
    assert!(a.len() > 40);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (path, bytes) in &a {
        assert!(
            bytes == &b[path],
            "{} differs between two runs",
            path.display()
        );
    }
    let other = SyntheticConfig { seed: 4, ..cfg };
    let c = all_files(write(&other).path());
    let img = PathBuf::from("2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000002.png");
    assert_ne!(a[&img], c[&img]);
}

#[test]
fn missing_and_corrupt_files_are_reported_with_their_paths() {
    let cfg = SyntheticConfig {
        drives: 3,
        frames_per_drive: 5,
        width: 64,
        height: 24,
        seed: 1,
        lidar_azimuth_step_deg: 0.5,
        test_drives: 1,
        ..SyntheticConfig::default()
    };
    let dir = write(&cfg);
    let root = dir.path();
    let layout = KittiLayout {
        root: root.to_path_buf(),
        ext: "png".into(),
    };
    let folder = "2011_09_26/2011_09_26_drive_0001_sync";
    // Frame 3's scan is missing: the line of frame 3 is skipped and counted.
    let missing = layout.velodyne(folder, 3);
    std::fs::remove_file(&missing).expect("remove");
    let data = DataConfig::new(64, 24);
    let ds = KittiDataset::open(root, &split_file(root, Split::Train), data.clone())
        .expect("open with one line skipped");
    let report = ds.skip_report();
    assert_eq!(report.total, 3);
    assert_eq!(report.kept, 2);
    let (count, example) = &report.skipped["missing file"];
    assert_eq!(*count, 1);
    assert!(
        example.contains(&missing.display().to_string()),
        "{example}"
    );

    // A corrupt image is an error naming the file, and the decode pass counts it.
    let line = ds.lines()[0].clone();
    let bad = layout.image(&line.folder, line.frame, line.side);
    std::fs::write(&bad, b"not a png").expect("corrupt");
    let err = ds.get(0).expect_err("corrupt image must fail");
    assert!(matches!(err, DataError::Decode { .. }));
    assert!(
        err.to_string().contains(&bad.display().to_string()),
        "{err}"
    );
    let verify = ds.verify();
    assert!(verify.skipped["corrupt file"].0 >= 1);

    // A malformed split line is an error with its line number.
    let split = root.join("bad_split.txt");
    std::fs::write(&split, format!("{folder} 2 l\n{folder} two l\n")).expect("split");
    let err = KittiDataset::open(root, &split, data.clone())
        .err()
        .expect("bad line");
    assert!(
        matches!(err, DataError::SplitLine { line_no: 2, .. }),
        "{err}"
    );

    // Missing calibration: every line of that date is skipped, and nothing usable is an error.
    std::fs::remove_file(root.join("2011_09_26/calib_cam_to_cam.txt")).expect("remove calib");
    let err = KittiDataset::open(root, &split_file(root, Split::Val), data)
        .err()
        .expect("no calibration");
    assert!(matches!(err, DataError::NoSamples { .. }));
    assert!(err.to_string().contains("calib_cam_to_cam.txt"), "{err}");
}

#[test]
fn jpeg_images_load_and_missing_masks_are_optional() {
    let cfg = SyntheticConfig {
        drives: 3,
        frames_per_drive: 5,
        width: 64,
        height: 24,
        seed: 2,
        lidar_azimuth_step_deg: 0.5,
        test_drives: 1,
        ..SyntheticConfig::default()
    };
    let dir = write(&cfg);
    let root = dir.path();
    let data = DataConfig::new(64, 24);
    let png = KittiDataset::open(root, &split_file(root, Split::Test), data.clone()).expect("png");
    let png_samples = samples(&png);
    // Convert every image of the test drive to JPEG and drop the PNGs and the masks.
    let drive = root.join("2011_09_26/2011_09_26_drive_0003_sync");
    for cam in ["image_02", "image_03"] {
        let data_dir = drive.join(cam).join("data");
        for entry in std::fs::read_dir(&data_dir).expect("dir") {
            let p = entry.expect("entry").path();
            let img = image::open(&p).expect("png").into_rgb8();
            img.save(p.with_extension("jpg")).expect("jpg");
            std::fs::remove_file(&p).expect("remove png");
        }
    }
    std::fs::remove_dir_all(drive.join("instances_02")).expect("remove masks");
    let jpg = KittiDataset::open(root, &split_file(root, Split::Test), data).expect("jpg");
    assert_eq!(jpg.layout().ext, "jpg");
    for (a, b) in png_samples.iter().zip(samples(&jpg)) {
        assert!(b.instances.is_none());
        assert_eq!(a.sparse_depth, b.sparse_depth);
        let (x, y) = (a.cur(), b.cur());
        let mae: f32 = x
            .data
            .iter()
            .zip(&y.data)
            .map(|(p, q)| (p - q).abs())
            .sum::<f32>()
            / x.data.len() as f32;
        assert!(mae < 0.05, "JPEG differs from PNG by {mae}");
    }
}
