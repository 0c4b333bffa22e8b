//! 2-D batch normalisation over `[B, C, H, W]` (statistics per channel over batch and pixels,
//! as PyTorch `BatchNorm2d`), optionally fused with the ReLU that follows it in ResNet.

use super::batch_norm_cpu::{self, NormDims};
use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};

const OP: &str = "batch_norm2d";

/// The statistics a train-mode normalisation used (detached, `[C]`): mean and biased variance.
///
/// On the CPU in f32/f64 the statistics are one kernel and the normalisation a custom op with a
/// hand-written backward (`batch_norm_cpu`); elsewhere, and as the test oracle, the composite
/// from candle ops (the formula of candle-nn's `BatchNorm`).
#[derive(Clone, Debug)]
pub struct BatchStats {
    pub mean: Tensor,
    pub var: Tensor,
    /// Elements per channel (B·H·W), for the unbiased running variance.
    pub count: usize,
}

/// Train mode: normalises `x` with its own batch statistics, `y = γ·(x − μ)/√(σ² + ε) + β`,
/// then ReLU when `relu`. Differentiable w.r.t. `x`, `gamma` and `beta` (`[C]` each), including
/// through μ and σ². Returns the statistics for the running averages.
pub fn batch_norm_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<(Tensor, BatchStats)> {
    let d = check(x, gamma, beta)?;
    if !fits_kernel(x, gamma, beta) {
        return batch_norm_train_composite(x, gamma, beta, eps, relu);
    }
    let x = x.contiguous()?;
    let (mean, var) = {
        let (s, l) = x.storage_and_layout();
        match x.dtype() {
            DType::F32 => batch_norm_cpu::channel_stats(cpu_slice::<f32>(OP, &s, l)?, d),
            DType::F64 => batch_norm_cpu::channel_stats(cpu_slice::<f64>(OP, &s, l)?, d),
            dtype => return Err(unsupported(OP, dtype)),
        }
    };
    let stats = BatchStats {
        mean: Tensor::new(mean.as_slice(), x.device())?.to_dtype(x.dtype())?,
        var: Tensor::new(var.as_slice(), x.device())?.to_dtype(x.dtype())?,
        count: d.b * d.hw,
    };
    let op = BatchNormOp {
        inv_std: var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect(),
        mean,
        relu,
        batch_stats: true,
    };
    let y = x.apply_op3(&gamma.contiguous()?, &beta.contiguous()?, op)?;
    Ok((y, stats))
}

/// Eval mode: normalises with the given (running) `mean` and `var`, treated as constants.
pub fn batch_norm_eval(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    mean: &Tensor,
    var: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<Tensor> {
    check(x, gamma, beta)?;
    if !fits_kernel(x, gamma, beta) {
        return batch_norm_eval_composite(x, gamma, beta, mean, var, eps, relu);
    }
    let mean: Vec<f64> = mean.to_dtype(DType::F64)?.to_vec1()?;
    let var: Vec<f64> = var.to_dtype(DType::F64)?.to_vec1()?;
    let op = BatchNormOp {
        inv_std: var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect(),
        mean,
        relu,
        batch_stats: false,
    };
    x.contiguous()?
        .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, op)
}

