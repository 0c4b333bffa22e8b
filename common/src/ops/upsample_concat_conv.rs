//! The decoder's `ConvBlock` on its upsampled, concatenated input (`upconv_i_1(cat(up(x), skip))` in
//! Monodepth2) as one op: [`upsample2x_concat`] and [`conv2d`] with their CPU kernels, but the joined
//! input, the largest tensor of each decoder level (96 channels at half resolution), is no node of
//! candle's graph. candle's `backward` gives every node a zero tensor and adds its gradient into it
//! (one memset and one single-threaded add of that size); here the joined input's gradient goes from
//! the convolution's input gradient straight into the two 2×2 sums and the skip's copy.
//!
//! candle's custom ops take at most three tensors, so the weight and the bias travel as one: the
//! flattened weight followed by the bias (a copy of the layer's parameters, small for the layers this
//! is used on).

use std::sync::Mutex;

use super::conv2d::{conv_geometry, grads_from_slices, ConvSpec};
use super::conv2d_cpu::{self, ConvGeometry};
use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, KeptData, Real};
use super::upsample_concat::{upsample2x_concat, upsample_dims};
use super::upsample_concat_cpu::{self, UpDims};
use super::{conv2d, OpsError};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor};

const OP: &str = "upsample2x_concat_conv2d";

/// `conv2d(upsample2x_concat(x, skip), w, Some(bias), spec)`: differentiable w.r.t. all four.
///
/// On the CPU (f32/f64) one custom op where the joined input has more elements than the weight and
/// bias; elsewhere the two ops (also the test oracle).
pub fn upsample2x_concat_conv2d(
    x: &Tensor,
    skip: Option<&Tensor>,
    w: &Tensor,
    bias: &Tensor,
    spec: ConvSpec,
) -> Result<Tensor> {
    let d = upsample_dims(x, skip)?;
    let kernel = has_cpu_kernel(x)
        && [Some(w), Some(bias), skip]
            .into_iter()
            .flatten()
            .all(|t| t.dtype() == x.dtype() && t.device().is_cpu());
    // The shapes of the convolution, checked on the joined input's shape.
    let joined = [d.b, d.c + d.cs, 2 * d.h, 2 * d.w];
    let g = conv_geometry(&joined, w, Some(bias), spec)?;
    // Fused where the joined input outweighs the parameters' copy (not the deepest decoder level
    // at small batches: 512 channels at 1/16 resolution against 1.2 M weights).
    let fused = joined.iter().product::<usize>() > w.elem_count() + bias.elem_count();
    if !(kernel && fused) {
        return conv2d(&upsample2x_concat(x, skip)?, w, Some(bias), spec);
    }
    let params = Tensor::cat(&[&w.flatten_all()?, bias], 0)?;
    let op = UpsampleConcatConv {
        spec,
        g,
        up: d,
        joined: Mutex::new(None),
    };
    let x = x.contiguous()?;
    match skip {
        Some(s) => x.apply_op3(&s.contiguous()?, &params, op),
        None => x.apply_op2(&params, op),
    }
}

struct UpsampleConcatConv {
    spec: ConvSpec,
    g: ConvGeometry,
    up: UpDims,
    /// The joined input of the forward, kept for the weight gradient: it lives as long as the op's
    /// node, as the upsampling's output did as a node of its own.
    joined: Mutex<Option<KeptData>>,
}

impl UpsampleConcatConv {
    fn weight_len(&self) -> usize {
        self.g.co * self.g.ci * self.g.kh * self.g.kw
    }

    /// The joined input and the convolution's output, from `x`, the skip and the parameters.
    fn run<T: Real>(&self, x: &[T], skip: &[T], params: &[T]) -> (Vec<T>, Vec<T>) {
        let joined = upsample_concat_cpu::forward(x, skip, self.up);
        let (w, b) = params.split_at(self.weight_len());
        let out = conv2d_cpu::forward(&joined, w, Some(b), &self.g, self.spec.elu);
        (joined, out)
    }

