//! Building a [`Sample`] from native-resolution views, shared by every dataset so that the
//! in-memory synthetic data and the same data read from disk go through identical steps.

use std::collections::BTreeMap;
use std::sync::Arc;

use super::calib::Calibration;
use super::config::{DataConfig, GtSource, SparseSource};
use super::error::DataError;
use super::image::{DepthMap, Mask, Rgb8};
use super::resize::{resize_depth_nearest, resize_mask_nearest, resize_rgb8};
use super::sample::{FrameId, Sample, Side};
use super::split::SplitLine;

/// Where the native-resolution data of each view (drive folder, frame index, camera) comes from.
pub trait ViewSource: Send + Sync {
    /// The calibration of the line's date.
    fn calibration(&self, line: &SplitLine) -> Result<Arc<Calibration>, DataError>;
    /// The 8-bit colour image of one view.
    fn rgb(&self, folder: &str, frame: usize, side: Side) -> Result<Rgb8, DataError>;
    /// The velodyne scan of `frame` projected into `side`'s camera at `target` size.
    fn velodyne_depth(
        &self,
        folder: &str,
        frame: usize,
        side: Side,
        target: (usize, usize),
    ) -> Result<DepthMap, DataError>;
    /// The annotated (depth benchmark) map at native size.
    fn annotated(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError>;
    /// The dense rendered depth at native size (synthetic data only).
    fn dense(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError>;
    /// The instance mask at native size, `None` when the dataset has none for this view.
    fn instances(&self, folder: &str, frame: usize, side: Side) -> Result<Option<Mask>, DataError>;
    /// A file-like name for a view's data, for error messages.
    fn describe(&self, folder: &str, frame: usize, side: Side, what: &str) -> String;
}

/// The GT choice after `Auto` has been resolved for a dataset.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum ResolvedGt {
    Dense,
    Annotated,
    Velodyne,
    None,
}

impl ResolvedGt {
    /// Resolves a non-`Auto` source (`Auto` must be decided by the dataset).
    pub fn from_explicit(gt: GtSource) -> Option<Self> {
        match gt {
            GtSource::Auto => None,
            GtSource::Dense => Some(ResolvedGt::Dense),
            GtSource::Annotated => Some(ResolvedGt::Annotated),
            GtSource::Velodyne => Some(ResolvedGt::Velodyne),
            GtSource::None => Some(ResolvedGt::None),
        }
    }
}

fn check_size(
    src: &dyn ViewSource,
    line: &SplitLine,
    frame: usize,
    side: Side,
    what: &str,
    got: (usize, usize),
    want: (usize, usize),
) -> Result<(), DataError> {
    if got == want {
        return Ok(());
    }
    Err(DataError::Shape {
        path: src.describe(&line.folder, frame, side, what).into(),
        what: format!("{what} (calibration S_rect_02 says {}x{})", want.0, want.1),
        got_w: got.0,
        got_h: got.1,
        want_w: want.0,
        want_h: want.1,
    })
}

/// The (frame index, camera) a frame id of `line` refers to.
pub fn view_of(line: &SplitLine, f: FrameId) -> Result<(usize, Side), DataError> {
    let no_neighbour = || DataError::NoNeighbour {
        id: line.to_line(),
        which: f.monodepth_name().to_string(),
    };
    Ok(match f {
        FrameId::Cur => (line.frame, line.side),
        FrameId::Prev => (
            line.frame.checked_sub(1).ok_or_else(no_neighbour)?,
            line.side,
        ),
        FrameId::Next => (line.frame + 1, line.side),
        FrameId::Stereo => (line.frame, line.side.other()),
    })
}

/// Builds the sample of `line`: images resized to the training size with K scaled, sparse
/// depth, native-size GT and the resized instance mask, as `cfg` and `gt` ask.
pub fn assemble(
    src: &dyn ViewSource,
    line: &SplitLine,
    cfg: &DataConfig,
    gt: ResolvedGt,
) -> Result<Sample, DataError> {
    let calib = src.calibration(line)?;
    let native = calib.image_size;
    let target = (cfg.width, cfg.height);
    let mut frames = BTreeMap::new();
    for f in cfg.frames_to_load() {
        let (frame, side) = view_of(line, f)?;
        let rgb = src.rgb(&line.folder, frame, side)?;
        check_size(src, line, frame, side, "image", (rgb.w, rgb.h), native)?;
        frames.insert(f, resize_rgb8(&rgb, cfg.width, cfg.height).to_image());
    }
    let (frame, side) = (line.frame, line.side);
    let sparse_depth = match cfg.sparse_source {
        SparseSource::Velodyne => Some(src.velodyne_depth(&line.folder, frame, side, target)?),
        SparseSource::Annotated => {
            let a = src.annotated(&line.folder, frame, side)?;
            check_size(
                src,
                line,
                frame,
                side,
                "annotated depth",
                (a.w, a.h),
                native,
            )?;
            Some(resize_depth_nearest(&a, cfg.width, cfg.height))
        }
        SparseSource::None => None,
    };
    let gt_depth = match gt {
        ResolvedGt::Dense => {
            let d = src.dense(&line.folder, frame, side)?;
            check_size(src, line, frame, side, "dense depth", (d.w, d.h), native)?;
            Some(d)
        }
        ResolvedGt::Annotated => {
            let d = src.annotated(&line.folder, frame, side)?;
            check_size(
                src,
                line,
                frame,
                side,
                "annotated depth",
                (d.w, d.h),
                native,
            )?;
            Some(d)
        }
        ResolvedGt::Velodyne => Some(src.velodyne_depth(&line.folder, frame, side, native)?),
        ResolvedGt::None => None,
    };
    let instances = if cfg.instances {
        match src.instances(&line.folder, frame, side)? {
            Some(m) => {
                check_size(src, line, frame, side, "instance mask", (m.w, m.h), native)?;
                Some(resize_mask_nearest(&m, cfg.width, cfg.height))
            }
            None => None,
        }
    } else {
        None
    };
    Ok(Sample {
        id: line.to_line(),
        frames,
        k: calib.k_at(side.kitti_cam(), cfg.width, cfg.height),
        baseline: calib.baseline() as f32,
        side,
        sparse_depth,
        gt_depth,
        instances,
    })
}
