//! The 2-D convolution of the networks, with its padding (zeros, or reflection as Monodepth2's
//! `Conv3x3`), optional bias and optional fused ELU (Monodepth2's `ConvBlock`).
//!
//! On the CPU in f32/f64 it is a candle custom op with hand-written kernels (`conv2d_cpu`:
//! im2col + GEMM forward, GEMM backward with col2im for the input gradient); elsewhere it falls
//! back to [`conv2d_composite`], built from candle's `conv2d`, which is also the test oracle.

use super::conv2d_cpu::{self, ConvGeometry};
use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::{reflect_pad2d, OpsError};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor};

const OP: &str = "conv2d";

/// How the border is padded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// Zeros (PyTorch `Conv2d(padding=p)`).
    Zeros,
    /// Mirror without repeating the border pixel (PyTorch `ReflectionPad2d(p)` before the conv).
    Reflect,
}

/// Stride, padding and fused activation of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    pub stride: usize,
    pub pad: usize,
    pub padding: Padding,
    /// Apply ELU(α = 1) to the result.
    pub elu: bool,
}

impl ConvSpec {
    /// Zero padding `pad`, stride `stride`, no activation.
    pub fn zeros(stride: usize, pad: usize) -> Self {
        ConvSpec {
            stride,
            pad,
            padding: Padding::Zeros,
            elu: false,
        }
    }

    /// Reflection padding `pad`, stride 1, no activation (Monodepth2's `Conv3x3` with `pad = 1`).
    pub fn reflect(pad: usize) -> Self {
        ConvSpec {
            stride: 1,
            pad,
            padding: Padding::Reflect,
            elu: false,
        }
    }

    /// The same followed by ELU.
    pub fn with_elu(self) -> Self {
        ConvSpec { elu: true, ..self }
    }
}

/// Convolution of `x` `[B, Ci, H, W]` with `w` `[Co, Ci, kh, kw]` and optional `bias` `[Co]`,
/// giving `[B, Co, (H + 2p − kh)/s + 1, (W + 2p − kw)/s + 1]`. Differentiable w.r.t. all three.
/// Dispatches to the custom CPU op for f32/f64 CPU tensors, to [`conv2d_composite`] otherwise.
pub fn conv2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, spec: ConvSpec) -> Result<Tensor> {
    geometry(x, w, bias, spec)?;
    let same_dtype = x.dtype() == w.dtype() && bias.is_none_or(|b| b.dtype() == x.dtype());
    if !(has_cpu_kernel(x) && same_dtype && w.device().is_cpu()) {
        return conv2d_composite(x, w, bias, spec);
    }
    let op = Conv2dOp { spec };
    let (x, w) = (x.contiguous()?, w.contiguous()?);
    match bias {
        Some(b) => x.apply_op3(&w, &b.contiguous()?, op),
        None => x.apply_op2(&w, op),
    }
}

/// The same function from candle ops (`reflect_pad2d`, `Tensor::conv2d`, a broadcast bias add,
/// `elu`): the fallback on other devices and the oracle of the tests.
pub fn conv2d_composite(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    spec: ConvSpec,
) -> Result<Tensor> {
    geometry(x, w, bias, spec)?;
    let y = match spec.padding {
        Padding::Zeros => x.conv2d(w, spec.pad, spec.stride, 1, 1)?,
        Padding::Reflect => reflect_pad2d(x, spec.pad)?.conv2d(w, 0, spec.stride, 1, 1)?,
    };
    let y = match bias {
        Some(b) => y.broadcast_add(&b.reshape((1, b.elem_count(), 1, 1))?)?,
        None => y,
    };
    if spec.elu {
        y.elu(1.0)
    } else {
        Ok(y)
    }
}

/// Checks the shapes and returns the sizes of the problem.
fn geometry(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, spec: ConvSpec) -> Result<ConvGeometry> {
    conv_geometry(x.dims(), w, bias, spec)
}