    fn fwd(
        &self,
        x: (&CpuStorage, &Layout),
        skip: Option<(&CpuStorage, &Layout)>,
        params: (&CpuStorage, &Layout),
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let shape = Shape::from((g.b, g.co, g.ho(), g.wo()));
        let (joined, out) = match (x.0, skip.map(|s| s.0), params.0) {
            (CpuStorage::F32(xs), s, CpuStorage::F32(ps)) => {
                let s = match (s, skip) {
                    (Some(CpuStorage::F32(ss)), Some((_, sl))) => contiguous(OP, ss, sl)?,
                    (None, _) => &[],
                    _ => return Err(mismatch()),
                };
                let (j, o) = self.run(contiguous(OP, xs, x.1)?, s, contiguous(OP, ps, params.1)?);
                (KeptData::F32(j), CpuStorage::F32(o))
            }
            (CpuStorage::F64(xs), s, CpuStorage::F64(ps)) => {
                let s = match (s, skip) {
                    (Some(CpuStorage::F64(ss)), Some((_, sl))) => contiguous(OP, ss, sl)?,
                    (None, _) => &[],
                    _ => return Err(mismatch()),
                };
                let (j, o) = self.run(contiguous(OP, xs, x.1)?, s, contiguous(OP, ps, params.1)?);
                (KeptData::F64(j), CpuStorage::F64(o))
            }
            _ => {
                return Err(unsupported(
                    OP,
                    candle_core::backend::BackendStorage::dtype(x.0),
                ))
            }
        };
        *self.joined.lock().map_err(|_| poisoned())? = Some(joined);
        Ok((out, shape))
    }

    /// Gradients w.r.t. (x, skip, parameters), each only where that argument is tracked.
    fn grads(
        &self,
        x: &Tensor,
        skip: Option<&Tensor>,
        params: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let need_x = x.track_op() || skip.is_some_and(|s| s.track_op());
        let need_p = params.track_op();
        if !(need_x || need_p) {
            return Ok((None, None, None));
        }
        let joined = self.joined.lock().map_err(|_| poisoned())?;
        let grad = grad.contiguous()?;
        let args = Args {
            x,
            skip,
            params,
            res,
            grad: &grad,
            need: (need_x, need_p),
        };
        match (joined.as_ref(), x.dtype()) {
            (Some(KeptData::F32(j)), DType::F32) => self.grads_t::<f32>(j, args),
            (Some(KeptData::F64(j)), DType::F64) => self.grads_t::<f64>(j, args),
            (None, _) => Err(OpsError::Mismatch {
                op: OP,
                detail: "internal: backward before forward".into(),
            })?,
            (_, dtype) => Err(unsupported(OP, dtype)),
        }
    }

    fn grads_t<T: Real>(
        &self,
        joined: &[T],
        a: Args<'_>,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (ps, pl) = a.params.storage_and_layout();
        let (w, _) = cpu_slice::<T>(OP, &ps, pl)?.split_at(self.weight_len());
        let (gs, gl) = a.grad.storage_and_layout();
        let (rs, rl) = a.res.storage_and_layout();
        let (need_x, need_p) = a.need;
        let (d_joined, dw, db) = grads_from_slices(
            joined,
            w,
            cpu_slice::<T>(OP, &gs, gl)?,
            cpu_slice::<T>(OP, &rs, rl)?,
            &self.g,
            self.spec.elu,
            (need_x, need_p, need_p),
        );
        let (mut dx, mut ds) = (None, None);
        if let Some(dj) = d_joined {
            let (vx, vs) = upsample_concat_cpu::backward(&dj, self.up);
            if a.x.track_op() {
                dx = Some(Tensor::from_vec(vx, a.x.shape(), a.x.device())?);
            }
            if let Some(s) = a.skip.filter(|s| s.track_op()) {
                ds = Some(Tensor::from_vec(vs, s.shape(), s.device())?);
            }
        }
        let dp = match (dw, db) {
            (Some(mut dw), Some(db)) => {
                dw.extend_from_slice(&db);
                Some(Tensor::from_vec(dw, a.params.shape(), a.params.device())?)
            }
            _ => None,
        };
        Ok((dx, ds, dp))
    }
}

/// What the backward works from.
struct Args<'a> {
    x: &'a Tensor,
    skip: Option<&'a Tensor>,
    params: &'a Tensor,
    res: &'a Tensor,
    grad: &'a Tensor,
    /// Whether (x or the skip, the parameters) need a gradient.
    need: (bool, bool),
}

fn mismatch() -> candle_core::Error {
    OpsError::Mismatch {
        op: OP,
        detail: "internal: arguments of different dtypes".into(),
    }
    .into()
}

fn poisoned() -> candle_core::Error {
    OpsError::Mismatch {
        op: OP,
        detail: "internal: a panic in another pass of this op".into(),
    }
    .into()
}

impl CustomOp2 for UpsampleConcatConv {
    fn name(&self) -> &'static str {
        "upsample2x-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd((s1, l1), None, (s2, l2))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, _, dp) = self.grads(x, None, params, res, grad)?;
        Ok((dx, dp))
    }
}

impl CustomOp3 for UpsampleConcatConv {
    fn name(&self) -> &'static str {
        "upsample2x-concat-conv2d"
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
        self.fwd((s1, l1), Some((s2, l2)), (s3, l3))
    }

    fn bwd(
        &self,
        x: &Tensor,
        skip: &Tensor,
        params: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        self.grads(x, Some(skip), params, res, grad)
    }
}
