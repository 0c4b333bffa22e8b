//! Monodepth2's depth decoder layout (16/32/64/128/256 channels, nearest ×2 upsampling, skips), used twice
//! per branch: once for disparity (sigmoid output) and once for log σ (no activation).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::conv::{Conv3x3, ConvBlock};
use super::scaled_channels;

/// Initial bias of the disparity heads: sigmoid(−4.6) ≈ 0.01, i.e. about 9 m through disp_to_depth(0.1, 100),
/// instead of the 0.2 m that a zero-centred head gives. Both branches work in metres (LiDAR, the rig's real
/// baseline): starting at 0.2 m puts every stereo warp out of view (auto-masking then picks the identity
/// everywhere and no gradient flows) and leaves the sup branch with a 10–50 m error to climb through the
/// D² factor of the depth's derivative.
pub const DISP_BIAS_INIT: f64 = -4.6;

/// What the output head does to its raw values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecoderOutput {
    /// sigmoid: a disparity in (0, 1), converted to depth by `disp_to_depth`.
    Sigmoid,
    /// raw values: log σ.
    Identity,
}

#[derive(Clone, Debug)]
pub struct DepthDecoder {
    upconv0: Vec<ConvBlock>,
    upconv1: Vec<ConvBlock>,
    heads: Vec<Option<Conv3x3>>,
    output: DecoderOutput,
    num_scales: usize,
}

impl DepthDecoder {
    /// `enc`: the encoder's five channel counts; `width`: decoder channel multiplier; `num_scales` ≤ 4.
    pub fn new(
        enc: [usize; 5],
        width: f64,
        num_scales: usize,
        output: DecoderOutput,
        vb: VarBuilder,
    ) -> Result<Self> {
        let dec: Vec<usize> = [16, 32, 64, 128, 256]
            .iter()
            .map(|&c| scaled_channels(c, width))
            .collect();
        let mut upconv0 = Vec::new();
        let mut upconv1 = Vec::new();
        let mut heads = Vec::new();
        for i in (0..5).rev() {
            let c_in = if i == 4 { enc[4] } else { dec[i + 1] };
            upconv0.push(ConvBlock::new(
                c_in,
                dec[i],
                vb.pp(format!("upconv_{i}_0")),
            )?);
            let skip = if i > 0 { enc[i - 1] } else { 0 };
            upconv1.push(ConvBlock::new(
                dec[i] + skip,
                dec[i],
                vb.pp(format!("upconv_{i}_1")),
            )?);
            heads.push(if i < num_scales {
                let name = format!("outconv_{i}");
                Some(match output {
                    DecoderOutput::Sigmoid => {
                        Conv3x3::with_bias(dec[i], 1, DISP_BIAS_INIT, vb.pp(name))?
                    }
                    DecoderOutput::Identity => Conv3x3::new(dec[i], 1, vb.pp(name))?,
                })
            } else {
                None
            });
        }
        Ok(DepthDecoder {
            upconv0,
            upconv1,
            heads,
            output,
            num_scales,
        })
    }

    /// Outputs per scale, finest first: element s is [B, 1, H/2^s, W/2^s].
    pub fn forward(&self, feats: &[Tensor]) -> Result<Vec<Tensor>> {
        let mut x = feats[4].clone();
        let mut outs = vec![None; self.num_scales];
        for (k, i) in (0..5).rev().enumerate() {
            x = self.upconv0[k].forward(&x)?;
            let skip = if i > 0 { Some(&feats[i - 1]) } else { None };
            x = self.upconv1[k].forward_upsampled(&x, skip)?;
            if let Some(head) = &self.heads[k] {
                let y = head.forward(&x)?;
                outs[i] = Some(match self.output {
                    DecoderOutput::Sigmoid => candle_nn::ops::sigmoid(&y)?,
                    DecoderOutput::Identity => y,
                });
            }
        }
        Ok(outs
            .into_iter()
            .map(|o| o.expect("every scale below num_scales has a head"))
            .collect())
    }
}
