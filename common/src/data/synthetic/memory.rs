//! The in-memory view source of [`super::SyntheticDataset`]: rendered frames kept as the same
//! native-resolution data a loader would read back from the written files, with the velodyne
//! projections precomputed for the sizes the configuration asks for.

use std::collections::HashMap;
use std::sync::Arc;

use crate::data::assemble::ViewSource;
use crate::data::calib::Calibration;
use crate::data::error::DataError;
use crate::data::image::{DepthMap, Mask, Rgb8};
use crate::data::sample::Side;
use crate::data::split::SplitLine;
use crate::data::velodyne::project_to_depth;

use super::frame::FrameData;
use super::plan::drive_of_folder;

/// What is kept of one rendered frame. Index 0 is the left camera (2), 1 the right (3).
pub struct MemFrame {
    pub rgb: [Rgb8; 2],
    pub masks: [Mask; 2],
    pub dense: Option<[DepthMap; 2]>,
    pub annotated: Option<[DepthMap; 2]>,
    /// Velodyne projections keyed by (target width, height).
    pub velodyne: HashMap<(usize, usize), [DepthMap; 2]>,
}

fn side_index(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

impl MemFrame {
    /// Keeps what the configuration needs of `data`, projecting its scan at each of
    /// `velodyne_sizes` with `calib` exactly as a loader would.
    pub fn keep(
        data: FrameData,
        calib: &Calibration,
        keep_dense: bool,
        keep_annotated: bool,
        velodyne_sizes: &[(usize, usize)],
    ) -> Self {
        let mut velodyne = HashMap::new();
        for &size in velodyne_sizes {
            let maps = [2, 3].map(|cam| project_to_depth(&data.scan, calib, cam, size, false));
            velodyne.insert(size, maps);
        }
        let [l, r] = data.views;
        Self {
            dense: keep_dense.then(|| [l.depth.clone(), r.depth.clone()]),
            annotated: keep_annotated.then_some(data.annotated),
            rgb: [l.rgb, r.rgb],
            masks: [l.mask, r.mask],
            velodyne,
        }
    }
}

/// Rendered frames by (drive, frame).
pub struct MemoryViews {
    pub calib: Arc<Calibration>,
    pub frames: HashMap<(usize, usize), MemFrame>,
}

impl MemoryViews {
    fn frame(&self, folder: &str, frame: usize) -> Result<&MemFrame, DataError> {
        drive_of_folder(folder)
            .and_then(|d| self.frames.get(&(d, frame)))
            .ok_or_else(|| DataError::Missing {
                path: format!("synthetic:{folder}/{frame:010}").into(),
                needed_by: "the in-memory synthetic dataset (frame not generated)".to_string(),
            })
    }

    fn not_kept(folder: &str, frame: usize, what: &str) -> DataError {
        DataError::Config(format!(
            "synthetic:{folder}/{frame:010}: {what} was not kept for this data configuration"
        ))
    }
}

impl ViewSource for MemoryViews {
    fn calibration(&self, _line: &SplitLine) -> Result<Arc<Calibration>, DataError> {
        Ok(self.calib.clone())
    }

    fn rgb(&self, folder: &str, frame: usize, side: Side) -> Result<Rgb8, DataError> {
        Ok(self.frame(folder, frame)?.rgb[side_index(side)].clone())
    }

    fn velodyne_depth(
        &self,
        folder: &str,
        frame: usize,
        side: Side,
        target: (usize, usize),
    ) -> Result<DepthMap, DataError> {
        self.frame(folder, frame)?
            .velodyne
            .get(&target)
            .map(|m| m[side_index(side)].clone())
            .ok_or_else(|| Self::not_kept(folder, frame, "the velodyne projection at this size"))
    }

    fn annotated(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError> {
        self.frame(folder, frame)?
            .annotated
            .as_ref()
            .map(|m| m[side_index(side)].clone())
            .ok_or_else(|| Self::not_kept(folder, frame, "annotated depth"))
    }

    fn dense(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError> {
        self.frame(folder, frame)?
            .dense
            .as_ref()
            .map(|m| m[side_index(side)].clone())
            .ok_or_else(|| Self::not_kept(folder, frame, "dense depth"))
    }

    fn instances(&self, folder: &str, frame: usize, side: Side) -> Result<Option<Mask>, DataError> {
        Ok(Some(
            self.frame(folder, frame)?.masks[side_index(side)].clone(),
        ))
    }

    fn describe(&self, folder: &str, frame: usize, side: Side, what: &str) -> String {
        format!(
            "synthetic:{folder}/{frame:010} camera {} {what}",
            side.kitti_cam()
        )
    }
}
