//! `[dataset]`: where a job's training data comes from (the synthetic generator or a KITTI raw tree), its
//! resolution and its splits, with the checks that keep user-given paths inside the data roots.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use super::paths::check_path;
use super::SpecError;

/// Where the training data comes from.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetSpec {
    /// `synthetic` (generated in memory) or `kitti` (a KITTI raw tree on disk).
    pub source: DataSource,
    /// Training resolution.
    pub width: usize,
    pub height: usize,
    /// Synthetic: drives in all. With three or more the last is the test drive and the one before it the
    /// validation drive (with two: drive 1 is the test drive, drive 0 is split 85/15 into train/val).
    pub drives: usize,
    /// Synthetic, with three or more drives: how many of the last drives are held out for the test list
    /// (the drive before them is the validation drive).
    pub test_drives: usize,
    /// Synthetic: frames per drive.
    pub frames_per_drive: usize,
    /// Synthetic: seed of the scenes (independent of the job seed, so the jobs of a sweep share data).
    pub data_seed: u64,
    /// KITTI: root of the raw tree.
    pub root: Option<PathBuf>,
    /// KITTI: split files in Monodepth2's format, relative to `root` or absolute.
    pub train_split: Option<PathBuf>,
    pub val_split: Option<PathBuf>,
    pub test_split: Option<PathBuf>,
    /// The sup branch's sparse depth: `velodyne` (projected scans) or `annotated` (depth benchmark PNGs; a KITTI
    /// job that does not set it gets `annotated`, as the paper trains, see `JobSpec::from_toml`).
    pub sparse: SparseKind,
    /// Image file extension of the KITTI tree.
    pub ext: String,
    /// Validation images evaluated at each evaluation (0 = all).
    pub val_limit: usize,
    /// Synthetic: the scenes are rendered at `native_scale` × the training size and the images resized
    /// down to it, as KITTI's 1242×375 frames are to 640×192; the evaluation's ground truth stays at the
    /// native size.
    pub native_scale: usize,
    /// Synthetic: keep every n-th of the LiDAR's 64 lasers (1 = all).
    pub lidar_beam_stride: usize,
    /// Synthetic: the LiDAR's azimuth step in degrees (0.17 = the HDL-64E at 10 Hz, as in KITTI).
    pub lidar_azimuth_step: f64,
    /// Synthetic: the annotated depth (`sparse = "annotated"`): 0 = the dense depth wherever the LiDAR
    /// could have measured it; k > 0 = the scans of the frames f − k ..= f + k accumulated and cleaned
    /// against the rendered depth, as the depth benchmark's maps are (k = 5 there).
    pub annotated_window: usize,
    /// Synthetic: standard deviation of the cameras' per-pixel noise, in [0, 1] units (0 = clean renders).
    pub sensor_noise: f64,
    /// Synthetic: standard deviation of each view's gain (every frame and each of the two cameras its own
    /// draw; 0 = one exposure per frame for both cameras).
    pub exposure_jitter: f64,
}

