//! Cityscapes as the paper evaluates on it ("without fine-tune": a model trained on KITTI, tested on
//! Cityscapes): the left image with its bottom 25 % (the car hood) cropped and resized to the network's size,
//! and the depth from the stereo disparity as ground truth, cropped the same way, at native resolution.
//!
//! Layout under `root`, as Cityscapes' packages unpack (`STEM` = `<city>_<seq>_<frame>`):
//! ```text
//! leftImg8bit/<split>/<city>/STEM_leftImg8bit.png
//! rightImg8bit/<split>/<city>/STEM_rightImg8bit.png   (the stereo frame, only when asked for)
//! disparity/<split>/<city>/STEM_disparity.png          uint16 p: disparity d = (p − 1)/256 px, p = 0 invalid
//! camera/<split>/<city>/STEM_camera.json               extrinsic.baseline (m), intrinsic.fx, fy, u0, v0 (px)
//! ```
//! Depth is `baseline · fx / d` where `d > 0` (so `p ≥ 2`), 0 elsewhere. The crop keeps rows
//! `0 .. floor(0.75·H)` (768 of Cityscapes' 1024); the intrinsics keep fx, fy, u0, v0 (the crop removes rows
//! below the principal point only) and are scaled to the network's size. Opening a split lists every left
//! image; images without their disparity or camera file are skipped and counted in a [`SkipReport`].

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::bounded_read::{read_bounded, MAX_IMAGE_BYTES};
use super::calib::scale_intrinsics;
use super::config::{DataConfig, GtSource, SparseSource};
use super::error::DataError;
use super::excerpt::excerpt;
use super::image::{DepthMap, Image, Rgb8};
use super::image_io::{read_rgb, MAX_REASON_CHARS};
use super::resize::resize_rgb8;
use super::sample::{Dataset, FrameId, Sample, Side};
use super::skip_report::SkipReport;

/// The share of rows kept from the top (the bottom quarter shows the car's hood).
pub const KEEP_ROWS: f64 = 0.75;
/// Largest camera file read.
const MAX_CAMERA_JSON_BYTES: u64 = 64 << 10;

/// The rows kept of an image `h` rows high.
pub fn kept_rows(h: usize) -> usize {
    ((h as f64) * KEEP_ROWS).floor() as usize
}

/// File paths of one Cityscapes tree.
#[derive(Clone, Debug)]
pub struct CityscapesLayout {
    pub root: PathBuf,
}

impl CityscapesLayout {
    fn file(&self, folder: &str, split: &str, city: &str, stem: &str, suffix: &str) -> PathBuf {
        self.root
            .join(folder)
            .join(split)
            .join(city)
            .join(format!("{stem}_{suffix}"))
    }

    pub fn left(&self, f: &CityscapesFrame) -> PathBuf {
        self.file("leftImg8bit", &f.split, &f.city, &f.stem, "leftImg8bit.png")
    }

    pub fn right(&self, f: &CityscapesFrame) -> PathBuf {
        self.file(
            "rightImg8bit",
            &f.split,
            &f.city,
            &f.stem,
            "rightImg8bit.png",
        )
    }

    pub fn disparity(&self, f: &CityscapesFrame) -> PathBuf {
        self.file("disparity", &f.split, &f.city, &f.stem, "disparity.png")
    }

    pub fn camera(&self, f: &CityscapesFrame) -> PathBuf {
        self.file("camera", &f.split, &f.city, &f.stem, "camera.json")
    }
}

/// One image of a split.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CityscapesFrame {
    pub split: String,
    pub city: String,
    /// `<city>_<seq>_<frame>`.
    pub stem: String,
}

impl CityscapesFrame {
    /// `<split>/<city>/<stem>`.
    pub fn id(&self) -> String {
        format!("{}/{}/{}", self.split, self.city, self.stem)
    }
}

