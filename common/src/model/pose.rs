//! Monodepth2's pose network: a ResNet18 encoder on two stacked frames and the pose decoder
//! (squeeze 1×1, two 3×3, 1×1 to 6 values per frame, spatial mean, ×0.01).

use candle_core::{Module, Result, Tensor, D};
use candle_nn::VarBuilder;

use super::conv::{conv2d, Conv};
use super::resnet::{ResnetEncoder, ResnetEncoderConfig};
use super::scaled_channels;

#[derive(Clone, Debug)]
pub struct PoseDecoder {
    squeeze: Conv,
    pose0: Conv,
    pose1: Conv,
    pose2: Conv,
    frames: usize,
}

impl PoseDecoder {
    /// `c_enc`: channels of the last encoder feature; `frames`: transforms predicted (Monodepth2: 2, uses the first).
    pub fn new(c_enc: usize, width: f64, frames: usize, vb: VarBuilder) -> Result<Self> {
        let c = scaled_channels(256, width);
        Ok(PoseDecoder {
            squeeze: conv2d(c_enc, c, 1, 1, 0, true, vb.pp("squeeze"))?,
            pose0: conv2d(c, c, 3, 1, 1, true, vb.pp("pose_0"))?,
            pose1: conv2d(c, c, 3, 1, 1, true, vb.pp("pose_1"))?,
            pose2: conv2d(c, 6 * frames, 1, 1, 0, true, vb.pp("pose_2"))?,
            frames,
        })
    }

    /// Returns (axis-angle, translation) of the first predicted transform, each [B, 3].
    pub fn forward(&self, f4: &Tensor) -> Result<(Tensor, Tensor)> {
        let x = self.squeeze.forward(f4)?.relu()?;
        let x = self.pose0.forward(&x)?.relu()?;
        let x = self.pose1.forward(&x)?.relu()?;
        let x = self.pose2.forward(&x)?;
        let out = (x.mean(D::Minus1)?.mean(D::Minus1)? * 0.01)?; // [B, 6·frames]
        let b = out.dim(0)?;
        let out = out
            .reshape((b, self.frames, 6))?
            .narrow(1, 0, 1)?
            .squeeze(1)?;
        Ok((out.narrow(1, 0, 3)?, out.narrow(1, 3, 3)?))
    }
}

/// Pose encoder (2 stacked frames) + pose decoder.
#[derive(Clone, Debug)]
pub struct PoseNet {
    encoder: ResnetEncoder,
    decoder: PoseDecoder,
}

impl PoseNet {
    /// Parameters live under `pose_encoder.` and `pose.` of `vb`.
    pub fn new(encoder_width: f64, decoder_width: f64, vb: VarBuilder) -> Result<Self> {
        let encoder = ResnetEncoder::new(
            &ResnetEncoderConfig {
                width: encoder_width,
                input_frames: 2,
            },
            vb.pp("pose_encoder"),
        )?;
        let decoder = PoseDecoder::new(encoder.num_ch()[4], decoder_width, 2, vb.pp("pose"))?;
        Ok(PoseNet { encoder, decoder })
    }

    /// `a`, `b`: the two frames in temporal order, [B, 3, H, W] each. Returns (axis-angle, translation) [B, 3].
    pub fn forward_t(&self, a: &Tensor, b: &Tensor, train: bool) -> Result<(Tensor, Tensor)> {
        let x = Tensor::cat(&[a, b], 1)?;
        let feats = self.encoder.features(&x, train)?;
        self.decoder.forward(&feats[4])
    }
}