impl Default for DatasetSpec {
    fn default() -> Self {
        DatasetSpec {
            source: DataSource::Synthetic,
            // Monodepth2's 640x192.
            width: 640,
            height: 192,
            drives: 4,
            test_drives: 1,
            frames_per_drive: 60,
            data_seed: 2022,
            root: None,
            train_split: None,
            val_split: None,
            test_split: None,
            sparse: SparseKind::Velodyne,
            ext: "png".into(),
            val_limit: 0,
            native_scale: 1,
            lidar_beam_stride: 1,
            lidar_azimuth_step: 0.17,
            annotated_window: 0,
            sensor_noise: 0.0,
            exposure_jitter: 0.0,
        }
    }
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DataSource {
    Synthetic,
    Kitti,
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum SparseKind {
    Velodyne,
    Annotated,
}

impl DatasetSpec {
    /// Resolution, drive counts and, for KITTI, the tree and split files (confined to `data_roots` when any
    /// are given, and present).
    pub fn validate(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        if self.width < 64
            || self.height < 64
            || !self.width.is_multiple_of(32)
            || !self.height.is_multiple_of(32)
        {
            return Err(SpecError::new(
                "dataset.width",
                format!(
                    "{}x{}: width and height must be multiples of 32 and at least 64 (the encoder's deepest features are 1/32 of the image and need 2 pixels for reflection padding)",
                    self.width, self.height
                ),
            ));
        }
        if self.width > 4096 || self.height > 4096 {
            return Err(SpecError::new(
                "dataset.width",
                "width and height must be at most 4096",
            ));
        }
        match self.source {
            DataSource::Synthetic => self.validate_synthetic()?,
            DataSource::Kitti => self.validate_kitti()?,
        }
        self.check_paths(data_roots)
    }

    /// The dataset's paths, as the coordinator checks them at submission and each worker again, against its
    /// own roots, before it reads anything: for KITTI the tree and the split files, confined to `data_roots`
    /// by their real paths (none = no confinement) and present; a synthetic job reads no files, so it may
    /// name none.
    pub fn check_paths(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        if self.source == DataSource::Synthetic {
            for (field, set) in [
                ("dataset.root", self.root.is_some()),
                ("dataset.train_split", self.train_split.is_some()),
                ("dataset.val_split", self.val_split.is_some()),
                ("dataset.test_split", self.test_split.is_some()),
            ] {
                if set {
                    return Err(SpecError::new(
                        field,
                        "is only read with source = \"kitti\" (a synthetic job reads no files); remove it",
                    ));
                }
            }
            return Ok(());
        }
        let root = self
            .root
            .as_ref()
            .ok_or_else(|| SpecError::new("dataset.root", "is required for source = \"kitti\""))?;
        check_path("dataset.root", root, data_roots, true)?;
        let train = self.train_split.as_ref().ok_or_else(|| {
            SpecError::new("dataset.train_split", "is required for source = \"kitti\"")
        })?;
        for (field, p) in [
            ("dataset.train_split", Some(train)),
            ("dataset.val_split", self.val_split.as_ref()),
            ("dataset.test_split", self.test_split.as_ref()),
        ] {
            if let Some(p) = p {
                let full = if p.is_absolute() {
                    p.clone()
                } else {
                    root.join(p)
                };
                check_path(field, &full, data_roots, false)?;
            }
        }
        Ok(())
    }

    fn validate_synthetic(&self) -> Result<(), SpecError> {
        if self.drives == 0 || self.drives > 1000 {
            return Err(SpecError::new(
                "dataset.drives",
                "must be between 1 and 1000",
            ));
        }
        if self.test_drives == 0 || (self.drives >= 3 && self.test_drives + 2 > self.drives) {
            return Err(SpecError::new(
                "dataset.test_drives",
                format!(
                    "{} with {} drives: must be at least 1 and leave one validation and one training drive (at most drives − 2)",
                    self.test_drives, self.drives
                ),
            ));
        }
        if self.frames_per_drive < 5 || self.frames_per_drive > 100_000 {
            return Err(SpecError::new(
                "dataset.frames_per_drive",
                "must be between 5 and 100000",
            ));
        }
        if !(1..=4).contains(&self.native_scale) {
            return Err(SpecError::new(
                "dataset.native_scale",
                format!("{}: must be 1, 2, 3 or 4", self.native_scale),
            ));
        }
        if !(1..=16).contains(&self.lidar_beam_stride) {
            return Err(SpecError::new(
                "dataset.lidar_beam_stride",
                format!("{}: must be between 1 and 16", self.lidar_beam_stride),
            ));
        }
        if !(self.lidar_azimuth_step.is_finite() && (0.01..=5.0).contains(&self.lidar_azimuth_step))
        {
            return Err(SpecError::new(
                "dataset.lidar_azimuth_step",
                format!(
                    "{}: must be within [0.01, 5] degrees",
                    self.lidar_azimuth_step
                ),
            ));
        }
        if self.annotated_window > 10 {
            return Err(SpecError::new(
                "dataset.annotated_window",
                format!("{}: must be at most 10 frames", self.annotated_window),
            ));
        }
        for (field, v, max) in [
            ("dataset.sensor_noise", self.sensor_noise, 0.2),
            ("dataset.exposure_jitter", self.exposure_jitter, 0.3),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(SpecError::new(
                    field,
                    format!("{v}: must be within [0, {max}]"),
                ));
            }
        }
        Ok(())
    }

    fn validate_kitti(&self) -> Result<(), SpecError> {
        if !matches!(self.ext.as_str(), "png" | "jpg") {
            return Err(SpecError::new("dataset.ext", "must be \"png\" or \"jpg\""));
        }
        Ok(())
    }
}
