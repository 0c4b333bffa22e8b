//! The depth decoder's nearest-neighbour ×2 upsampling followed by concatenation with the encoder's skip
//! feature (`torch.cat([upsample(x), skip], 1)` in Monodepth2), fused: one copy forward, and a backward of
//! 2×2 sums instead of candle's per-channel grouped convolution and concatenation gradients.

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::upsample_concat_cpu::{self, UpDims};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};

const OP: &str = "upsample2x_concat";

/// Nearest ×2 upsampling of `x` `[B, C, H, W]`, then `skip` `[B, Cs, 2H, 2W]` appended along the channels
/// (none: the upsampling alone). Returns `[B, C + Cs, 2H, 2W]`; differentiable w.r.t. both.
///
/// On the CPU (f32/f64) a custom op (`upsample_concat_cpu`); elsewhere, and as the test oracle,
/// [`upsample2x_concat_composite`].
pub fn upsample2x_concat(x: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
    upsample_dims(x, skip)?;
    let kernel =
        has_cpu_kernel(x) && skip.is_none_or(|s| s.dtype() == x.dtype() && s.device().is_cpu());
    if !kernel {
        return upsample2x_concat_composite(x, skip);
    }
    let x = x.contiguous()?;
    match skip {
        Some(s) => x.apply_op2(&s.contiguous()?, UpsampleConcat),
        None => x.apply_op1(UpsampleConcat),
    }
}

/// The same from candle ops (`upsample_nearest2d` and `cat`).
pub fn upsample2x_concat_composite(x: &Tensor, skip: Option<&Tensor>) -> Result<Tensor> {
    upsample_dims(x, skip)?;
    let (_, _, h, w) = x.dims4()?;
    let up = x.upsample_nearest2d(2 * h, 2 * w)?;
    match skip {
        Some(s) => Tensor::cat(&[&up, s], 1),
        None => Ok(up),
    }
}

/// Checks the shapes and returns the sizes of the problem.
pub(super) fn upsample_dims(x: &Tensor, skip: Option<&Tensor>) -> Result<UpDims> {
    let (b, c, h, w) = match x.dims() {
        &[b, c, h, w] => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: OP,
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W]".into(),
        })?,
    };
    let cs = match skip.map(|s| s.dims()) {
        None => 0,
        Some(&[sb, cs, sh, sw]) if (sb, sh, sw) == (b, 2 * h, 2 * w) => cs,
        Some(got) => Err(OpsError::Shape {
            op: OP,
            what: "skip feature",
            got: got.to_vec(),
            expected: format!("[{b}, Cs, {}, {}] (twice the input's size)", 2 * h, 2 * w),
        })?,
    };
    Ok(UpDims { b, c, cs, h, w })
}

fn dims_of(x: &Layout, skip: Option<&Layout>) -> UpDims {
    let (b, c, h, w) = x.shape().dims4().expect("checked by upsample2x_concat");
    let cs = skip.map_or(0, |s| s.shape().dims()[1]);
    UpDims { b, c, cs, h, w }
}

struct UpsampleConcat;

impl UpsampleConcat {
    fn fwd(
        &self,
        x: (&CpuStorage, &Layout),
        skip: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(x.1, skip.map(|s| s.1));
        let shape = Shape::from((d.b, d.c + d.cs, 2 * d.h, 2 * d.w));
        fn run<T: Real>(
            x: (&[T], &Layout),
            skip: Option<(&[T], &Layout)>,
            d: UpDims,
        ) -> Result<Vec<T>> {
            let s = match skip {
                Some((s, l)) => contiguous(OP, s, l)?,
                None => &[],
            };
            Ok(upsample_concat_cpu::forward(
                contiguous(OP, x.0, x.1)?,
                s,
                d,
            ))
        }
        let out = match (x.0, skip) {
            (CpuStorage::F32(xs), None) => CpuStorage::F32(run((xs, x.1), None, d)?),
            (CpuStorage::F32(xs), Some((CpuStorage::F32(ss), sl))) => {
                CpuStorage::F32(run((xs, x.1), Some((ss, sl)), d)?)
            }
            (CpuStorage::F64(xs), None) => CpuStorage::F64(run((xs, x.1), None, d)?),
            (CpuStorage::F64(xs), Some((CpuStorage::F64(ss), sl))) => {
                CpuStorage::F64(run((xs, x.1), Some((ss, sl)), d)?)
            }
            _ => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(x.0),
                ))
            }
        };
        Ok((out, shape))
    }

    fn grads(
        &self,
        x: &Tensor,
        skip: Option<&Tensor>,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        fn run<T: Real>(
            x: &Tensor,
            skip: Option<&Tensor>,
            grad: &Tensor,
        ) -> Result<(Option<Tensor>, Option<Tensor>)> {
            let d = dims_of(x.layout(), skip.map(|s| s.layout()));
            let (gs, gl) = grad.storage_and_layout();
            let (dx, ds) = upsample_concat_cpu::backward(cpu_slice::<T>(OP, &gs, gl)?, d);
            let dx = x
                .track_op()
                .then(|| Tensor::from_vec(dx, x.shape(), x.device()))
                .transpose()?;
            let ds = match skip {
                Some(s) if s.track_op() => Some(Tensor::from_vec(ds, s.shape(), s.device())?),
                _ => None,
            };
            Ok((dx, ds))
        }
        let grad = grad.contiguous()?;
        match x.dtype() {
            DType::F32 => run::<f32>(x, skip, &grad),
            DType::F64 => run::<f64>(x, skip, &grad),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}

impl CustomOp1 for UpsampleConcat {
    fn name(&self) -> &'static str {
        "upsample2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        self.fwd((s, l), None)
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(self.grads(x, None, grad)?.0)
    }
}

impl CustomOp2 for UpsampleConcat {
    fn name(&self) -> &'static str {
        "upsample2x-concat"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd((s1, l1), Some((s2, l2)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        skip: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        self.grads(x, Some(skip), grad)
    }
}