/// [`geometry`] for an input of shape `x_dims` (one that is not a tensor of its own).
pub(super) fn conv_geometry(
    x_dims: &[usize],
    w: &Tensor,
    bias: Option<&Tensor>,
    spec: ConvSpec,
) -> Result<ConvGeometry> {
    let (b, ci, h, wd) = match x_dims {
        &[b, c, h, w] => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: OP,
            what: "input",
            got: got.to_vec(),
            expected: "[B, C, H, W]".into(),
        })?,
    };
    let (co, kh, kw) = match w.dims() {
        &[co, c, kh, kw] if c == ci && kh > 0 && kw > 0 => (co, kh, kw),
        got => Err(OpsError::Shape {
            op: OP,
            what: "weight",
            got: got.to_vec(),
            expected: format!("[Co, {ci}, kh, kw] (the input has {ci} channels)"),
        })?,
    };
    if let Some(bias) = bias {
        if bias.dims() != [co] {
            Err(OpsError::Shape {
                op: OP,
                what: "bias",
                got: bias.dims().to_vec(),
                expected: format!("[{co}] (one per output channel)"),
            })?
        }
    }
    if spec.stride == 0 {
        Err(OpsError::Size {
            op: OP,
            detail: "stride 0".into(),
        })?
    }
    if h + 2 * spec.pad < kh || wd + 2 * spec.pad < kw {
        Err(OpsError::Size {
            op: OP,
            detail: format!(
                "a {kh}x{kw} kernel does not fit a {h}x{wd} input padded by {}",
                spec.pad
            ),
        })?
    }
    if spec.padding == Padding::Reflect && (spec.pad >= h || spec.pad >= wd) {
        Err(OpsError::Size {
            op: OP,
            detail: format!(
                "reflection padding {} needs an input larger than {0} on both sides, got {h}x{wd}",
                spec.pad
            ),
        })?
    }
    Ok(ConvGeometry {
        b,
        ci,
        h,
        w: wd,
        co,
        kh,
        kw,
        stride: spec.stride,
        pad: spec.pad,
        reflect: spec.padding == Padding::Reflect,
    })
}

fn geometry_of(x: &Layout, w: &Layout, spec: ConvSpec) -> ConvGeometry {
    let (b, ci, h, wd) = x.shape().dims4().expect("checked by conv2d");
    let (co, _, kh, kw) = w.shape().dims4().expect("checked by conv2d");
    ConvGeometry {
        b,
        ci,
        h,
        w: wd,
        co,
        kh,
        kw,
        stride: spec.stride,
        pad: spec.pad,
        reflect: spec.padding == Padding::Reflect,
    }
}

/// The candle custom op (two arguments without bias, three with); arguments are contiguous.
struct Conv2dOp {
    spec: ConvSpec,
}

