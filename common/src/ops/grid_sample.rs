//! Bilinear sampling of an image at pixel coordinates with border padding: the warp of the
//! photometric loss (Monodepth2's `F.grid_sample(..., padding_mode="border")` with the
//! align_corners=True "intended" convention, sampling at the projected pixel itself).

use super::cpu_kernel::{contiguous, cpu_slice, has_cpu_kernel, unsupported, Real};
use super::grid_sample_composite::sample_bilinear_composite;
use super::grid_sample_cpu::{self, Dims};
use super::OpsError;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};

const OP: &str = "sample_bilinear";

/// Samples `img` `[B, C, H, W]` at `pix` `[B, Ho, Wo, 2]`, where `pix[..., 0] = u` is the column
/// and `pix[..., 1] = v` the row, in pixels (pixel centres at integers, `u ∈ [0, W-1]`). Outside
/// coordinates are clamped to the border (and get no gradient). Returns `[B, C, Ho, Wo]`.
///
/// Differentiable w.r.t. both `img` and `pix`. Dispatches to the custom CPU op for f32/f64 CPU
/// tensors and to [`sample_bilinear_composite`] otherwise.
///
/// On the CPU in f32/f64 it runs as a candle custom op with hand-written kernels
/// (`grid_sample_cpu`); elsewhere it falls back to [`sample_bilinear_composite`], which computes
/// the same function from candle ops. Conventions at the borders are documented in
/// `grid_sample_cpu`.
pub fn sample_bilinear(img: &Tensor, pix: &Tensor) -> Result<Tensor> {
    check_inputs(img, pix)?;
    if has_cpu_kernel(img) {
        sample_bilinear_custom(img, pix)
    } else {
        sample_bilinear_composite(img, pix)
    }
}

/// The custom-op path of [`sample_bilinear`], always (CPU, f32/f64 only; other devices or dtypes
/// are an error). Exposed for tests and benchmarks that compare it with the composite.
pub fn sample_bilinear_custom(img: &Tensor, pix: &Tensor) -> Result<Tensor> {
    check_inputs(img, pix)?;
    img.contiguous()?
        .apply_op2(&pix.contiguous()?, BilinearBorderSample)
}

/// Shape, dtype and device checks shared by both paths.
pub(crate) fn check_inputs(img: &Tensor, pix: &Tensor) -> Result<()> {
    let (b, _, h, w) = match img.dims() {
        &[b, c, h, w] => (b, c, h, w),
        got => Err(OpsError::Shape {
            op: OP,
            what: "image",
            got: got.to_vec(),
            expected: "[B, C, H, W]".into(),
        })?,
    };
    match pix.dims() {
        &[pb, _, _, 2] if pb == b => {}
        got => Err(OpsError::Shape {
            op: OP,
            what: "pixel coordinates",
            got: got.to_vec(),
            expected: format!("[{b}, Ho, Wo, 2] (batch of the image, (u, v) last)"),
        })?,
    }
    if h == 0 || w == 0 {
        Err(OpsError::Size {
            op: OP,
            detail: format!("cannot sample an empty image of {h}x{w} pixels"),
        })?
    }
    if img.dtype() != pix.dtype() {
        Err(OpsError::Mismatch {
            op: OP,
            detail: format!(
                "image is {:?} but coordinates are {:?}; convert one",
                img.dtype(),
                pix.dtype()
            ),
        })?
    }
    if !img.device().same_device(pix.device()) {
        Err(OpsError::Mismatch {
            op: OP,
            detail: "image and coordinates are on different devices".into(),
        })?
    }
    Ok(())
}

/// The candle custom op; both arguments are contiguous (ensured by `sample_bilinear_custom`).
struct BilinearBorderSample;

fn dims_of(img: &Layout, pix: &Layout) -> Dims {
    let (b, c, h, w) = img
        .shape()
        .dims4()
        .expect("checked by sample_bilinear_custom");
    let (_, ho, wo, _) = pix
        .shape()
        .dims4()
        .expect("checked by sample_bilinear_custom");
    Dims { b, c, h, w, ho, wo }
}

impl CustomOp2 for BilinearBorderSample {
    fn name(&self) -> &'static str {
        "sample-bilinear-border"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = dims_of(l1, l2);
        let shape = Shape::from((d.b, d.c, d.ho, d.wo));
        let out = match (s1, s2) {
            (CpuStorage::F32(img), CpuStorage::F32(pix)) => CpuStorage::F32(
                grid_sample_cpu::forward(contiguous(OP, img, l1)?, contiguous(OP, pix, l2)?, d),
            ),
            (CpuStorage::F64(img), CpuStorage::F64(pix)) => CpuStorage::F64(
                grid_sample_cpu::forward(contiguous(OP, img, l1)?, contiguous(OP, pix, l2)?, d),
            ),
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
        img: &Tensor,
        pix: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (need_img, need_pix) = (img.track_op(), pix.track_op());
        if !(need_img || need_pix) {
            return Ok((None, None));
        }
        let grad = grad.contiguous()?;
        match img.dtype() {
            DType::F32 => backward::<f32>(img, pix, &grad, need_img, need_pix),
            DType::F64 => backward::<f64>(img, pix, &grad, need_img, need_pix),
            dtype => Err(unsupported(OP, dtype)),
        }
    }
}

fn backward<T: Real>(
    img: &Tensor,
    pix: &Tensor,
    grad: &Tensor,
    need_img: bool,
    need_pix: bool,
) -> Result<(Option<Tensor>, Option<Tensor>)> {
    let d = dims_of(img.layout(), pix.layout());
    let (pix_storage, pix_layout) = pix.storage_and_layout();
    let (grad_storage, grad_layout) = grad.storage_and_layout();
    let p = cpu_slice::<T>(OP, &pix_storage, pix_layout)?;
    let g = cpu_slice::<T>(OP, &grad_storage, grad_layout)?;
    let grad_img = if need_img {
        let v = grid_sample_cpu::grad_image(p, g, d);
        Some(Tensor::from_vec(v, img.shape(), img.device())?)
    } else {
        None
    };
    let grad_pix = if need_pix {
        let (img_storage, img_layout) = img.storage_and_layout();
        let i = cpu_slice::<T>(OP, &img_storage, img_layout)?;
        let v = grid_sample_cpu::grad_coords(i, p, g, d);
        Some(Tensor::from_vec(v, pix.shape(), pix.device())?)
    } else {
        None
    };
    Ok((grad_img, grad_pix))
}
