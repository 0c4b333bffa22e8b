//! One training sample and the dataset interface the trainer consumes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::error::DataError;
use super::image::{DepthMap, Image, Mask};

/// Which image of a sample: the temporal neighbours (−1, +1), the current frame (0) and the
/// other camera of the stereo pair at the current time ("s").
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameId {
    Prev,
    Cur,
    Next,
    Stereo,
}

impl FrameId {
    /// The frame's Monodepth2 name: `-1`, `0`, `1` or `s`.
    pub fn monodepth_name(self) -> &'static str {
        match self {
            FrameId::Prev => "-1",
            FrameId::Cur => "0",
            FrameId::Next => "1",
            FrameId::Stereo => "s",
        }
    }
}

/// Which camera of the stereo rig a sample's current frame comes from (KITTI `image_02` is
/// left, `image_03` right).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// The other camera.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// KITTI camera number: 2 (left colour) or 3 (right colour).
    pub fn kitti_cam(self) -> usize {
        match self {
            Side::Left => 2,
            Side::Right => 3,
        }
    }

    /// The letter used in split files: `l` or `r`.
    pub fn letter(self) -> char {
        match self {
            Side::Left => 'l',
            Side::Right => 'r',
        }
    }

    /// Monodepth2's `side_sign` for `stereo_T`: −1 for the left camera, +1 for the right.
    pub fn sign(self) -> f32 {
        match self {
            Side::Left => -1.0,
            Side::Right => 1.0,
        }
    }
}

/// One training sample, everything at the training resolution except `gt_depth`.
///
/// The trainer builds `stereo_T` from `side`, `baseline` and whether the sample was flipped:
/// `T[0,3] = side.sign() · (−1 if flipped else 1) · baseline` (Monodepth2's convention with the
/// rig's real baseline).
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// The Monodepth2 split line, e.g. `2011_09_26/2011_09_26_drive_0001_sync 12 l`.
    pub id: String,
    /// The requested frames at training resolution, RGB in [0, 1]. Always holds `Cur`.
    pub frames: BTreeMap<FrameId, Image>,
    /// Pinhole intrinsics in pixels at the training resolution (0-based pixel centres).
    pub k: [[f32; 4]; 4],
    /// Stereo baseline in metres (> 0).
    pub baseline: f32,
    pub side: Side,
    /// Sparse depth for the supervised branch, at training resolution.
    pub sparse_depth: Option<DepthMap>,
    /// Evaluation ground truth at its native resolution.
    pub gt_depth: Option<DepthMap>,
    /// Instance mask of the current frame, at training resolution.
    pub instances: Option<Mask>,
}

impl Sample {
    /// The current frame (always present).
    pub fn cur(&self) -> &Image {
        // Every constructor inserts Cur.
        &self.frames[&FrameId::Cur]
    }

    /// Training width and height.
    pub fn size(&self) -> (usize, usize) {
        let cur = self.cur();
        (cur.w, cur.h)
    }

    /// Mirrors the sample left to right: every frame, the sparse and GT depth and the mask.
    ///
    /// The principal point is mirrored too, `cx' = W − 1 − cx`, so `k` stays exact for any cx.
    /// (Monodepth2 keeps K unchanged on flip, which is exact only when cx = (W − 1)/2; its
    /// normalised cx = 0.5·W is half a pixel off that. For KITTI's real P_rect, cx ≈ 609.6 at
    /// W = 1242, keeping K would be about 11 px off at 640 wide.) Flipping twice restores the
    /// sample. The stereo sign is not stored here: the trainer derives it from `flipped`.
    pub fn flip_horizontal(&mut self) {
        let (w, _) = self.size();
        for img in self.frames.values_mut() {
            img.flip_horizontal();
        }
        if let Some(d) = &mut self.sparse_depth {
            d.flip_horizontal();
        }
        if let Some(d) = &mut self.gt_depth {
            d.flip_horizontal();
        }
        if let Some(m) = &mut self.instances {
            m.flip_horizontal();
        }
        self.k[0][2] = (w as f32 - 1.0) - self.k[0][2];
    }
}

/// A source of samples, indexable like a PyTorch map-style dataset.
pub trait Dataset: Send + Sync {
    fn len(&self) -> usize;
    fn get(&self, index: usize) -> Result<Sample, DataError>;
    fn name(&self) -> &str;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
