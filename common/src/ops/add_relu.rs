//! The residual join of torchvision's `BasicBlock`, `relu(y + skip)`, fused: one pass forward, and a
//! backward of one masked copy of the output gradient (shared by both arguments) instead of candle's
//! `add` and `relu` nodes, whose ReLU gradient alone takes five passes (a zero tensor, `ge`, a cast to
//! the float type, the product, and the accumulation).

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

const OP: &str = "add_relu";

/// Elements per rayon task: large enough that the hand-off costs nothing next to the pass.
const CHUNK: usize = 1 << 14;

/// `max(a + b, 0)` for two tensors of one shape, differentiable w.r.t. both. The gradient is the
/// output gradient where the result is positive and 0 elsewhere (PyTorch's `threshold_backward`: 0 at
/// exactly 0, where candle's `relu` passes the gradient on; the two agree everywhere else).
///
/// On the CPU (f32/f64) a custom op; elsewhere, and as the test oracle, [`add_relu_composite`].
pub fn add_relu(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    check(a, b)?;
    let kernel = has_cpu_kernel(a) && b.dtype() == a.dtype() && b.device().is_cpu();
    if !kernel {
        return add_relu_composite(a, b);
    }
    a.contiguous()?.apply_op2(&b.contiguous()?, AddRelu)
}

/// The same from candle ops: `(a + b).relu()`.
pub fn add_relu_composite(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    check(a, b)?;
    (a + b)?.relu()
}

fn check(a: &Tensor, b: &Tensor) -> Result<()> {
    if a.dims() != b.dims() {
        Err(OpsError::Shape {
            op: OP,
            what: "second argument",
            got: b.dims().to_vec(),
            expected: format!("{:?} (the first argument's shape)", a.dims()),
        })?
    }
    Ok(())
}

/// `max(a + b, 0)`, element by element, in parallel.
fn forward<T: Real>(a: &[T], b: &[T]) -> Vec<T> {
    a.par_iter()
        .with_min_len(CHUNK)
        .zip(b.par_iter())
        .map(|(&x, &y)| {
            let s = x + y;
            if s > T::ZERO {
                s
            } else {
                T::ZERO
            }
        })
        .collect()
}

/// The output gradient where the output `y` is positive, 0 elsewhere.
fn backward<T: Real>(grad: &[T], y: &[T]) -> Vec<T> {
    grad.par_iter()
        .with_min_len(CHUNK)
        .zip(y.par_iter())
        .map(|(&g, &y)| if y > T::ZERO { g } else { T::ZERO })
        .collect()
}

struct AddRelu;

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "add-relu"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = match (s1, s2) {
            (CpuStorage::F32(a), CpuStorage::F32(b)) => {
                CpuStorage::F32(forward(contiguous(OP, a, l1)?, contiguous(OP, b, l2)?))
            }
            (CpuStorage::F64(a), CpuStorage::F64(b)) => {
                CpuStorage::F64(forward(contiguous(OP, a, l1)?, contiguous(OP, b, l2)?))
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
        a: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        fn run<T: Real>(grad: &Tensor, res: &Tensor) -> Result<Vec<T>> {
            let (gs, gl) = grad.storage_and_layout();
            let (rs, rl) = res.storage_and_layout();
            Ok(backward(
                cpu_slice::<T>(OP, &gs, gl)?,
                cpu_slice::<T>(OP, &rs, rl)?,
            ))
        }
        if !(a.track_op() || b.track_op()) {
            return Ok((None, None));
        }
        let grad = grad.contiguous()?;
        let masked = match a.dtype() {
            DType::F32 => Tensor::from_vec(run::<f32>(&grad, res)?, a.shape(), a.device())?,
            DType::F64 => Tensor::from_vec(run::<f64>(&grad, res)?, a.shape(), a.device())?,
            dtype => return Err(unsupported(OP, dtype)),
        };
        // One tensor for both: candle adds each argument's gradient into its own sum.
        Ok((
            a.track_op().then(|| masked.clone()),
            b.track_op().then_some(masked),
        ))
    }
}
