//! The synthetic KITTI-like driving dataset: procedural street scenes seen by a KITTI-like
//! stereo rig with a 64-beam LiDAR, generated in memory ([`SyntheticDataset`]) or written in
//! the KITTI raw layout ([`writer::write_dataset`]). The same configuration always gives the
//! same data, and the in-memory samples equal those loaded back from the written files.

pub mod accel;
pub mod frame;
pub mod lidar;
pub mod memory;
pub mod parallel;
pub mod plan;
pub mod render;
pub mod rig;
pub mod scene;
pub mod sensor;
pub mod shapes;
pub mod texture;
pub mod writer;

use std::collections::{BTreeSet, HashMap};
use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::data::assemble::{assemble, ResolvedGt};
use crate::data::config::{DataConfig, SparseSource};
use crate::data::error::DataError;
use crate::data::sample::{Dataset, Sample};
use crate::data::split::{Split, SplitLine};

use self::frame::render_frame;
use self::lidar::Scanner;
use self::memory::{MemFrame, MemoryViews};
use self::parallel::parallel_map;
use self::rig::{Rig, DATE};
use self::scene::DriveScene;

fn default_azimuth_step() -> f64 {
    0.17
}

/// What to generate. Images are rendered at `width × height` (the dataset's native size).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SyntheticConfig {
    pub drives: usize,
    pub frames_per_drive: usize,
    pub width: usize,
    pub height: usize,
    pub seed: u64,
    /// LiDAR azimuth step in degrees (0.17: HDL-64E at 10 Hz, as in KITTI).
    #[serde(default = "default_azimuth_step")]
    pub lidar_azimuth_step_deg: f64,
    /// Held-out test drives at the end (used when there are at least `test_drives + 2` drives).
    #[serde(default = "default_test_drives")]
    pub test_drives: usize,
    /// Keep every n-th laser of the 64, from the top (1 = all 64). With a coarser azimuth step it
    /// thins the scan to a given density of points per pixel at a lower image resolution.
    #[serde(default = "default_beam_stride")]
    pub lidar_beam_stride: usize,
    /// The annotated depth: 0 = the dense depth wherever the LiDAR could have measured it (the limit
    /// of accumulating many scans); k > 0 = the scans of frames f − k ..= f + k accumulated into frame
    /// f and cleaned against the rendered depth, as the depth benchmark's maps are made (k = 5 there).
    #[serde(default)]
    pub annotated_window: usize,
    /// Standard deviation of the per-pixel Gaussian sensor noise added to every colour channel, in
    /// [0, 1] units (0 = the clean render).
    #[serde(default)]
    pub sensor_noise: f64,
    /// Standard deviation of a per-view gain (each camera of each frame its own draw), on top of the
    /// drive's slow exposure wobble (0 = both cameras and every frame share the drive's exposure).
    #[serde(default)]
    pub exposure_jitter: f64,
}

fn default_beam_stride() -> usize {
    1
}

fn default_test_drives() -> usize {
    1
}

impl Default for SyntheticConfig {
    /// The embedded default: 4 drives × 60 frames at 320×96.
    fn default() -> Self {
        Self {
            drives: 4,
            frames_per_drive: 60,
            width: 320,
            height: 96,
            seed: 0,
            lidar_azimuth_step_deg: default_azimuth_step(),
            test_drives: default_test_drives(),
            lidar_beam_stride: default_beam_stride(),
            annotated_window: 0,
            sensor_noise: 0.0,
            exposure_jitter: 0.0,
        }
    }
}

impl SyntheticConfig {
    /// Checks that the configuration can produce every split.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.drives == 0 {
            return Err(DataError::Config(
                "synthetic drives must be at least 1".into(),
            ));
        }
        if self.test_drives == 0 || (self.drives >= 3 && self.test_drives + 2 > self.drives) {
            return Err(DataError::Config(format!(
                "synthetic test_drives is {} with {} drives: at least 1, and with three or more drives at most drives − 2 (one validation and one training drive remain)",
                self.test_drives, self.drives
            )));
        }
        if self.frames_per_drive < 5 {
            return Err(DataError::Config(format!(
                "synthetic frames_per_drive is {}, but at least 5 are needed for train/val/test lines with neighbours",
                self.frames_per_drive
            )));
        }
        if self.width < 8 || self.height < 8 || self.width > 8192 || self.height > 8192 {
            return Err(DataError::Config(format!(
                "synthetic image size {}x{} must be between 8x8 and 8192x8192",
                self.width, self.height
            )));
        }
        if !(self.lidar_azimuth_step_deg >= 0.01 && self.lidar_azimuth_step_deg <= 5.0) {
            return Err(DataError::Config(format!(
                "lidar_azimuth_step_deg {} must be within [0.01, 5]",
                self.lidar_azimuth_step_deg
            )));
        }
        if !(1..=16).contains(&self.lidar_beam_stride) {
            return Err(DataError::Config(format!(
                "lidar_beam_stride {} must be within 1..=16",
                self.lidar_beam_stride
            )));
        }
        if self.annotated_window > 10 {
            return Err(DataError::Config(format!(
                "annotated_window {} must be at most 10 frames",
                self.annotated_window
            )));
        }
        for (name, v, max) in [
            ("sensor_noise", self.sensor_noise, 0.2),
            ("exposure_jitter", self.exposure_jitter, 0.3),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(DataError::Config(format!(
                    "{name} {v} must be within [0, {max}]"
                )));
            }
        }
        Ok(())
    }

    pub fn rig(&self) -> Rig {
        Rig::kitti_like(self.width, self.height)
    }

    pub fn scanner(&self) -> Scanner {
        Scanner::hdl64e(self.lidar_azimuth_step_deg).with_beam_stride(self.lidar_beam_stride)
    }

    /// The split's lines (see [`plan`]).
    pub fn split_lines(&self, split: Split) -> Vec<SplitLine> {
        plan::split_lines(
            self.seed,
            self.drives,
            self.test_drives,
            self.frames_per_drive,
            split,
        )
    }

    /// The drive's scene layout.
    pub fn drive_scene(&self, drive: usize) -> DriveScene {
        DriveScene::generate(self.seed, drive, self.frames_per_drive)
    }
}

