//! `BatchNorm2d` as in PyTorch (ε 1e-5, momentum 0.1, affine, running statistics updated in train mode with
//! the unbiased batch variance), on the fused op [`crate::ops::batch_norm_train`], optionally with the ReLU
//! that follows it. Parameter names are torchvision's: `weight`, `bias`, `running_mean`, `running_var`.

use candle_core::{Module, Result, Tensor, Var};
use candle_nn::{Init, VarBuilder};

use super::conv::Conv;
use crate::ops::{batch_norm_eval, batch_norm_train, conv2d_batch_norm_train, BatchStats};

#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f64,
    momentum: f64,
}

impl BatchNorm2d {
    pub fn new(c: usize, vb: VarBuilder) -> Result<Self> {
        let running_mean = vb.get_with_hints(c, "running_mean", Init::Const(0.0))?;
        let running_var = vb.get_with_hints(c, "running_var", Init::Const(1.0))?;
        Ok(BatchNorm2d {
            weight: vb.get_with_hints(c, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(c, "bias", Init::Const(0.0))?,
            running_mean: Var::from_tensor(&running_mean)?,
            running_var: Var::from_tensor(&running_var)?,
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// Normalise `x` `[B, C, H, W]` (batch statistics in train mode, updating the running ones; running
    /// statistics in eval mode), then ReLU when `relu`.
    pub fn forward_t(&self, x: &Tensor, train: bool, relu: bool) -> Result<Tensor> {
        if !train {
            return batch_norm_eval(
                x,
                &self.weight,
                &self.bias,
                self.running_mean.as_tensor(),
                self.running_var.as_tensor(),
                self.eps,
                relu,
            );
        }
        let (y, stats) = batch_norm_train(x, &self.weight, &self.bias, self.eps, relu)?;
        self.update_running(stats)?;
        Ok(y)
    }

    /// This normalisation of `conv`'s output on `x` (a convolution without bias): in train mode one op
    /// ([`conv2d_batch_norm_train`], the convolution's output no node of the graph of its own).
    pub fn forward_conv_t(
        &self,
        conv: &Conv,
        x: &Tensor,
        train: bool,
        relu: bool,
    ) -> Result<Tensor> {
        if !train || conv.bias().is_some() {
            return self.forward_t(&conv.forward(x)?, train, relu);
        }
        let (y, stats) = conv2d_batch_norm_train(
            x,
            conv.weight(),
            conv.spec(),
            &self.weight,
            &self.bias,
            self.eps,
            relu,
        )?;
        self.update_running(stats)?;
        Ok(y)
    }

    /// The running averages after a train-mode batch with `stats` (momentum, unbiased variance).
    fn update_running(&self, stats: BatchStats) -> Result<()> {
        let m = self.momentum;
        let n = stats.count as f64;
        let unbiased = n / (n - 1.0).max(1.0);
        let mean = ((self.running_mean.as_tensor() * (1.0 - m))? + (stats.mean * m)?)?;
        let var = ((self.running_var.as_tensor() * (1.0 - m))? + (stats.var * (m * unbiased))?)?;
        self.running_mean.set(&mean.detach())?;
        self.running_var.set(&var.detach())
    }
}
