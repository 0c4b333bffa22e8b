//! The photometric reprojection error of Monodepth2, `α·(1 − SSIM)/2 + (1 − α)·|I − I'|`, averaged over
//! the channels, fused into one custom op on the CPU (`photometric_cpu`): one pass for the five local
//! means instead of ~25 candle ops per warped view, and a hand-written backward. The composite it
//! replaces, and falls back to elsewhere, is `losses::photometric_error_composite`.

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::photometric_cpu::{self, PhotoDims};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};

const OP: &str = "photometric_error";

/// Whether [`photometric_error_fused`] can take these tensors (CPU, f32/f64, same dtype).
pub fn photometric_fused_available(pred: &Tensor, target: &Tensor) -> bool {
    has_cpu_kernel(pred) && target.device().is_cpu() && pred.dtype() == target.dtype()
}

/// `pred`, `target` `[B, C, H, W]` (H, W ≥ 2) to `[B, 1, H, W]`; differentiable w.r.t. both. CPU only
/// (see [`photometric_fused_available`]).
pub fn photometric_error_fused(pred: &Tensor, target: &Tensor, alpha: f64) -> Result<Tensor> {
    let (b, c, h, w) = match pred.dims() {
        &[b, c, h, w] if h >= 2 && w >= 2 && c > 0 => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: OP,
            what: "prediction",
            got: got.to_vec(),
            expected: "[B, C, H, W] with C >= 1, H >= 2, W >= 2".into(),
        })?,
    };
    if target.dims() != [b, c, h, w] {
        Err(OpsError::Shape {
            op: OP,
            what: "target",
            got: target.dims().to_vec(),
            expected: format!("{:?} (the prediction's shape)", pred.dims()),
        })?
    }
    if !photometric_fused_available(pred, target) {
        Err(OpsError::Mismatch {
            op: OP,
            detail:
                "the fused kernel needs CPU f32/f64 tensors of one dtype; use photometric_error"
                    .into(),
        })?
    }
    pred.contiguous()?
        .apply_op2(&target.contiguous()?, Photometric { alpha })
}

struct Photometric {
    alpha: f64,
}

fn dims_of(l: &Layout) -> PhotoDims {
    let (b, c, h, w) = l
        .shape()
        .dims4()
        .expect("checked by photometric_error_fused");
    PhotoDims { b, c, h, w }
}

impl CustomOp2 for Photometric {
    fn name(&self) -> &'static str {
        "photometric-error"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(l1);
        let out = match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(y)) => CpuStorage::F32(photometric_cpu::forward(
                contiguous(OP, x, l1)?,
                contiguous(OP, y, l2)?,
                d,
                self.alpha,
            )),
            (CpuStorage::F64(x), CpuStorage::F64(y)) => CpuStorage::F64(photometric_cpu::forward(
                contiguous(OP, x, l1)?,
                contiguous(OP, y, l2)?,
                d,
                self.alpha,
            )),
            _ => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(s1),
                ))
            }
        };
        Ok((out, Shape::from((d.b, 1, d.h, d.w))))
    }

    fn bwd(
        &self,
        pred: &Tensor,
        target: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        fn run<T: Real>(
            alpha: f64,
            pred: &Tensor,
            target: &Tensor,
            grad: &Tensor,
        ) -> Result<(Option<Tensor>, Option<Tensor>)> {
            let d = dims_of(pred.layout());
            let (xs, xl) = pred.storage_and_layout();
            let (ys, yl) = target.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let (dx, dy) = photometric_cpu::backward(
                cpu_slice::<T>(OP, &xs, xl)?,
                cpu_slice::<T>(OP, &ys, yl)?,
                cpu_slice::<T>(OP, &gs, gl)?,
                d,
                alpha,
                target.track_op(),
            );
            let dx = pred
                .track_op()
                .then(|| Tensor::from_vec(dx, pred.shape(), pred.device()))
                .transpose()?;
            let dy = dy
                .map(|v| Tensor::from_vec(v, target.shape(), target.device()))
                .transpose()?;
            Ok((dx, dy))
        }
        if !(pred.track_op() || target.track_op()) {
            return Ok((None, None));
        }
        let grad = grad.contiguous()?;
        match pred.dtype() {
            DType::F32 => run::<f32>(self.alpha, pred, target, &grad),
            DType::F64 => run::<f64>(self.alpha, pred, target, &grad),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}
