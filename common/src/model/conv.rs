//! The convolution layer of the networks ([`Conv`], on [`crate::ops::conv2d`]) and Monodepth2's blocks:
//! `Conv3x3` (reflection pad 1 + 3×3 conv with bias) and `ConvBlock` (Conv3x3 + ELU), the padding and the
//! ELU fused into the convolution.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::init::torch_default_conv;
use crate::ops::ConvSpec;

/// A convolution: weight `[Co, Ci, k, k]`, optional bias `[Co]`, stride, padding and fused activation.
#[derive(Clone, Debug)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    spec: ConvSpec,
}

impl Conv {
    pub fn new(weight: Tensor, bias: Option<Tensor>, spec: ConvSpec) -> Self {
        Conv { weight, bias, spec }
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    pub fn spec(&self) -> ConvSpec {
        self.spec
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        crate::ops::conv2d(x, &self.weight, self.bias.as_ref(), self.spec)
    }
}

impl Conv {
    /// The convolution of `upsample2x_concat(x, skip)`, in one op when it has a bias
    /// ([`crate::ops::upsample2x_concat_conv2d`]).
    pub fn forward_upsampled(&self, x: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
        match &self.bias {
            Some(b) => crate::ops::upsample2x_concat_conv2d(x, skip, &self.weight, b, self.spec),
            None => self.forward(&crate::ops::upsample2x_concat(x, skip)?),
        }
    }
}

/// A zero-padded convolution with PyTorch's default initialisation.
pub fn conv2d(
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
    padding: usize,
    bias: bool,
    vb: VarBuilder,
) -> Result<Conv> {
    let fan_in = c_in * k * k;
    let w = vb.get_with_hints((c_out, c_in, k, k), "weight", torch_default_conv(fan_in))?;
    let b = if bias {
        Some(vb.get_with_hints(c_out, "bias", torch_default_conv(fan_in))?)
    } else {
        None
    };
    Ok(Conv::new(w, b, ConvSpec::zeros(stride, padding)))
}

/// Reflection padding of 1, then a 3×3 convolution with bias (PyTorch default init), under `vb.pp("conv")`.
fn reflect_conv3x3(
    c_in: usize,
    c_out: usize,
    bias_init: Option<f64>,
    elu: bool,
    vb: VarBuilder,
) -> Result<Conv> {
    let vb = vb.pp("conv");
    let init = torch_default_conv(c_in * 9);
    let w = vb.get_with_hints((c_out, c_in, 3, 3), "weight", init)?;
    let b = match bias_init {
        Some(v) => vb.get_with_hints(c_out, "bias", candle_nn::Init::Const(v))?,
        None => vb.get_with_hints(c_out, "bias", init)?,
    };
    let spec = if elu {
        ConvSpec::reflect(1).with_elu()
    } else {
        ConvSpec::reflect(1)
    };
    Ok(Conv::new(w, Some(b), spec))
}

/// Reflection padding of 1, then a 3×3 convolution with bias.
#[derive(Clone, Debug)]
pub struct Conv3x3 {
    conv: Conv,
}

impl Conv3x3 {
    pub fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Conv3x3 {
            conv: reflect_conv3x3(c_in, c_out, None, false, vb)?,
        })
    }

    /// The same with a constant initial bias (PyTorch default init for the weight).
    pub fn with_bias(c_in: usize, c_out: usize, bias: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Conv3x3 {
            conv: reflect_conv3x3(c_in, c_out, Some(bias), false, vb)?,
        })
    }
}

impl Module for Conv3x3 {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.conv.forward(x)
    }
}

/// Conv3x3 followed by ELU(α = 1), fused into one op. Parameters under `conv.conv.` as in Monodepth2.
#[derive(Clone, Debug)]
pub struct ConvBlock {
    conv: Conv,
}

impl ConvBlock {
    pub fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(ConvBlock {
            conv: reflect_conv3x3(c_in, c_out, None, true, vb.pp("conv"))?,
        })
    }
}

impl Module for ConvBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.conv.forward(x)
    }
}

impl ConvBlock {
    /// The block on `upsample2x_concat(x, skip)` (the decoder's `upconv_i_1`), in one op.
    pub fn forward_upsampled(&self, x: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
        self.conv.forward_upsampled(x, skip)
    }
}