/// The parts of a `camera/*.json` file the loader uses.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct CityscapesCamera {
    pub extrinsic: Extrinsic,
    pub intrinsic: Intrinsic,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct Extrinsic {
    /// Stereo baseline, metres.
    pub baseline: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct Intrinsic {
    pub fx: f64,
    pub fy: f64,
    pub u0: f64,
    pub v0: f64,
}

impl CityscapesCamera {
    /// Reads and checks a camera file (positive finite baseline and focal lengths, finite centre).
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let io = |e| DataError::io(path, "a Cityscapes image (camera)", e);
        let len = std::fs::metadata(path).map_err(io)?.len();
        if len > MAX_CAMERA_JSON_BYTES {
            return Err(DataError::Corrupt {
                path: path.to_path_buf(),
                reason: format!("{len} bytes is too large for a camera file"),
            });
        }
        let text = std::fs::read(path).map_err(io)?;
        let cam: CityscapesCamera = serde_json::from_slice(&text).map_err(|e| DataError::Calib {
            path: path.to_path_buf(),
            reason: format!(
                "not a Cityscapes camera file (needs extrinsic.baseline and intrinsic.fx, fy, u0, v0): \
                 line {}, column {}",
                e.line(),
                e.column()
            ),
        })?;
        let i = cam.intrinsic;
        let ok = cam.extrinsic.baseline.is_finite()
            && cam.extrinsic.baseline > 0.0
            && i.fx.is_finite()
            && i.fx > 0.0
            && i.fy.is_finite()
            && i.fy > 0.0
            && i.u0.is_finite()
            && i.v0.is_finite();
        if !ok {
            return Err(DataError::Calib {
                path: path.to_path_buf(),
                reason: "baseline, fx and fy must be finite and positive, u0 and v0 finite".into(),
            });
        }
        Ok(cam)
    }
}

/// Ground-truth depth from a Cityscapes disparity PNG (uint16 `p`, `d = (p − 1)/256`, 0 invalid):
/// `baseline · fx / d` where `d > 0`, else 0; only the top `rows` rows.
pub fn read_disparity_depth(
    path: &Path,
    cam: &CityscapesCamera,
    rows: usize,
) -> Result<DepthMap, DataError> {
    let bytes = read_bounded(path, MAX_IMAGE_BYTES, "a Cityscapes image (disparity)")?;
    let refused = |reason: String| DataError::Decode {
        path: path.to_path_buf(),
        reason,
    };
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(refused("it is not a PNG file".to_string()));
    }
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| refused(excerpt(&e.to_string(), MAX_REASON_CHARS)))?;
    let image::DynamicImage::ImageLuma16(img) = img else {
        return Err(DataError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "a Cityscapes disparity PNG must be 16-bit greyscale, found {:?}",
                img.color()
            ),
        });
    };
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rows = rows.min(h);
    let bf = cam.extrinsic.baseline * cam.intrinsic.fx;
    let data = img.as_raw()[..rows * w]
        .iter()
        .map(|&p| {
            if p <= 1 {
                0.0
            } else {
                let d = (f64::from(p) - 1.0) / 256.0;
                (bf / d) as f32
            }
        })
        .collect();
    Ok(DepthMap { h: rows, w, data })
}

/// The top `rows` rows of an RGB image.
fn crop_top(img: Rgb8, rows: usize) -> Rgb8 {
    let rows = rows.min(img.h);
    let mut data = img.data;
    data.truncate(rows * img.w * 3);
    Rgb8 {
        w: img.w,
        h: rows,
        data,
    }
}

/// A Cityscapes split: `leftImg8bit/<split>/*/*_leftImg8bit.png` with their disparity and camera files.
pub struct CityscapesDataset {
    layout: CityscapesLayout,
    frames: Vec<CityscapesFrame>,
    cfg: DataConfig,
    report: SkipReport,
    name: String,
}

