//! Writing a synthetic dataset to disk in the KITTI layouts.
//!
//! ```text
//! <out>/2011_09_26/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
//! <out>/2011_09_26/2011_09_26_drive_NNNN_sync/
//!     image_02/data/{:010}.png, image_03/data/{:010}.png      (+ timestamps.txt)
//!     velodyne_points/data/{:010}.bin                          (+ timestamps.txt)
//!     proj_depth/groundtruth/image_02|03/{:010}.png            annotated depth, uint16 / 256 m
//!     proj_depth/dense/image_02|03/{:010}.png                  dense z-depth, uint16 / 256 m
//!     instances_02|03/data/{:010}.png                          8-bit instance ids
//! <out>/splits/synthetic/{train,val,test}_files.txt            Monodepth2 split lists
//! <out>/splits/synthetic/gt_depths.npz                         `data`: float32 [N, H, W] dense
//!                                                               GT of the test lines, in order
//! <out>/synthetic_config.json                                  the generating configuration
//! ```
//! Frames are rendered in parallel; every file's bytes depend only on the configuration, so
//! the same arguments give byte-identical files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use crate::data::calib::{CAM_TO_CAM_FILE, VELO_TO_CAM_FILE};
use crate::data::error::DataError;
use crate::data::image::DepthMap;
use crate::data::image_io::{write_depth_png, write_mask_png, write_rgb_png};
use crate::data::kitti::KittiLayout;
use crate::data::sample::Side;
use crate::data::split::{format_split, Split};
use crate::data::velodyne::write_bin;
use crate::npy::{write_npz, NpyArray, NpyData};

use super::frame::render_frame;
use super::parallel::parallel_map;
use super::plan::drive_folder;
use super::rig::DATE;
use super::SyntheticConfig;

/// Name of the split folder under `<out>/splits/`.
pub const SPLIT_NAME: &str = "synthetic";

/// What was written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriteSummary {
    pub frames: usize,
    pub files: usize,
    pub bytes: u64,
}

