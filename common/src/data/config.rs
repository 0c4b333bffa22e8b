//! What a dataset should deliver: resolution, frames, and where depth comes from.

use serde::{Deserialize, Serialize};

use super::error::DataError;
use super::sample::FrameId;

/// Where the supervised branch's sparse depth comes from.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SparseSource {
    /// One velodyne scan projected into the image (Monodepth2's `generate_depth_map` semantics,
    /// camera z-depth), projected directly at the training resolution.
    Velodyne,
    /// The depth benchmark's annotated maps (`proj_depth/groundtruth`), nearest-resized.
    Annotated,
    /// No sparse depth (e.g. the unsupervised branch).
    None,
}

/// Which map is the evaluation ground truth (`Sample::gt_depth`, native resolution).
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtSource {
    /// The dense map (`proj_depth/dense`, synthetic data only) if the dataset has one, else the
    /// annotated map if present, else the velodyne projection; decided once per dataset from
    /// its first sample, like Monodepth2's `check_depth`.
    Auto,
    /// Dense rendered depth (`proj_depth/dense/image_0X`, uint16 PNG; synthetic data only).
    Dense,
    /// Annotated depth (`proj_depth/groundtruth/image_0X`).
    Annotated,
    /// The velodyne scan projected at native resolution (Monodepth2 training-time `depth_gt`).
    Velodyne,
    /// No ground truth.
    None,
}

fn default_frames() -> Vec<FrameId> {
    vec![FrameId::Cur, FrameId::Prev, FrameId::Next, FrameId::Stereo]
}

fn default_sparse() -> SparseSource {
    SparseSource::Velodyne
}

fn default_gt() -> GtSource {
    GtSource::Auto
}

fn default_true() -> bool {
    true
}

/// What every dataset delivers. `Cur` is always loaded, whether or not `frames` lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataConfig {
    /// Training width in pixels.
    pub width: usize,
    /// Training height in pixels.
    pub height: usize,
    #[serde(default = "default_frames")]
    pub frames: Vec<FrameId>,
    #[serde(default = "default_sparse")]
    pub sparse_source: SparseSource,
    #[serde(default = "default_gt")]
    pub gt_source: GtSource,
    /// Load instance masks (`instances_0X/data/*.png` beside the images) when present.
    #[serde(default = "default_true")]
    pub instances: bool,
    /// Image file extension (`png` or `jpg`); `None` picks whichever the first sample has.
    #[serde(default)]
    pub image_ext: Option<String>,
}

impl DataConfig {
    /// Frames {0, −1, +1, s}, velodyne sparse depth, automatic GT, masks if present.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            frames: default_frames(),
            sparse_source: default_sparse(),
            gt_source: default_gt(),
            instances: true,
            image_ext: None,
        }
    }

    /// Checks sizes and the extension.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.width == 0 || self.height == 0 {
            return Err(DataError::Config(format!(
                "training size {}x{} must be positive",
                self.width, self.height
            )));
        }
        if let Some(ext) = &self.image_ext {
            if ext != "png" && ext != "jpg" {
                return Err(DataError::Config(format!(
                    "image_ext {ext:?} must be \"png\" or \"jpg\""
                )));
            }
        }
        Ok(())
    }

    /// The frames to load, `Cur` first, without duplicates.
    pub fn frames_to_load(&self) -> Vec<FrameId> {
        let mut out = vec![FrameId::Cur];
        for &f in &self.frames {
            if !out.contains(&f) {
                out.push(f);
            }
        }
        out
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        Self::new(640, 192)
    }
}
