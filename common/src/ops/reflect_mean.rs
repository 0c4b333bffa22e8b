//! SSIM's local mean: the 3×3 mean over a 1-pixel reflection-padded image
//! (`AvgPool2d(3, 1)(ReflectionPad2d(1)(x))`, Monodepth2's SSIM), output the size of the input.
//! On the CPU (f32/f64) a custom op with a hand-written backward (`reflect_mean_cpu`); elsewhere,
//! and as the test oracle, `box_filter3x3(reflect_pad2d(x, 1))`.

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::reflect_mean_cpu::{self, MeanDims};
use super::{box_filter3x3, reflect_pad2d, OpsError};
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};

const OP: &str = "reflect_mean3x3";

/// The 3×3 mean of `x` `[..., H, W]` (H, W ≥ 2) after reflection padding by 1, same shape as `x`.
/// Differentiable; equal to `box_filter3x3(&reflect_pad2d(x, 1)?)`, several times faster.
pub fn reflect_mean3x3(x: &Tensor) -> Result<Tensor> {
    let dims = x.dims();
    let rank = dims.len();
    if rank < 2 || dims[rank - 2] < 2 || dims[rank - 1] < 2 {
        Err(OpsError::Shape {
            op: OP,
            what: "input",
            got: dims.to_vec(),
            expected: "[..., H, W] with H >= 2 and W >= 2".into(),
        })?
    }
    if has_cpu_kernel(x) {
        x.contiguous()?.apply_op1(ReflectMean3x3)
    } else {
        box_filter3x3(&reflect_pad2d(x, 1)?)
    }
}

/// The candle custom op; its input is contiguous (ensured by `reflect_mean3x3`).
struct ReflectMean3x3;

fn dims_of(shape: &Shape) -> MeanDims {
    let dims = shape.dims();
    let rank = dims.len();
    MeanDims {
        planes: dims[..rank - 2].iter().product(),
        h: dims[rank - 2],
        w: dims[rank - 1],
    }
}

impl CustomOp1 for ReflectMean3x3 {
    fn name(&self) -> &'static str {
        "reflect-mean-3x3"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(layout.shape());
        let out = match storage {
            CpuStorage::F32(x) => {
                CpuStorage::F32(reflect_mean_cpu::forward(contiguous(OP, x, layout)?, d))
            }
            CpuStorage::F64(x) => {
                CpuStorage::F64(reflect_mean_cpu::forward(contiguous(OP, x, layout)?, d))
            }
            other => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(other),
                ))
            }
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        match arg.dtype() {
            DType::F32 => backward::<f32>(&grad).map(Some),
            DType::F64 => backward::<f64>(&grad).map(Some),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}

fn backward<T: Real>(grad: &Tensor) -> Result<Tensor> {
    let d = dims_of(grad.shape());
    let (storage, layout) = grad.storage_and_layout();
    let g = cpu_slice::<T>(OP, &storage, layout)?;
    Tensor::from_vec(
        reflect_mean_cpu::backward(g, d),
        grad.shape(),
        grad.device(),
    )
}