impl CityscapesDataset {
    /// Lists `split` (`train`, `val` or `test`) under `root`, cities and images in name order. `cfg` may ask
    /// for the current and the stereo frame, ground truth (`Auto` or `None`) and no sparse depth.
    pub fn open(root: &Path, split: &str, cfg: DataConfig) -> Result<Self, DataError> {
        cfg.validate()?;
        if split.is_empty() || split.contains(['/', '\\']) || split == ".." {
            return Err(DataError::Config(format!(
                "{split:?} is not a Cityscapes split name"
            )));
        }
        if cfg.sparse_source != SparseSource::None {
            return Err(DataError::Config(
                "Cityscapes has no LiDAR: open it with sparse_source = None".into(),
            ));
        }
        if let Some(f) = cfg
            .frames_to_load()
            .into_iter()
            .find(|f| matches!(f, FrameId::Prev | FrameId::Next))
        {
            return Err(DataError::Config(format!(
                "frame {} is not available: this loader reads Cityscapes' stereo pairs, not its sequences",
                f.monodepth_name()
            )));
        }
        if !matches!(cfg.gt_source, GtSource::Auto | GtSource::None) {
            return Err(DataError::Config(
                "Cityscapes' ground truth is its disparity: use gt_source Auto (or None)".into(),
            ));
        }
        let layout = CityscapesLayout {
            root: root.to_path_buf(),
        };
        let left_dir = root.join("leftImg8bit").join(split);
        let list = |dir: &Path| -> Result<Vec<PathBuf>, DataError> {
            let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(|e| DataError::io(dir, "the Cityscapes split", e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            v.sort();
            Ok(v)
        };
        let name = format!("cityscapes-{split}");
        let mut report = SkipReport::new();
        let mut frames = Vec::new();
        for city_dir in list(&left_dir)?.into_iter().filter(|p| p.is_dir()) {
            let Some(city) = city_dir
                .file_name()
                .and_then(|c| c.to_str())
                .map(str::to_string)
            else {
                continue;
            };
            for file in list(&city_dir)? {
                let Some(stem) = file
                    .file_name()
                    .and_then(|f| f.to_str())
                    .and_then(|f| f.strip_suffix("_leftImg8bit.png"))
                else {
                    continue;
                };
                let frame = CityscapesFrame {
                    split: split.to_string(),
                    city: city.clone(),
                    stem: stem.to_string(),
                };
                match Self::check(&layout, &frame, &cfg) {
                    Ok(()) => {
                        report.keep();
                        frames.push(frame);
                    }
                    Err(e) => report.skip(&e),
                }
            }
        }
        report.log(&name);
        if frames.is_empty() {
            return Err(DataError::NoSamples {
                split: left_dir.display().to_string(),
                summary: if report.total == 0 {
                    "no *_leftImg8bit.png under its city folders".into()
                } else {
                    report.to_string()
                },
            });
        }
        Ok(Self {
            layout,
            frames,
            cfg,
            report,
            name,
        })
    }

    fn check(
        layout: &CityscapesLayout,
        f: &CityscapesFrame,
        cfg: &DataConfig,
    ) -> Result<(), DataError> {
        let require = |p: PathBuf| {
            if p.is_file() {
                Ok(())
            } else {
                Err(DataError::Missing {
                    path: p,
                    needed_by: f.id(),
                })
            }
        };
        require(layout.camera(f))?;
        if cfg.gt_source == GtSource::Auto {
            require(layout.disparity(f))?;
        }
        if cfg.frames_to_load().contains(&FrameId::Stereo) {
            require(layout.right(f))?;
        }
        Ok(())
    }

    /// The images of the split, in order (sample `i` is frame `i`).
    pub fn frames(&self) -> &[CityscapesFrame] {
        &self.frames
    }

    /// What opening the split skipped.
    pub fn skip_report(&self) -> &SkipReport {
        &self.report
    }

    /// An image cropped and resized to the training size.
    fn view(&self, path: &Path, native: (usize, usize)) -> Result<Image, DataError> {
        let rgb = read_rgb(path)?;
        if (rgb.w, rgb.h) != native {
            return Err(DataError::Shape {
                path: path.to_path_buf(),
                what: "the right image".into(),
                got_w: rgb.w,
                got_h: rgb.h,
                want_w: native.0,
                want_h: native.1,
            });
        }
        let cropped = crop_top(rgb, kept_rows(native.1));
        Ok(resize_rgb8(&cropped, self.cfg.width, self.cfg.height).to_image())
    }
}

impl Dataset for CityscapesDataset {
    fn len(&self) -> usize {
        self.frames.len()
    }

    fn get(&self, index: usize) -> Result<Sample, DataError> {
        let f = self.frames.get(index).ok_or(DataError::IndexOutOfRange {
            index,
            len: self.frames.len(),
        })?;
        let cam = CityscapesCamera::read(&self.layout.camera(f))?;
        let left = read_rgb(&self.layout.left(f))?;
        let native = (left.w, left.h);
        let rows = kept_rows(left.h);
        let cropped = crop_top(left, rows);
        let mut frames = std::collections::BTreeMap::new();
        frames.insert(
            FrameId::Cur,
            resize_rgb8(&cropped, self.cfg.width, self.cfg.height).to_image(),
        );
        if self.cfg.frames_to_load().contains(&FrameId::Stereo) {
            frames.insert(FrameId::Stereo, self.view(&self.layout.right(f), native)?);
        }
        let i = cam.intrinsic;
        let k3 = [[i.fx, 0.0, i.u0], [0.0, i.fy, i.v0], [0.0, 0.0, 1.0]];
        let k = scale_intrinsics(&k3, (native.0, rows), (self.cfg.width, self.cfg.height));
        let gt_depth = if self.cfg.gt_source == GtSource::Auto {
            let path = self.layout.disparity(f);
            let gt = read_disparity_depth(&path, &cam, rows)?;
            if gt.w != native.0 {
                return Err(DataError::Shape {
                    path,
                    what: "the disparity map".into(),
                    got_w: gt.w,
                    got_h: gt.h,
                    want_w: native.0,
                    want_h: rows,
                });
            }
            Some(gt)
        } else {
            None
        };
        Ok(Sample {
            id: f.id(),
            frames,
            k,
            baseline: cam.extrinsic.baseline as f32,
            side: Side::Left,
            sparse_depth: None,
            gt_depth,
            instances: None,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }
}
