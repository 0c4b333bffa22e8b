//! The dashboard's pictures, made from what the coordinator already receives: the first sample of a branch's
//! exchanged (or previewed) f16 maps coloured with the paper's colour maps — magma on disparity for depth, hot
//! on log σ for uncertainty (`mdd_common::viz`) — and the input thumbnail a worker sends with its metrics.

use bytes::Bytes;
use mdd_api::prediction::CheckedPrediction;
use mdd_common::viz::{self, VizError};

/// A PNG and its size.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    pub png: Bytes,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    #[error("the maps of step {step} hold no sample")]
    Empty { step: u64 },
    #[error("colouring the maps: {0}")]
    Colour(#[from] VizError),
    #[error("the input thumbnail of step {step} is not a readable PNG ({source}); the worker sent it with its metrics")]
    Thumbnail {
        step: u64,
        source: image::ImageError,
    },
}

/// Depth and log σ of the first sample of `maps`, as f32, row-major (the maps were checked on arrival).
pub fn first_sample(maps: &CheckedPrediction) -> Result<(Vec<f32>, Vec<f32>), PictureError> {
    maps.first_sample()
        .ok_or(PictureError::Empty { step: maps.step() })
}

/// The first sample's depth (magma on 1/depth, Monodepth2's min–95th-percentile range) and uncertainty (hot
/// on log σ, min–max), at the maps' resolution.
pub fn depth_and_sigma(maps: &CheckedPrediction) -> Result<(Picture, Picture), PictureError> {
    let (depth, log_sigma) = first_sample(maps)?;
    let (w, h) = (maps.width() as usize, maps.height() as usize);
    let depth_png = viz::depth_to_png(&depth, w, h)?;
    let sigma_png = viz::log_sigma_to_png(&log_sigma, w, h)?;
    let picture = |png: Vec<u8>| Picture {
        png: png.into(),
        width: maps.width(),
        height: maps.height(),
    };
    Ok((picture(depth_png), picture(sigma_png)))
}

/// A worker's input thumbnail, checked to decode; its bytes are served as they came.
pub fn thumbnail(png: &Bytes, step: u64) -> Result<Picture, PictureError> {
    let img = image::load_from_memory_with_format(png, image::ImageFormat::Png)
        .map_err(|source| PictureError::Thumbnail { step, source })?;
    Ok(Picture {
        png: png.clone(),
        width: img.width(),
        height: img.height(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mdd_api::codec::encode_f16;
    use mdd_api::pb;

    /// Two samples of 3×2; the first has depths 1..6 m and log σ −2..3, the second is constant.
    fn two_samples() -> CheckedPrediction {
        let mut depth: Vec<f32> = (1..=6).map(|d| d as f32).collect();
        depth.extend([50.0; 6]);
        let mut ls: Vec<f32> = (-2..=3).map(|s| s as f32).collect();
        ls.extend([0.0; 6]);
        CheckedPrediction::check(pb::Prediction {
            step: 4,
            sample_ids: vec!["a".into(), "b".into()],
            batch: 2,
            height: 2,
            width: 3,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&depth),
            log_sigma: encode_f16(&ls),
            signal: Default::default(),
        })
        .unwrap()
    }

    #[test]
    fn the_first_sample_is_coloured_at_the_maps_resolution() {
        let maps = two_samples();
        let (d, s) = first_sample(&maps).unwrap();
        assert_eq!(d, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(s, vec![-2.0, -1.0, 0.0, 1.0, 2.0, 3.0]);
        let (depth, sigma) = depth_and_sigma(&maps).unwrap();
        assert_eq!(
            (depth.width, depth.height, sigma.width, sigma.height),
            (3, 2, 3, 2)
        );
        let depth_img = image::load_from_memory(&depth.png).unwrap().to_rgb8();
        // Disparities 1/1 … 1/6: the nearest pixel (1 m) is above the 95th percentile → magma's last entry;
        // the farthest (6 m) is the minimum → magma's first.
        assert_eq!(depth_img.get_pixel(0, 0).0, [252, 253, 191]);
        assert_eq!(depth_img.get_pixel(2, 1).0, [0, 0, 4]);
        let sigma_img = image::load_from_memory(&sigma.png).unwrap().to_rgb8();
        // log σ −2 (min) → hot's first entry, 3 (max) → white.
        assert_eq!(sigma_img.get_pixel(0, 0).0, [11, 0, 0]);
        assert_eq!(sigma_img.get_pixel(2, 1).0, [255, 255, 255]);
    }

    #[test]
    fn empty_maps_and_bad_thumbnails_say_what_is_wrong() {
        let empty = CheckedPrediction::check(pb::Prediction {
            step: 4,
            dtype: pb::Dtype::F16 as i32,
            height: 2,
            width: 3,
            ..Default::default()
        })
        .unwrap();
        let err = first_sample(&empty).unwrap_err().to_string();
        assert_eq!(err, "the maps of step 4 hold no sample");
        let err = thumbnail(&Bytes::from_static(b"not a png"), 7)
            .unwrap_err()
            .to_string();
        assert!(err.contains("thumbnail of step 7"), "{err}");
        let png = viz::encode_png(&image::RgbImage::new(5, 3)).unwrap();
        let t = thumbnail(&png.into(), 7).unwrap();
        assert_eq!((t.width, t.height), (5, 3));
    }
}