impl Conv2dOp {
    fn fwd(
        &self,
        x: (&CpuStorage, &Layout),
        w: (&CpuStorage, &Layout),
        bias: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let g = geometry_of(x.1, w.1, self.spec);
        let shape = Shape::from((g.b, g.co, g.ho(), g.wo()));
        fn run<T: Real>(
            x: (&[T], &Layout),
            w: (&[T], &Layout),
            bias: Option<(&[T], &Layout)>,
            g: &ConvGeometry,
            elu: bool,
        ) -> Result<Vec<T>> {
            let bias = bias.map(|(b, l)| contiguous(OP, b, l)).transpose()?;
            Ok(conv2d_cpu::forward(
                contiguous(OP, x.0, x.1)?,
                contiguous(OP, w.0, w.1)?,
                bias,
                g,
                elu,
            ))
        }
        let elu = self.spec.elu;
        let out = match (x.0, w.0, bias.map(|b| b.0)) {
            (CpuStorage::F32(xs), CpuStorage::F32(ws), None) => {
                CpuStorage::F32(run((xs, x.1), (ws, w.1), None, &g, elu)?)
            }
            (CpuStorage::F32(xs), CpuStorage::F32(ws), Some(CpuStorage::F32(bs))) => {
                let bl = bias.expect("matched Some").1;
                CpuStorage::F32(run((xs, x.1), (ws, w.1), Some((bs, bl)), &g, elu)?)
            }
            (CpuStorage::F64(xs), CpuStorage::F64(ws), None) => {
                CpuStorage::F64(run((xs, x.1), (ws, w.1), None, &g, elu)?)
            }
            (CpuStorage::F64(xs), CpuStorage::F64(ws), Some(CpuStorage::F64(bs))) => {
                let bl = bias.expect("matched Some").1;
                CpuStorage::F64(run((xs, x.1), (ws, w.1), Some((bs, bl)), &g, elu)?)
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

    /// Gradients w.r.t. (input, weight, bias), each only where that argument is tracked.
    fn grads(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: Option<&Tensor>,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        match x.dtype() {
            DType::F32 => self.grads_t::<f32>(x, w, bias, res, grad),
            DType::F64 => self.grads_t::<f64>(x, w, bias, res, grad),
            dtype => Err(unsupported(OP, dtype)),
        }
    }

    fn grads_t<T: Real>(
        &self,
        x: &Tensor,
        w: &Tensor,
        bias: Option<&Tensor>,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let need_x = x.track_op();
        let need_w = w.track_op();
        let need_b = bias.is_some_and(|b| b.track_op());
        if !(need_x || need_w || need_b) {
            return Ok((None, None, None));
        }
        let g = geometry_of(x.layout(), w.layout(), self.spec);
        let grad = grad.contiguous()?;
        let (gs, gl) = grad.storage_and_layout();
        let (rs, rl) = res.storage_and_layout();
        let (xs, xl) = x.storage_and_layout();
        let (ws, wl) = w.storage_and_layout();
        let (dx, dw, db) = grads_from_slices(
            cpu_slice::<T>(OP, &xs, xl)?,
            cpu_slice::<T>(OP, &ws, wl)?,
            cpu_slice::<T>(OP, &gs, gl)?,
            cpu_slice::<T>(OP, &rs, rl)?,
            &g,
            self.spec.elu,
            (need_x, need_w, need_b),
        );
        let dx = dx
            .map(|v| Tensor::from_vec(v, x.shape(), x.device()))
            .transpose()?;
        let dw = dw
            .map(|v| Tensor::from_vec(v, w.shape(), w.device()))
            .transpose()?;
        let db = match (db, bias) {
            (Some(v), Some(b)) => Some(Tensor::from_vec(v, b.shape(), b.device())?),
            _ => None,
        };
        Ok((dx, dw, db))
    }
}

/// The gradients of a convolution w.r.t. (input, weight, bias) from its input `x`, weight `w`,
/// output gradient `dy` and output `y` (the ELU's, with `elu`), each where `need` asks for it.
#[allow(clippy::type_complexity)]
pub(super) fn grads_from_slices<T: Real>(
    x: &[T],
    w: &[T],
    dy: &[T],
    y: &[T],
    g: &ConvGeometry,
    elu: bool,
    (need_x, need_w, need_b): (bool, bool, bool),
) -> (Option<Vec<T>>, Option<Vec<T>>, Option<Vec<T>>) {
    let before_elu;
    let dz: &[T] = if elu {
        before_elu = conv2d_cpu::grad_before_elu(dy, y);
        &before_elu
    } else {
        dy
    };
    let db = need_b.then(|| conv2d_cpu::grad_bias(dz, g));
    let dw = need_w.then(|| conv2d_cpu::grad_weight(x, dz, g));
    let dx = need_x.then(|| conv2d_cpu::grad_input(w, dz, g));
    (dx, dw, db)
}

impl CustomOp2 for Conv2dOp {
    fn name(&self) -> &'static str {
        "conv2d-im2col-gemm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd((s1, l1), (s2, l2), None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = self.grads(x, w, None, res, grad)?;
        Ok((dx, dw))
    }
}

impl CustomOp3 for Conv2dOp {
    fn name(&self) -> &'static str {
        "conv2d-im2col-gemm-bias"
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
        self.fwd((s1, l1), (s2, l2), Some((s3, l3)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        self.grads(x, w, Some(b), res, grad)
    }
}