fn create_dir(path: &Path) -> Result<(), DataError> {
    std::fs::create_dir_all(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn write_text(path: &Path, text: &str) -> Result<(), DataError> {
    std::fs::write(path, text).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn file_size(path: &Path) -> u64 {
    std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
}

/// KITTI-style timestamps at 10 Hz.
fn timestamps(frames: usize) -> String {
    let mut s = String::new();
    for f in 0..frames {
        let nanos = f as u64 * 100_000_000;
        let secs = nanos / 1_000_000_000;
        let frac = nanos % 1_000_000_000;
        s.push_str(&format!(
            "2011-09-26 12:{:02}:{:02}.{frac:09}\n",
            secs / 60,
            secs % 60
        ));
    }
    s
}

/// The split files' directory.
pub fn split_dir(out: &Path) -> PathBuf {
    out.join("splits").join(SPLIT_NAME)
}

/// Writes the whole dataset under `out`. `progress(done, total)` is called after each frame.
pub fn write_dataset(
    cfg: &SyntheticConfig,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<WriteSummary, DataError> {
    cfg.validate()?;
    let rig = cfg.rig();
    let scanner = cfg.scanner();
    let calib = rig.calibration();
    let layout = KittiLayout {
        root: out.to_path_buf(),
        ext: "png".into(),
    };
    let date_dir = out.join(DATE);
    create_dir(&date_dir)?;
    write_text(&date_dir.join(CAM_TO_CAM_FILE), &calib.cam_to_cam_text())?;
    write_text(&date_dir.join(VELO_TO_CAM_FILE), &calib.velo_to_cam_text())?;
    write_text(
        &date_dir.join("calib_imu_to_velo.txt"),
        &calib.imu_to_velo_text(),
    )?;
    let mut files = 3usize;

    let stamps = timestamps(cfg.frames_per_drive);
    for d in 0..cfg.drives {
        let folder = drive_folder(d);
        let drive_dir = out.join(&folder);
        for side in [Side::Left, Side::Right] {
            let cam = side.kitti_cam();
            let image_dir = drive_dir.join(format!("image_0{cam}"));
            create_dir(&image_dir.join("data"))?;
            write_text(&image_dir.join("timestamps.txt"), &stamps)?;
            files += 1;
            for kind in ["groundtruth", "dense"] {
                create_dir(
                    &drive_dir
                        .join("proj_depth")
                        .join(kind)
                        .join(format!("image_0{cam}")),
                )?;
            }
            create_dir(&drive_dir.join(format!("instances_0{cam}")).join("data"))?;
        }
        let velo_dir = drive_dir.join("velodyne_points");
        create_dir(&velo_dir.join("data"))?;
        for name in [
            "timestamps.txt",
            "timestamps_start.txt",
            "timestamps_end.txt",
        ] {
            write_text(&velo_dir.join(name), &stamps)?;
            files += 1;
        }
    }

    let test_lines = cfg.split_lines(Split::Test);
    let test_views: BTreeMap<(String, usize), usize> = test_lines
        .iter()
        .enumerate()
        .map(|(i, l)| ((l.folder.clone(), l.frame), i))
        .collect();
    let test_depths: Mutex<BTreeMap<usize, DepthMap>> = Mutex::new(BTreeMap::new());

    let scenes: Vec<_> = (0..cfg.drives).map(|d| cfg.drive_scene(d)).collect();
    let total = cfg.drives * cfg.frames_per_drive;
    let done = AtomicUsize::new(0);
    let results = parallel_map(total, |job| -> Result<(usize, u64), DataError> {
        let (d, f) = (job / cfg.frames_per_drive, job % cfg.frames_per_drive);
        let folder = drive_folder(d);
        let data = render_frame(cfg, &scenes[d], &rig, &scanner, d, f, false);
        let mut written = Vec::new();
        for (i, side) in [Side::Left, Side::Right].into_iter().enumerate() {
            let view = &data.views[i];
            let p = layout.image(&folder, f, side);
            write_rgb_png(&p, &view.rgb)?;
            written.push(p);
            let p = layout.dense(&folder, f, side);
            write_depth_png(&p, &view.depth)?;
            written.push(p);
            let p = layout.annotated(&folder, f, side);
            write_depth_png(&p, &data.annotated[i])?;
            written.push(p);
            let p = layout.instances(&folder, f, side);
            write_mask_png(&p, &view.mask)?;
            written.push(p);
        }
        let p = layout.velodyne(&folder, f);
        write_bin(&p, &data.scan)?;
        written.push(p);
        if let Some(&i) = test_views.get(&(folder.clone(), f)) {
            // Test lines are left-camera lines.
            if let Ok(mut m) = test_depths.lock() {
                m.insert(i, data.views[0].depth.clone());
            }
        }
        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
        progress(n, total);
        Ok((written.len(), written.iter().map(|p| file_size(p)).sum()))
    });
    let mut bytes = 0u64;
    for r in results {
        let (n, b) = r?;
        files += n;
        bytes += b;
    }

    let splits = split_dir(out);
    create_dir(&splits)?;
    for split in [Split::Train, Split::Val, Split::Test] {
        let p = splits.join(split.file_name());
        write_text(&p, &format_split(&cfg.split_lines(split)))?;
        files += 1;
    }
    let depths = test_depths.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut stacked = Vec::with_capacity(depths.len() * cfg.width * cfg.height);
    for d in depths.values() {
        stacked.extend_from_slice(&d.data);
    }
    let array = NpyArray::new(
        "data",
        vec![depths.len(), cfg.height, cfg.width],
        NpyData::F32(stacked),
    )?;
    let npz = splits.join("gt_depths.npz");
    write_npz(&npz, &BTreeMap::from([("data".to_string(), array)]))?;
    bytes += file_size(&npz);
    let config_json = serde_json::to_string_pretty(cfg).map_err(|e| {
        DataError::Config(format!("cannot serialise the synthetic configuration: {e}"))
    })?;
    write_text(&out.join("synthetic_config.json"), &(config_json + "\n"))?;
    files += 2;
    tracing::info!(
        "wrote {} frames ({} files, {:.1} MB) to {}",
        total,
        files,
        bytes as f64 / 1e6,
        out.display()
    );
    Ok(WriteSummary {
        frames: total,
        files,
        bytes,
    })
}
