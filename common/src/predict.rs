//! Depth and uncertainty for a user's own image, at the image's own resolution (`worker predict`), from a
//! branch's depth network rebuilt from its checkpoint alone ([`LoadedModel`]).
//!
//! The image (any size; RGB, RGBA or grey; PNG or JPEG) is resized to the network's input size with the
//! antialiased Lanczos-3 filter the data pipeline trains with ([`resize_rgb8`]), goes through the network in
//! eval mode, and the finest sigmoid disparity and log σ are resized back to the original size bilinearly
//! (OpenCV `INTER_LINEAR`, as Monodepth2 upsamples with `align_corners = False`). Depth is then
//! `disp_to_depth` of the full-size disparity: interpolating the disparity, not the depth, as Monodepth2 does.
//!
//! [`write_prediction`] writes, for an input named `STEM.ext`, first the files Monodepth2's `test_simple.py`
//! writes, under its names and with its content:
//! `STEM_disp.npy` (float32 1×1×h×w, the scaled disparity `disp_to_depth` gives, at the network's resolution),
//! `STEM_depth.npy` (float32 1×1×h×w depth in metres at the network's resolution: what `test_simple.py
//! --pred_metric_depth` writes, without its ×5.4, since this depth is metric already) and `STEM_disp.jpeg` (the
//! disparity at the image's resolution in magma, from its minimum to its 95th percentile); then ours, at the
//! image's resolution H×W: `STEM_depth_fullres.npy` (float32 metres), `STEM_depth.png` (uint16, value/256 m:
//! KITTI's convention, 0 where the depth does not fit), `STEM_uncertainty.npy` (float32 log σ) and
//! `STEM_uncertainty_hot.png` (log σ coloured hot, min to max).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::checkpoint::{self, CheckpointError};
use crate::data::image_io::depth_png_bytes;
use crate::data::resize::resize_rgb8;
use crate::data::{DepthMap, Rgb8};
use crate::geometry::{disp_to_depth, disp_to_depth_value};
use crate::init::SeededVarMap;
use crate::metrics::{resize_inter_linear, MapView, MetricsError};
use crate::model::DepthNet;
use crate::npy::{to_npy_bytes, NpyArray, NpyData};
use crate::spec::{Branch, JobSpec};
use crate::train::{build_networks, load_model_vars, TrainError, DTYPE};
use crate::viz::{depth_to_color, encode_jpeg, log_sigma_to_png, VizError};

/// A depth network rebuilt from a checkpoint alone (eval, predict, export).
pub struct LoadedModel {
    pub spec: JobSpec,
    pub branch: Branch,
    pub net: DepthNet,
    pub device: Device,
    pub next_step: u64,
}

impl LoadedModel {
    /// The checkpoint's embedded spec and branch, and its weights in the networks that branch trains (the
    /// pose network too, when it has one, so that the checkpoint's parameter set matches exactly).
    pub fn from_checkpoint(bytes: &[u8], device: &Device) -> Result<LoadedModel, TrainError> {
        let ck = checkpoint::decode(bytes)?;
        let spec = JobSpec::from_toml(ck.meta("spec")?)
            .map_err(|e| CheckpointError::Corrupt(format!("embedded job spec: {e}")))?;
        let branch: Branch = ck
            .meta("branch")?
            .parse()
            .map_err(CheckpointError::Corrupt)?;
        let vars = SeededVarMap::new(0);
        let (net, _pose) = build_networks(&spec, branch, vars.var_builder(DTYPE, device))?;
        load_model_vars(&vars, &ck)?;
        Ok(LoadedModel {
            next_step: ck.meta_u64("next_step")?,
            spec,
            branch,
            net,
            device: device.clone(),
        })
    }
}

