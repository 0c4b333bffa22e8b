//! ResNet18 encoder in torchvision's layout and parameter names, returning Monodepth2's five feature maps.

use candle_core::{ModuleT, Result, Tensor};
use candle_nn::VarBuilder;

use super::batch_norm::BatchNorm2d;
use super::conv::Conv;
use super::scaled_channels;
use crate::init::kaiming_fan_out;
use crate::ops::{add_relu, max_pool3x3_s2, ConvSpec};

/// Shape of the encoder.
#[derive(Clone, Debug, PartialEq)]
pub struct ResnetEncoderConfig {
    /// Channel multiplier (1.0 = torchvision's 64/128/256/512).
    pub width: f64,
    /// Stacked input frames (1 for depth, 2 for the pose encoder): conv1 takes 3·n channels.
    pub input_frames: usize,
}

impl Default for ResnetEncoderConfig {
    fn default() -> Self {
        ResnetEncoderConfig {
            width: 1.0,
            input_frames: 1,
        }
    }
}

fn conv_no_bias(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<Conv> {
    let w = vb.get_with_hints((c_out, c_in, k, k), "weight", kaiming_fan_out())?;
    Ok(Conv::new(w, None, ConvSpec::zeros(stride, padding)))
}

fn bn(c: usize, vb: VarBuilder) -> Result<BatchNorm2d> {
    BatchNorm2d::new(c, vb)
}

/// torchvision's BasicBlock: two 3×3 convs with BatchNorm2d, and a 1×1 downsample on the skip when needed.
#[derive(Clone, Debug)]
pub struct BasicBlock {
    conv1: Conv,
    bn1: BatchNorm2d,
    conv2: Conv,
    bn2: BatchNorm2d,
    downsample: Option<(Conv, BatchNorm2d)>,
}

impl BasicBlock {
    pub fn new(c_in: usize, c_out: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let downsample = if stride != 1 || c_in != c_out {
            Some((
                conv_no_bias(c_in, c_out, 1, stride, 0, vb.pp("downsample.0"))?,
                bn(c_out, vb.pp("downsample.1"))?,
            ))
        } else {
            None
        };
        Ok(BasicBlock {
            conv1: conv_no_bias(c_in, c_out, 3, stride, 1, vb.pp("conv1"))?,
            bn1: bn(c_out, vb.pp("bn1"))?,
            conv2: conv_no_bias(c_out, c_out, 3, 1, 1, vb.pp("conv2"))?,
            bn2: bn(c_out, vb.pp("bn2"))?,
            downsample,
        })
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let y = self.bn1.forward_conv_t(&self.conv1, x, train, true)?;
        let y = self.bn2.forward_conv_t(&self.conv2, &y, train, false)?;
        let skip = match &self.downsample {
            Some((c, b)) => b.forward_conv_t(c, x, train, false)?,
            None => x.clone(),
        };
        add_relu(&y, &skip)
    }
}

/// ResNet18 without its classifier. `forward_t` returns [f0 (H/2), f1 (H/4), f2 (H/8), f3 (H/16), f4 (H/32)].
#[derive(Clone, Debug)]
pub struct ResnetEncoder {
    conv1: Conv,
    bn1: BatchNorm2d,
    layers: Vec<Vec<BasicBlock>>,
    num_ch: [usize; 5],
}

impl ResnetEncoder {
    pub fn new(cfg: &ResnetEncoderConfig, vb: VarBuilder) -> Result<Self> {
        let c = |n| scaled_channels(n, cfg.width);
        let num_ch = [c(64), c(64), c(128), c(256), c(512)];
        let conv1 = conv_no_bias(3 * cfg.input_frames, num_ch[0], 7, 2, 3, vb.pp("conv1"))?;
        let bn1 = bn(num_ch[0], vb.pp("bn1"))?;
        let mut layers = Vec::with_capacity(4);
        let mut c_in = num_ch[0];
        for (i, &c_out) in num_ch[1..].iter().enumerate() {
            let stride = if i == 0 { 1 } else { 2 };
            let lvb = vb.pp(format!("layer{}", i + 1));
            layers.push(vec![
                BasicBlock::new(c_in, c_out, stride, lvb.pp("0"))?,
                BasicBlock::new(c_out, c_out, 1, lvb.pp("1"))?,
            ]);
            c_in = c_out;
        }
        Ok(ResnetEncoder {
            conv1,
            bn1,
            layers,
            num_ch,
        })
    }

    /// Channels of the five feature maps.
    pub fn num_ch(&self) -> [usize; 5] {
        self.num_ch
    }
}

impl ResnetEncoder {
    /// `x`: RGB in [0, 1], [B, 3·n, H, W]; normalised here as (x − 0.45)/0.225 like Monodepth2.
    pub fn features(&self, x: &Tensor, train: bool) -> Result<Vec<Tensor>> {
        let x = ((x - 0.45)? / 0.225)?;
        let f0 = self.bn1.forward_conv_t(&self.conv1, &x, train, true)?;
        let mut feats = vec![f0];
        let mut y = max_pool3x3_s2(&feats[0])?;
        for layer in &self.layers {
            for block in layer {
                y = block.forward_t(&y, train)?;
            }
            feats.push(y.clone());
        }
        Ok(feats)
    }
}
