//! torchvision ResNet's stem max-pool, `nn.MaxPool2d(kernel_size=3, stride=2, padding=1)` with −∞
//! padding: a custom op with a hand-written backward on the CPU, strided views elsewhere.

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::max_pool_cpu::{self, PoolDims};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};

const OP: &str = "max_pool3x3_s2";

/// 3×3 / stride 2 / padding 1 max-pool of `x` `[B, C, H, W]`, giving
/// `[B, C, ⌊(H−1)/2⌋+1, ⌊(W−1)/2⌋+1]`, differentiable. The gradient goes to each window's
/// maximum. Ties: the CPU kernel gives it all to the first maximum in row-major order (as
/// PyTorch); the composite fallback shares it among the tied elements.
/// candle's own `max_pool2d` has no backward here (and a wrong one where kernel == stride).
pub fn max_pool3x3_s2(x: &Tensor) -> Result<Tensor> {
    check_input(x)?;
    if has_cpu_kernel(x) {
        x.contiguous()?.apply_op1(MaxPool3x3S2)
    } else {
        max_pool3x3_s2_composite(x)
    }
}

fn check_input(x: &Tensor) -> Result<(usize, usize, usize, usize)> {
    match x.dims() {
        &[b, c, h, w] if h > 0 && w > 0 => Ok((b, c, h, w)),
        got => Err(OpsError::Shape {
            op: OP,
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W] with H, W > 0".into(),
        })?,
    }
}

/// The max-pool from candle ops: the maximum over the 3 strided row views of the −∞-padded
/// input, then over 3 strided column views of that (the same value as over the window's 9
/// views). Where elements tie, `maximum` shares the gradient among them (the total is kept).
pub fn max_pool3x3_s2_composite(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = check_input(x)?;
    let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
    // Pad to (2·ho + 2) × (2·wo + 2): one −∞ row/column before, the rest after.
    let x = pad_neg_inf(x, 2, 1, 2 * ho + 1 - h)?;
    let x = pad_neg_inf(&x, 3, 1, 2 * wo + 1 - w)?;
    // Row r = 2i + p of the padded input is [i, p] of this view; window row dy of output i is
    // row 2i + dy: dy = 0 → (i, 0), dy = 1 → (i, 1), dy = 2 → (i + 1, 0).
    let x = x.reshape((b, c, ho + 1, 2, 2 * wo + 2))?;
    let rows = |dy: usize| x.narrow(2, dy / 2, ho)?.narrow(3, dy % 2, 1);
    let row_max = rows(0)?.maximum(&rows(1)?)?.maximum(&rows(2)?)?;
    let row_max = row_max.reshape((b, c, ho, wo + 1, 2))?;
    let cols = |dx: usize| row_max.narrow(3, dx / 2, wo)?.narrow(4, dx % 2, 1);
    let out = cols(0)?.maximum(&cols(1)?)?.maximum(&cols(2)?)?;
    out.reshape((b, c, ho, wo))
}

/// Concatenates `before` and `after` slices of −∞ around `x` along `dim`.
fn pad_neg_inf(x: &Tensor, dim: usize, before: usize, after: usize) -> Result<Tensor> {
    let fill = |n: usize| -> Result<Tensor> {
        let mut dims = x.dims().to_vec();
        dims[dim] = n;
        Tensor::full(f64::NEG_INFINITY, dims, x.device())?.to_dtype(x.dtype())
    };
    let mut parts = Vec::with_capacity(3);
    if before > 0 {
        parts.push(fill(before)?);
    }
    parts.push(x.clone());
    if after > 0 {
        parts.push(fill(after)?);
    }
    Tensor::cat(&parts, dim)
}

/// The candle custom op; its input is contiguous (ensured by `max_pool3x3_s2`).
struct MaxPool3x3S2;

fn dims_of(layout: &Layout) -> PoolDims {
    let (b, c, h, w) = layout.shape().dims4().expect("checked by max_pool3x3_s2");
    PoolDims::new(b * c, h, w)
}

impl CustomOp1 for MaxPool3x3S2 {
    fn name(&self) -> &'static str {
        "max-pool-3x3-s2-p1"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(layout);
        let (b, c, _, _) = layout.shape().dims4()?;
        let out = match storage {
            CpuStorage::F32(x) => {
                CpuStorage::F32(max_pool_cpu::forward(contiguous(OP, x, layout)?, d))
            }
            CpuStorage::F64(x) => {
                CpuStorage::F64(max_pool_cpu::forward(contiguous(OP, x, layout)?, d))
            }
            other => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(other),
                ))
            }
        };
        Ok((out, Shape::from((b, c, d.ho, d.wo))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        match arg.dtype() {
            DType::F32 => backward::<f32>(arg, &grad).map(Some),
            DType::F64 => backward::<f64>(arg, &grad).map(Some),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}

fn backward<T: Real>(x: &Tensor, grad: &Tensor) -> Result<Tensor> {
    let d = dims_of(x.layout());
    let (x_storage, x_layout) = x.storage_and_layout();
    let (g_storage, g_layout) = grad.storage_and_layout();
    let xs = cpu_slice::<T>(OP, &x_storage, x_layout)?;
    let gs = cpu_slice::<T>(OP, &g_storage, g_layout)?;
    Tensor::from_vec(max_pool_cpu::backward(xs, gs, d), x.shape(), x.device())
}
