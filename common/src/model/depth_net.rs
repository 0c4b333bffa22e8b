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
        DepthNetConfig {
            encoder_width: 1.0,
            decoder_width: 1.0,
            num_scales: 4,
        }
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
        let encoder = ResnetEncoder::new(
            &ResnetEncoderConfig {
                width: cfg.encoder_width,
                input_frames: 1,
            },
            vb.pp("encoder"),
        )?;
        let enc = encoder.num_ch();
        let depth = DepthDecoder::new(
            enc,
            cfg.decoder_width,
            cfg.num_scales,
            DecoderOutput::Sigmoid,
            vb.pp("depth"),
        )?;
        let sigma = DepthDecoder::new(
            enc,
            cfg.decoder_width,
            cfg.num_scales,
            DecoderOutput::Identity,
            vb.pp("sigma"),
        )?;
        Ok(DepthNet {
            encoder,
            depth,
            sigma,
        })
    }

    /// `x`: RGB in [0, 1], [B, 3, H, W] with H, W multiples of 32.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<DepthOutput> {
        let feats = self.encoder.features(x, train)?;
        Ok(DepthOutput {
            disp: self.depth.forward(&feats)?,
            log_sigma: self.sigma.forward(&feats)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::init::SeededVarMap;
    use candle_core::{DType, Device};

    #[test]
    fn shapes_and_torchvision_names() {
        let vars = SeededVarMap::new(1);
        let vb = vars.var_builder(DType::F32, &Device::Cpu);
        let net = DepthNet::new(
            &DepthNetConfig {
                encoder_width: 0.25,
                decoder_width: 0.5,
                num_scales: 4,
            },
            vb,
        )
        .unwrap();
        let x = Tensor::rand(0f32, 1f32, (2, 3, 64, 96), &Device::Cpu).unwrap();
        let out = net.forward_t(&x, true).unwrap();
        for s in 0..4 {
            assert_eq!(out.disp[s].dims(), &[2, 1, 64 >> s, 96 >> s]);
            assert_eq!(out.log_sigma[s].dims(), &[2, 1, 64 >> s, 96 >> s]);
        }
        let d: Vec<f32> = out.disp[0].flatten_all().unwrap().to_vec1().unwrap();
        assert!(d.iter().all(|v| *v > 0.0 && *v < 1.0), "sigmoid disparity");
        let names: Vec<String> = vars
            .varmap()
            .data()
            .lock()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        for n in [
            "encoder.conv1.weight",
            "encoder.bn1.running_var",
            "encoder.layer1.0.conv1.weight",
            "encoder.layer2.0.downsample.0.weight",
            "encoder.layer4.1.bn2.bias",
            "depth.outconv_0.conv.weight",
            "sigma.upconv_4_0.conv.conv.bias",
        ] {
            assert!(names.iter().any(|k| k == n), "missing {n}");
        }
        // Full-width encoder: torchvision's 11.2M parameters minus the classifier; here just the layout.
        let enc = ResnetEncoder::new(
            &ResnetEncoderConfig::default(),
            SeededVarMap::new(0).var_builder(DType::F32, &Device::Cpu),
        )
        .unwrap();
        assert_eq!(enc.num_ch(), [64, 64, 128, 256, 512]);
    }
}
