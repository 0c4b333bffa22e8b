//! KITTI loaders: the raw layout, annotated depth, Monodepth2 split files.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::assemble::{assemble, view_of, ResolvedGt, ViewSource};
use super::calib::Calibration;
use super::config::{DataConfig, GtSource, SparseSource};
use super::error::DataError;
use super::image::{DepthMap, Mask, Rgb8};
use super::image_io::{read_depth_png, read_mask_png, read_rgb};
use super::sample::{Dataset, Sample, Side};
use super::skip_report::SkipReport;
use super::split::{read_split_file, SplitLine};
use super::velodyne::{project_to_depth, read_bin};

/// File paths of one KITTI tree.
///
/// Layout under `root` (KITTI raw, plus the depth benchmark moved into it the way
/// mono-uncertainty's `prepare_kitti_data.sh` does):
/// ```text
/// <date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt
/// <date>/<drive>_sync/image_02|image_03/data/{:010}.png|jpg
/// <date>/<drive>_sync/velodyne_points/data/{:010}.bin
/// <date>/<drive>_sync/proj_depth/groundtruth/image_02|image_03/{:010}.png   (annotated, uint16/256)
///   (or, as unpacked from data_depth_annotated.zip: {train,val}/<drive>_sync/proj_depth/...)
/// <date>/<drive>_sync/proj_depth/dense/image_02|image_03/{:010}.png         (synthetic only)
/// <date>/<drive>_sync/instances_02|instances_03/data/{:010}.png             (optional masks)
/// ```
/// Opening a split checks, for every line, that the calibration parses and that every file the
/// configuration needs exists; lines that fail are skipped and counted by reason in a
/// [`SkipReport`] (logged), and a split with no usable line is an error. A file that turns out
/// corrupt when read is an error naming its path; [`KittiDataset::verify`] decodes every
/// sample once to find those up front.
#[derive(Clone, Debug)]
pub struct KittiLayout {
    pub root: PathBuf,
    /// Image extension without the dot: `png` or `jpg`.
    pub ext: String,
}

impl KittiLayout {
    pub fn image(&self, folder: &str, frame: usize, side: Side) -> PathBuf {
        self.root
            .join(folder)
            .join(format!("image_0{}", side.kitti_cam()))
            .join("data")
            .join(format!("{frame:010}.{}", self.ext))
    }

    pub fn velodyne(&self, folder: &str, frame: usize) -> PathBuf {
        self.root
            .join(folder)
            .join("velodyne_points")
            .join("data")
            .join(format!("{frame:010}.bin"))
    }

    fn proj_depth(root: &Path, folder: &str, kind: &str, frame: usize, side: Side) -> PathBuf {
        root.join(folder)
            .join("proj_depth")
            .join(kind)
            .join(format!("image_0{}", side.kitti_cam()))
            .join(format!("{frame:010}.png"))
    }

    /// The annotated map inside the raw tree, or else where `data_depth_annotated.zip` puts it
    /// (`{train,val}/<drive>_sync/...`) if that exists.
    pub fn annotated(&self, folder: &str, frame: usize, side: Side) -> PathBuf {
        let inside = Self::proj_depth(&self.root, folder, "groundtruth", frame, side);
        if inside.exists() {
            return inside;
        }
        let drive = folder.rsplit('/').next().unwrap_or(folder);
        for part in ["train", "val"] {
            let p = Self::proj_depth(&self.root.join(part), drive, "groundtruth", frame, side);
            if p.exists() {
                return p;
            }
        }
        inside
    }

    pub fn dense(&self, folder: &str, frame: usize, side: Side) -> PathBuf {
        Self::proj_depth(&self.root, folder, "dense", frame, side)
    }

    pub fn instances(&self, folder: &str, frame: usize, side: Side) -> PathBuf {
        self.root
            .join(folder)
            .join(format!("instances_0{}", side.kitti_cam()))
            .join("data")
            .join(format!("{frame:010}.png"))
    }

    pub fn date_dir(&self, date: &str) -> PathBuf {
        self.root.join(date)
    }
}

/// Reads views from files; calibrations are loaded once per date at open.
struct KittiFiles {
    layout: KittiLayout,
    calibs: HashMap<String, Arc<Calibration>>,
}