/// The synthetic dataset generated in memory: every frame of the drives the split uses is
/// rendered once at construction (in parallel), then samples are assembled exactly as the
/// KITTI loader assembles them from the written files.
pub struct SyntheticDataset {
    views: MemoryViews,
    lines: Vec<SplitLine>,
    data: DataConfig,
    gt: ResolvedGt,
    name: String,
    config: SyntheticConfig,
}

impl SyntheticDataset {
    pub fn new(cfg: SyntheticConfig, split: Split, data: DataConfig) -> Result<Self, DataError> {
        cfg.validate()?;
        data.validate()?;
        let lines = cfg.split_lines(split);
        let name = format!("synthetic-{}", split.name());
        if lines.is_empty() {
            return Err(DataError::NoSamples {
                split: name,
                summary: "the configuration gives this split no lines".into(),
            });
        }
        // The dense map is the synthetic GT (Auto resolves to it, as the loader does when the
        // dense PNGs exist).
        let gt = ResolvedGt::from_explicit(data.gt_source).unwrap_or(ResolvedGt::Dense);
        let rig = cfg.rig();
        let scanner = cfg.scanner();
        let calib = Arc::new(
            rig.calibration()
                .parsed(&Path::new("synthetic").join(DATE))?,
        );
        let keep_dense = gt == ResolvedGt::Dense;
        let keep_annotated =
            gt == ResolvedGt::Annotated || data.sparse_source == SparseSource::Annotated;
        let mut velodyne_sizes = Vec::new();
        if data.sparse_source == SparseSource::Velodyne {
            velodyne_sizes.push((data.width, data.height));
        }
        if gt == ResolvedGt::Velodyne && !velodyne_sizes.contains(&calib.image_size) {
            velodyne_sizes.push(calib.image_size);
        }

        let drives: BTreeSet<usize> = lines
            .iter()
            .filter_map(|l| plan::drive_of_folder(&l.folder))
            .collect();
        let scenes: HashMap<usize, DriveScene> =
            drives.iter().map(|&d| (d, cfg.drive_scene(d))).collect();
        let jobs: Vec<(usize, usize)> = drives
            .iter()
            .flat_map(|&d| (0..cfg.frames_per_drive).map(move |f| (d, f)))
            .collect();
        let rendered = parallel_map(jobs.len(), |i| {
            let (d, f) = jobs[i];
            let data = render_frame(&cfg, &scenes[&d], &rig, &scanner, d, f, true);
            MemFrame::keep(data, &calib, keep_dense, keep_annotated, &velodyne_sizes)
        });
        let frames = jobs.into_iter().zip(rendered).collect();
        tracing::info!(
            "{name}: {} samples from {} drives × {} frames at {}x{}, served at {}x{}",
            lines.len(),
            drives.len(),
            cfg.frames_per_drive,
            cfg.width,
            cfg.height,
            data.width,
            data.height
        );
        Ok(Self {
            views: MemoryViews { calib, frames },
            lines,
            data,
            gt,
            name,
            config: cfg,
        })
    }

    /// The split lines, in order (sample `i` is line `i`).
    pub fn lines(&self) -> &[SplitLine] {
        &self.lines
    }

    pub fn config(&self) -> &SyntheticConfig {
        &self.config
    }
}

impl Dataset for SyntheticDataset {
    fn len(&self) -> usize {
        self.lines.len()
    }

    fn get(&self, index: usize) -> Result<Sample, DataError> {
        let line = self.lines.get(index).ok_or(DataError::IndexOutOfRange {
            index,
            len: self.lines.len(),
        })?;
        assemble(&self.views, line, &self.data, self.gt)
    }

    fn name(&self) -> &str {
        &self.name
    }
}
