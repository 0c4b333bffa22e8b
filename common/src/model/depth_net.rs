//! `DepthNet`: one shared ResNet18 encoder, a disparity decoder and a separate log σ decoder.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use super::depth_decoder::{DecoderOutput, DepthDecoder};
use super::resnet::{ResnetEncoder, ResnetEncoderConfig};

#[derive(Clone, Debug, PartialEq)]
pub struct DepthNetConfig {
    pub encoder_width: f64,
    pub decoder_width: f64,
    pub num_scales: usize,
}

impl Default for DepthNetConfig {
    fn default() -> Self {
        DepthNetConfig { encoder_width: 1.0, decoder_width: 1.0, num_scales: 4 }
    }
}

/// Per scale s (finest first): sigmoid disparity and log σ, each [B, 1, H/2^s, W/2^s].
#[derive(Clone, Debug)]
pub struct DepthOutput {
    pub disp: Vec<Tensor>,
    pub log_sigma: Vec<Tensor>,
}

#[derive(Clone, Debug)]
pub struct DepthNet {
    pub encoder: ResnetEncoder,
    depth: DepthDecoder,
    sigma: DepthDecoder,
}

impl DepthNet {
    /// Parameters live under `encoder.`, `depth.` and `sigma.` of `vb`.
    pub fn new(cfg: &DepthNetConfig, vb: VarBuilder) -> Result<Self> {
        let encoder =
            ResnetEncoder::new(&ResnetEncoderConfig { width: cfg.encoder_width, input_frames: 1 }, vb.pp("encoder"))?;
        let enc = encoder.num_ch();
        let depth = DepthDecoder::new(enc, cfg.decoder_width, cfg.num_scales, DecoderOutput::Sigmoid, vb.pp("depth"))?;
        let sigma = DepthDecoder::new(enc, cfg.decoder_width, cfg.num_scales, DecoderOutput::Identity, vb.pp("sigma"))?;
        Ok(DepthNet { encoder, depth, sigma })
    }

    /// `x`: RGB in [0, 1], [B, 3, H, W] with H, W multiples of 32.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<DepthOutput> {
        let feats = self.encoder.features(x, train)?;
        Ok(DepthOutput { disp: self.depth.forward(&feats)?, log_sigma: self.sigma.forward(&feats)? })
    }
}