/// What can go wrong predicting for one image.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    #[error("{path}: cannot read the file: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable PNG or JPEG image: {source}")]
    Decode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: the image has no pixels ({width}x{height})")]
    EmptyImage {
        path: PathBuf,
        width: usize,
        height: usize,
    },
    #[error(
        "network input size {width}x{height} is invalid: both sides must be positive multiples of 32 \
         (the encoder downsamples 32 times)"
    )]
    NetworkSize { width: usize, height: usize },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("a {width}x{height} prediction needs {} values per map, but has {depth} depth and {log_sigma} log sigma values", width * height)]
    Shape {
        width: usize,
        height: usize,
        depth: usize,
        log_sigma: usize,
    },
    #[error("resizing the prediction: {0}")]
    Resize(#[from] MetricsError),
    #[error("colourising the prediction: {0}")]
    Viz(#[from] VizError),
    #[error("the network failed: {0}")]
    Network(#[from] candle_core::Error),
}

/// A prediction at the input image's resolution, row-major `height × width`, and the network's own output.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    pub width: usize,
    pub height: usize,
    /// Depth in metres.
    pub depth: Vec<f32>,
    /// log σ of the depth.
    pub log_sigma: Vec<f32>,
    /// The network's input size.
    pub net_width: usize,
    pub net_height: usize,
    /// The scaled disparity of `disp_to_depth` at the network's resolution, row-major (Monodepth2's
    /// `scaled_disp`; depth = 1/value).
    pub net_disp: Vec<f32>,
}

/// Reads a PNG or JPEG as 8-bit RGB: grey is replicated to three channels, alpha is dropped, 16-bit
/// images are scaled to 8 bits. Errors name the file.
pub fn read_image(path: &Path) -> Result<Rgb8, PredictError> {
    let bytes = std::fs::read(path).map_err(|source| PredictError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let decode_err = |source| PredictError::Decode {
        path: path.to_path_buf(),
        source,
    };
    let img = image::ImageReader::new(Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|source| PredictError::Read {
            path: path.to_path_buf(),
            source,
        })?
        .decode()
        .map_err(decode_err)?
        .into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return Err(PredictError::EmptyImage {
            path: path.to_path_buf(),
            width: w,
            height: h,
        });
    }
    Ok(Rgb8 {
        w,
        h,
        data: img.into_raw(),
    })
}

/// Predicts depth and log σ for `rgb` at its own resolution, running the network at `net_w × net_h`
/// (multiples of 32; normally the job's training size).
pub fn predict_image(
    net: &DepthNet,
    spec: &JobSpec,
    dev: &Device,
    rgb: &Rgb8,
    net_w: usize,
    net_h: usize,
) -> Result<Prediction, PredictError> {
    if net_w == 0 || net_h == 0 || !net_w.is_multiple_of(32) || !net_h.is_multiple_of(32) {
        return Err(PredictError::NetworkSize {
            width: net_w,
            height: net_h,
        });
    }
    let input = resize_rgb8(rgb, net_w, net_h).to_image();
    let x = Tensor::from_vec(input.data, (1, 3, net_h, net_w), dev)?;
    let out = net.forward_t(&x, false)?;
    let disp: Vec<f32> = out.disp[0].flatten_all()?.to_vec1()?;
    let log_sigma: Vec<f32> = out.log_sigma[0].flatten_all()?.to_vec1()?;
    let (scaled, _) = disp_to_depth(&out.disp[0], spec.model.min_depth, spec.model.max_depth)?;
    let net_disp: Vec<f32> = scaled.flatten_all()?.to_vec1()?;
    let (w, h) = (rgb.w, rgb.h);
    let disp = resize_inter_linear(
        MapView::new("predicted disparity", &disp, net_w, net_h)?,
        w,
        h,
    )?;
    let log_sigma = resize_inter_linear(
        MapView::new("predicted log sigma", &log_sigma, net_w, net_h)?,
        w,
        h,
    )?;
    let (min_d, max_d) = (spec.model.min_depth, spec.model.max_depth);
    let depth = disp
        .iter()
        .map(|&d| disp_to_depth_value(d, min_d, max_d))
        .collect();
    Ok(Prediction {
        width: w,
        height: h,
        depth,
        log_sigma,
        net_width: net_w,
        net_height: net_h,
        net_disp,
    })
}

/// JPEG quality of `STEM_disp.jpeg` (PIL's default, which `test_simple.py` saves with).
const JPEG_QUALITY: u8 = 75;

/// The files [`write_prediction`] writes for an input with file stem `stem`, in writing order.
pub fn output_paths(out_dir: &Path, stem: &str) -> [PathBuf; 7] {
    [
        "disp.npy",
        "depth.npy",
        "disp.jpeg",
        "depth_fullres.npy",
        "depth.png",
        "uncertainty.npy",
        "uncertainty_hot.png",
    ]
    .map(|suffix| out_dir.join(format!("{stem}_{suffix}")))
}

/// Writes the outputs of one prediction (see the module documentation) and returns their paths.
pub fn write_prediction(
    out_dir: &Path,
    stem: &str,
    p: &Prediction,
) -> Result<[PathBuf; 7], PredictError> {
    let paths = output_paths(out_dir, stem);
    let n = p.width * p.height;
    if p.depth.len() != n || p.log_sigma.len() != n {
        return Err(PredictError::Shape {
            width: p.width,
            height: p.height,
            depth: p.depth.len(),
            log_sigma: p.log_sigma.len(),
        });
    }
    let net_n = p.net_width * p.net_height;
    if p.net_disp.len() != net_n {
        return Err(PredictError::Shape {
            width: p.net_width,
            height: p.net_height,
            depth: p.net_disp.len(),
            log_sigma: p.net_disp.len(),
        });
    }
    let npy = |name: &str, shape: Vec<usize>, v: Vec<f32>| {
        let a =
            NpyArray::new(name, shape, NpyData::F32(v)).expect("the map sizes were checked above");
        to_npy_bytes(&a)
    };
    let net_shape = vec![1, 1, p.net_height, p.net_width];
    let net_depth: Vec<f32> = p.net_disp.iter().map(|d| 1.0 / d).collect();
    let depth_map = DepthMap {
        h: p.height,
        w: p.width,
        data: p.depth.clone(),
    };
    let contents: [Vec<u8>; 7] = [
        npy("disp", net_shape.clone(), p.net_disp.clone()),
        npy("depth", net_shape, net_depth),
        encode_jpeg(&depth_to_color(&p.depth, p.width, p.height)?, JPEG_QUALITY)?,
        npy("depth", vec![p.height, p.width], p.depth.clone()),
        depth_png_bytes(&depth_map),
        npy("log_sigma", vec![p.height, p.width], p.log_sigma.clone()),
        log_sigma_to_png(&p.log_sigma, p.width, p.height)?,
    ];
    for (path, bytes) in paths.iter().zip(contents) {
        std::fs::write(path, bytes).map_err(|source| PredictError::Write {
            path: path.clone(),
            source,
        })?;
    }
    Ok(paths)
}
