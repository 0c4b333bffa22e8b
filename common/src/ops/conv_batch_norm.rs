//! The encoder's convolution followed by train-mode `BatchNorm2d` (and the ReLU after it) as one op:
//! [`conv2d`] and [`batch_norm_train`] with their CPU kernels, but the convolution's output is no node
//! of candle's graph. candle's `backward` gives every node a zero tensor and adds its gradient into
//! it (one memset and one single-threaded add of that size); here the normalisation's input gradient
//! goes straight into the convolution's weight and input gradients.
//!
//! candle's custom ops take at most three tensors, so γ and β travel as one `[2C]` tensor.

use super::batch_norm::norm_dims;
use super::batch_norm_cpu::{self, NormDims};
use super::conv2d::{conv_geometry, grads_from_slices};
use super::conv2d_cpu::{self, ConvGeometry};
use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, KeptData, Real};
use super::{batch_norm_train, conv2d, BatchStats, ConvSpec, OpsError};
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};

const OP: &str = "conv2d_batch_norm";

/// `batch_norm_train(conv2d(x, w, None, spec), gamma, beta, eps, relu)`: the convolution without
/// bias, then the normalisation with this batch's statistics (returned for the running averages).
/// Differentiable w.r.t. `x`, `w`, `gamma` and `beta`.
///
/// On the CPU (f32/f64, a convolution without its own ELU) one custom op; elsewhere, and as the
/// test oracle, the two ops.
pub fn conv2d_batch_norm_train(
    x: &Tensor,
    w: &Tensor,
    spec: ConvSpec,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f64,
    relu: bool,
) -> Result<(Tensor, BatchStats)> {
    let g = conv_geometry(x.dims(), w, None, spec)?;
    let d = norm_dims(&[g.b, g.co, g.ho(), g.wo()], gamma, beta)?;
    let kernel = has_cpu_kernel(x)
        && !spec.elu
        && [w, gamma, beta]
            .iter()
            .all(|t| t.dtype() == x.dtype() && t.device().is_cpu());
    if !kernel {
        return batch_norm_train(&conv2d(x, w, None, spec)?, gamma, beta, eps, relu);
    }
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    let conv = {
        let (xs, xl) = x.storage_and_layout();
        let (ws, wl) = w.storage_and_layout();
        match x.dtype() {
            DType::F32 => KeptData::F32(conv2d_cpu::forward(
                cpu_slice::<f32>(OP, &xs, xl)?,
                cpu_slice::<f32>(OP, &ws, wl)?,
                None,
                &g,
                false,
            )),
            DType::F64 => KeptData::F64(conv2d_cpu::forward(
                cpu_slice::<f64>(OP, &xs, xl)?,
                cpu_slice::<f64>(OP, &ws, wl)?,
                None,
                &g,
                false,
            )),
            dtype => return Err(unsupported(OP, dtype)),
        }
    };
    let (mean, var) = match &conv {
        KeptData::F32(v) => batch_norm_cpu::channel_stats(v, d),
        KeptData::F64(v) => batch_norm_cpu::channel_stats(v, d),
    };
    let stats = BatchStats {
        mean: Tensor::new(mean.as_slice(), x.device())?.to_dtype(x.dtype())?,
        var: Tensor::new(var.as_slice(), x.device())?.to_dtype(x.dtype())?,
        count: d.b * d.hw,
    };
    let op = ConvBatchNorm {
        g,
        d,
        inv_std: var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect(),
        mean,
        relu,
        conv,
    };
    let affine = Tensor::cat(&[gamma, beta], 0)?;
    let y = x.apply_op3(&w, &affine, op)?;
    Ok((y, stats))
}

struct ConvBatchNorm {
    g: ConvGeometry,
    d: NormDims,
    mean: Vec<f64>,
    inv_std: Vec<f64>,
    relu: bool,
    /// The convolution's output, kept for the normalisation's forward and backward: it lives as
    /// long as the op's node, as it did as a node of its own.
    conv: KeptData,
}

impl ConvBatchNorm {
    fn normalise<T: Real>(&self, conv: &[T], affine: (&[T], &Layout)) -> Result<Vec<T>> {
        let (gamma, beta) = contiguous(OP, affine.0, affine.1)?.split_at(self.d.c);
        Ok(batch_norm_cpu::forward(
            conv,
            self.d,
            &self.mean,
            &self.inv_std,
            gamma,
            beta,
            self.relu,
        ))
    }

    fn grads_t<T: Real>(
        &self,
        conv: &[T],
        (x, w, affine): (&Tensor, &Tensor, &Tensor),
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (d_conv, d_gamma, d_beta) = {
            let (ys, yl) = res.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let (ps, pl) = affine.storage_and_layout();
            batch_norm_cpu::backward(
                conv,
                cpu_slice::<T>(OP, &ys, yl)?,
                cpu_slice::<T>(OP, &gs, gl)?,
                self.d,
                &self.mean,
                &self.inv_std,
                &cpu_slice::<T>(OP, &ps, pl)?[..self.d.c],
                self.relu,
                true,
            )
        };
        let (dx, dw, _) = {
            let (xs, xl) = x.storage_and_layout();
            let (ws, wl) = w.storage_and_layout();
            grads_from_slices(
                cpu_slice::<T>(OP, &xs, xl)?,
                cpu_slice::<T>(OP, &ws, wl)?,
                &d_conv,
                &[],
                &self.g,
                false,
                (x.track_op(), w.track_op(), false),
            )
        };
        let dx = dx
            .map(|v| Tensor::from_vec(v, x.shape(), x.device()))
            .transpose()?;
        let dw = dw
            .map(|v| Tensor::from_vec(v, w.shape(), w.device()))
            .transpose()?;
        let da = if affine.track_op() {
            let mut v = d_gamma;
            v.extend_from_slice(&d_beta);
            Some(Tensor::from_vec(v, affine.shape(), affine.device())?)
        } else {
            None
        };
        Ok((dx, dw, da))
    }
}

impl CustomOp3 for ConvBatchNorm {
    fn name(&self) -> &'static str {
        "conv2d-batch-norm2d"
    }

    /// The convolution ran before the op was made (its statistics are the op's); this normalises it.
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        _: &Layout,
        _: &CpuStorage,
        _: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let shape = Shape::from((self.g.b, self.g.co, self.g.ho(), self.g.wo()));
        let out = match (&self.conv, s3) {
            (KeptData::F32(c), CpuStorage::F32(a)) => CpuStorage::F32(self.normalise(c, (a, l3))?),
            (KeptData::F64(c), CpuStorage::F64(a)) => CpuStorage::F64(self.normalise(c, (a, l3))?),
            _ => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(s1),
                ))
            }
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        affine: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        if !(x.track_op() || w.track_op() || affine.track_op()) {
            return Ok((None, None, None));
        }
        match (&self.conv, x.dtype()) {
            (KeptData::F32(c), DType::F32) => self.grads_t(c, (x, w, affine), res, grad),
            (KeptData::F64(c), DType::F64) => self.grads_t(c, (x, w, affine), res, grad),
            (_, dtype) => Err(OpsError::DType {
                op: OP,
                dtype,
                supported: "the dtype of the forward",
            })?,
        }
    }
}