impl ViewSource for KittiFiles {
    fn calibration(&self, line: &SplitLine) -> Result<Arc<Calibration>, DataError> {
        match self.calibs.get(line.date()) {
            Some(c) => Ok(c.clone()),
            None => Calibration::load(&self.layout.date_dir(line.date())).map(Arc::new),
        }
    }

    fn rgb(&self, folder: &str, frame: usize, side: Side) -> Result<Rgb8, DataError> {
        read_rgb(&self.layout.image(folder, frame, side))
    }

    fn velodyne_depth(
        &self,
        folder: &str,
        frame: usize,
        side: Side,
        target: (usize, usize),
    ) -> Result<DepthMap, DataError> {
        let date = folder.split('/').next().unwrap_or(folder);
        let calib = match self.calibs.get(date) {
            Some(c) => c.clone(),
            None => Arc::new(Calibration::load(&self.layout.date_dir(date))?),
        };
        let points = read_bin(&self.layout.velodyne(folder, frame))?;
        Ok(project_to_depth(
            &points,
            &calib,
            side.kitti_cam(),
            target,
            false,
        ))
    }

    fn annotated(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError> {
        read_depth_png(&self.layout.annotated(folder, frame, side))
    }

    fn dense(&self, folder: &str, frame: usize, side: Side) -> Result<DepthMap, DataError> {
        read_depth_png(&self.layout.dense(folder, frame, side))
    }

    fn instances(&self, folder: &str, frame: usize, side: Side) -> Result<Option<Mask>, DataError> {
        let path = self.layout.instances(folder, frame, side);
        if !path.exists() {
            return Ok(None);
        }
        read_mask_png(&path).map(Some)
    }

    fn describe(&self, folder: &str, frame: usize, side: Side, what: &str) -> String {
        let path = match what {
            "annotated depth" => self.layout.annotated(folder, frame, side),
            "dense depth" => self.layout.dense(folder, frame, side),
            "instance mask" => self.layout.instances(folder, frame, side),
            _ => self.layout.image(folder, frame, side),
        };
        path.display().to_string()
    }
}

/// A KITTI split: the lines of a Monodepth2 split file whose files are all present.
pub struct KittiDataset {
    files: KittiFiles,
    lines: Vec<SplitLine>,
    cfg: DataConfig,
    gt: ResolvedGt,
    report: SkipReport,
    name: String,
}

fn require(path: PathBuf, needed_by: &str) -> Result<(), DataError> {
    if path.exists() {
        Ok(())
    } else {
        Err(DataError::Missing {
            path,
            needed_by: needed_by.to_string(),
        })
    }
}

impl KittiDataset {
    /// Opens the split `split_file` of the KITTI tree at `root` (see the module docs).
    pub fn open(root: &Path, split_file: &Path, data: DataConfig) -> Result<Self, DataError> {
        data.validate()?;
        if !root.is_dir() {
            return Err(DataError::Missing {
                path: root.to_path_buf(),
                needed_by: "the dataset root".to_string(),
            });
        }
        let all_lines = read_split_file(split_file)?;
        let name = format!("kitti:{}", split_file.display());
        let Some(first) = all_lines.first() else {
            return Err(DataError::NoSamples {
                split: split_file.display().to_string(),
                summary: "the split file has no lines".to_string(),
            });
        };
        let ext = match &data.image_ext {
            Some(e) => e.clone(),
            None => {
                let png = KittiLayout {
                    root: root.to_path_buf(),
                    ext: "png".into(),
                };
                if png.image(&first.folder, first.frame, first.side).exists() {
                    "png".to_string()
                } else {
                    "jpg".to_string()
                }
            }
        };
        let layout = KittiLayout {
            root: root.to_path_buf(),
            ext,
        };
        let gt = match ResolvedGt::from_explicit(data.gt_source) {
            Some(g) => g,
            None => Self::detect_gt(&layout, first),
        };

        let mut calibs: HashMap<String, Arc<Calibration>> = HashMap::new();
        let mut calib_errors: HashMap<String, DataError> = HashMap::new();
        let mut report = SkipReport::new();
        let mut lines = Vec::with_capacity(all_lines.len());
        for line in all_lines {
            let date = line.date().to_string();
            if !calibs.contains_key(&date) && !calib_errors.contains_key(&date) {
                match Calibration::load(&layout.date_dir(&date)) {
                    Ok(c) => {
                        calibs.insert(date.clone(), Arc::new(c));
                    }
                    Err(e) => {
                        calib_errors.insert(date.clone(), e);
                    }
                }
            }
            if let Some(e) = calib_errors.get(&date) {
                report.skip(e);
                continue;
            }
            match Self::check_line(&layout, &line, &data, gt) {
                Ok(()) => {
                    report.keep();
                    lines.push(line);
                }
                Err(e) => report.skip(&e),
            }
        }
        report.log(&name);
        if lines.is_empty() {
            return Err(DataError::NoSamples {
                split: split_file.display().to_string(),
                summary: report.to_string(),
            });
        }
        if data.instances {
            let l = &lines[0];
            let p = layout.instances(&l.folder, l.frame, l.side);
            if !p.exists() {
                tracing::warn!(
                    "{name}: no instance masks (e.g. {} is missing); instance-aware noise will fall back to whole-image noise",
                    p.display()
                );
            }
        }
        tracing::info!(
            "{name}: {} samples, images .{}, sparse depth {:?}, GT {:?}",
            lines.len(),
            layout.ext,
            data.sparse_source,
            gt
        );
        Ok(Self {
            files: KittiFiles { layout, calibs },
            lines,
            cfg: data,
            gt,
            report,
            name,
        })
    }

