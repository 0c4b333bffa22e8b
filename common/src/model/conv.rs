//! Monodepth2's convolution blocks: `Conv3x3` (reflection pad 1 + 3×3 conv with bias) and `ConvBlock`
//! (Conv3x3 + ELU).

use candle_core::{Module, Result, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, VarBuilder};

use crate::init::torch_default_conv;
use crate::ops::reflect_pad2d;

/// A convolution with PyTorch's default initialisation.
pub fn conv2d(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    bias: bool,
    vb: VarBuilder,
) -> Result<Conv2d> {
    let fan_in = c_in * k * k;
    let w = vb.get_with_hints((c_out, c_in, k, k), "weight", torch_default_conv(fan_in))?;
    let b = if bias {
        Some(vb.get_with_hints(c_out, "bias", torch_default_conv(fan_in))?)
    } else {
        None
    };
    Ok(Conv2d::new(
        w,
        b,
        Conv2dConfig {
            padding,
            stride,
            ..Default::default()
        },
    ))
}

/// Reflection padding of 1, then a 3×3 convolution with bias.
#[derive(Clone, Debug)]
pub struct Conv3x3 {
    conv: Conv2d,
}

impl Conv3x3 {
    pub fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Conv3x3 {
            conv: conv2d(c_in, c_out, 3, 1, 0, true, vb.pp("conv"))?,
        })
    }
}

impl Conv3x3 {
    /// The same with a constant initial bias (PyTorch default init for the weight).
    pub fn with_bias(c_in: usize, c_out: usize, bias: f64, vb: VarBuilder) -> Result<Self> {
        let vb = vb.pp("conv");
        let w = vb.get_with_hints((c_out, c_in, 3, 3), "weight", torch_default_conv(c_in * 9))?;
        let b = vb.get_with_hints(c_out, "bias", candle_nn::Init::Const(bias))?;
        Ok(Conv3x3 {
            conv: Conv2d::new(w, Some(b), Conv2dConfig::default()),
        })
    }
}

impl Module for Conv3x3 {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.conv.forward(&reflect_pad2d(x, 1)?)
    }
}

/// Conv3x3 followed by ELU(α = 1).
#[derive(Clone, Debug)]
pub struct ConvBlock {
    conv: Conv3x3,
}

impl ConvBlock {
    pub fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(ConvBlock {
            conv: Conv3x3::new(c_in, c_out, vb.pp("conv"))?,
        })
    }
}

impl Module for ConvBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.conv.forward(x)?.elu(1.0)
    }
}