/// [`batch_norm_train`] from candle ops.
pub fn batch_norm_train_composite(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<(Tensor, BatchStats)> {
    let d = check(x, gamma, beta)?;
    let mean = x.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc
        .sqr()?
        .mean_keepdim(0)?
        .mean_keepdim(2)?
        .mean_keepdim(3)?;
    let y = xc.broadcast_div(&(&var + eps)?.sqrt()?)?;
    let y = scale_shift(&y, gamma, beta, relu)?;
    let stats = BatchStats {
        mean: mean.flatten_all()?.detach(),
        var: var.flatten_all()?.detach(),
        count: d.b * d.hw,
    };
    Ok((y, stats))
}

/// [`batch_norm_eval`] from candle ops.
pub fn batch_norm_eval_composite(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    mean: &Tensor,
    var: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<Tensor> {
    let c = gamma.elem_count();
    let mean = mean.detach().reshape((1, c, 1, 1))?;
    let std = (var.detach().reshape((1, c, 1, 1))? + eps)?.sqrt()?;
    let y = x.broadcast_sub(&mean)?.broadcast_div(&std)?;
    scale_shift(&y, gamma, beta, relu)
}

fn scale_shift(y: &Tensor, gamma: &Tensor, beta: &Tensor, relu: bool) -> Result<Tensor> {
    let c = gamma.elem_count();
    let y = y
        .broadcast_mul(&gamma.reshape((1, c, 1, 1))?)?
        .broadcast_add(&beta.reshape((1, c, 1, 1))?)?;
    if relu {
        y.relu()
    } else {
        Ok(y)
    }
}

fn fits_kernel(x: &Tensor, gamma: &Tensor, beta: &Tensor) -> bool {
    has_cpu_kernel(x)
        && gamma.dtype() == x.dtype()
        && beta.dtype() == x.dtype()
        && gamma.device().is_cpu()
        && beta.device().is_cpu()
}

fn check(x: &Tensor, gamma: &Tensor, beta: &Tensor) -> Result<NormDims> {
    norm_dims(x.dims(), gamma, beta)
}

/// [`check`] for an input of shape `x_dims` (one that is not a tensor of its own).
pub(super) fn norm_dims(x_dims: &[usize], gamma: &Tensor, beta: &Tensor) -> Result<NormDims> {
    let (b, c, h, w) = match x_dims {
        &[b, c, h, w] => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: OP,
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W]".into(),
        })?,
    };
    for (what, t) in [("weight (gamma)", gamma), ("bias (beta)", beta)] {
        if t.dims() != [c] {
            Err(OpsError::Shape {
                op: OP,
                what,
                got: t.dims().to_vec(),
                expected: format!("[{c}] (one per channel of the input)"),
            })?
        }
    }
    if b * h * w == 0 {
        Err(OpsError::Size {
            op: OP,
            detail: format!("no elements per channel to normalise in {x_dims:?}"),
        })?
    }
    Ok(NormDims { b, c, hw: h * w })
}

fn dims_of(l: &Layout) -> NormDims {
    let (b, c, h, w) = l.shape().dims4().expect("checked by the public functions");
    NormDims { b, c, hw: h * w }
}

/// The normalisation as a custom op on (x, γ, β), with the statistics it uses.
struct BatchNormOp {
    mean: Vec<f64>,
    inv_std: Vec<f64>,
    relu: bool,
    batch_stats: bool,
}

impl BatchNormOp {
    fn backward_t<T: Real>(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = dims_of(x.layout());
        let grad = grad.contiguous()?;
        let (xs, xl) = x.storage_and_layout();
        let (ys, yl) = res.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (ws, wl) = gamma.storage_and_layout();
        let (dx, dgamma, dbeta) = batch_norm_cpu::backward(
            cpu_slice::<T>(OP, &xs, xl)?,
            cpu_slice::<T>(OP, &ys, yl)?,
            cpu_slice::<T>(OP, &gs, gl)?,
            d,
            &self.mean,
            &self.inv_std,
            cpu_slice::<T>(OP, &ws, wl)?,
            self.relu,
            self.batch_stats,
        );
        let dx = x
            .track_op()
            .then(|| Tensor::from_vec(dx, x.shape(), x.device()))
            .transpose()?;
        let dgamma = gamma
            .track_op()
            .then(|| Tensor::from_vec(dgamma, gamma.shape(), gamma.device()))
            .transpose()?;
        let dbeta = beta
            .track_op()
            .then(|| Tensor::from_vec(dbeta, beta.shape(), beta.device()))
            .transpose()?;
        Ok((dx, dgamma, dbeta))
    }
}

impl CustomOp3 for BatchNormOp {
    fn name(&self) -> &'static str {
        "batch-norm2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(l1);
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(g), CpuStorage::F32(b)) => {
                CpuStorage::F32(batch_norm_cpu::forward(
                    contiguous(OP, x, l1)?,
                    d,
                    &self.mean,
                    &self.inv_std,
                    contiguous(OP, g, l2)?,
                    contiguous(OP, b, l3)?,
                    self.relu,
                ))
            }
            (CpuStorage::F64(x), CpuStorage::F64(g), CpuStorage::F64(b)) => {
                CpuStorage::F64(batch_norm_cpu::forward(
                    contiguous(OP, x, l1)?,
                    d,
                    &self.mean,
                    &self.inv_std,
                    contiguous(OP, g, l2)?,
                    contiguous(OP, b, l3)?,
                    self.relu,
                ))
            }
            _ => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(s1),
                ))
            }
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        if !(x.track_op() || gamma.track_op() || beta.track_op()) {
            return Ok((None, None, None));
        }
        match x.dtype() {
            DType::F32 => self.backward_t::<f32>(x, gamma, beta, res, grad),
            DType::F64 => self.backward_t::<f64>(x, gamma, beta, res, grad),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}