    /// `GtSource::Auto`: dense if the first line has it, else annotated, else velodyne.
    fn detect_gt(layout: &KittiLayout, first: &SplitLine) -> ResolvedGt {
        let (folder, frame, side) = (&first.folder, first.frame, first.side);
        if layout.dense(folder, frame, side).exists() {
            ResolvedGt::Dense
        } else if layout.annotated(folder, frame, side).exists() {
            ResolvedGt::Annotated
        } else if layout.velodyne(folder, frame).exists() {
            ResolvedGt::Velodyne
        } else {
            ResolvedGt::None
        }
    }

    /// Checks that every file `line` needs exists.
    fn check_line(
        layout: &KittiLayout,
        line: &SplitLine,
        cfg: &DataConfig,
        gt: ResolvedGt,
    ) -> Result<(), DataError> {
        let id = line.to_line();
        for f in cfg.frames_to_load() {
            let (frame, side) = view_of(line, f)?;
            require(
                layout.image(&line.folder, frame, side),
                &format!("{id} (frame {})", f.monodepth_name()),
            )?;
        }
        let (folder, frame, side) = (&line.folder, line.frame, line.side);
        if cfg.sparse_source == SparseSource::Velodyne || gt == ResolvedGt::Velodyne {
            require(layout.velodyne(folder, frame), &id)?;
        }
        if cfg.sparse_source == SparseSource::Annotated || gt == ResolvedGt::Annotated {
            require(layout.annotated(folder, frame, side), &id)?;
        }
        if gt == ResolvedGt::Dense {
            require(layout.dense(folder, frame, side), &id)?;
        }
        Ok(())
    }

    /// Decodes every sample once and reports those that fail (corrupt or inconsistent files).
    pub fn verify(&self) -> SkipReport {
        let mut report = SkipReport::new();
        for i in 0..self.lines.len() {
            match self.get(i) {
                Ok(_) => report.keep(),
                Err(e) => report.skip(&e),
            }
        }
        report.log(&format!("{} (decode pass)", self.name));
        report
    }

    /// What opening the split skipped.
    pub fn skip_report(&self) -> &SkipReport {
        &self.report
    }

    /// The usable lines, in split-file order (sample `i` is line `i`).
    pub fn lines(&self) -> &[SplitLine] {
        &self.lines
    }

    /// The GT map this dataset delivers.
    pub fn gt_source(&self) -> GtSource {
        match self.gt {
            ResolvedGt::Dense => GtSource::Dense,
            ResolvedGt::Annotated => GtSource::Annotated,
            ResolvedGt::Velodyne => GtSource::Velodyne,
            ResolvedGt::None => GtSource::None,
        }
    }

    pub fn layout(&self) -> &KittiLayout {
        &self.files.layout
    }
}

impl Dataset for KittiDataset {
    fn len(&self) -> usize {
        self.lines.len()
    }

    fn get(&self, index: usize) -> Result<Sample, DataError> {
        let line = self.lines.get(index).ok_or(DataError::IndexOutOfRange {
            index,
            len: self.lines.len(),
        })?;
        assemble(&self.files, line, &self.cfg, self.gt)
    }

    fn name(&self) -> &str {
        &self.name
    }
}
