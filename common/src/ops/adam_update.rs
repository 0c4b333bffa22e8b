//! Adam's update of one parameter as in-place passes over its data on the CPU: the first moment,
//! the second moment, then the parameter, each one pass that writes its tensor's own storage.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, InplaceOp2, InplaceOp3, Layout, Result, Tensor};
use rayon::prelude::*;

use super::cpu_kernel::{contiguous, contiguous_mut, has_cpu_kernel, unsupported, Real};
use super::OpsError;

/// Below this many elements a pass runs on the calling thread.
const PAR_MIN: usize = 1 << 15;
/// Elements per rayon task.
const CHUNK: usize = 1 << 14;

/// The step's constants: decay rates, ε, and the bias corrections folded into the learning rate.
///
/// The same arithmetic, in the same order and in the tensor's dtype, as the candle-op composite in
/// `optim::Adam` (`m·β1 + g·(1−β1)`, `v·β2 + g²·(1−β2)`, `p − m/(√v·(1/√bc2) + ε)·(lr/bc1)`), which
/// takes ~10 ops and as many full-size allocations per parameter.
#[derive(Clone, Copy, Debug)]
pub struct AdamCoefficients {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// `lr / (1 − β1ᵗ)`.
    pub step_size: f64,
    /// `1 / √(1 − β2ᵗ)`.
    pub inv_sqrt_bc2: f64,
}

/// Whether [`adam_update_in_place`] takes these tensors: CPU, one float dtype (f32 or f64), one
/// shape, all contiguous.
pub fn adam_in_place_available(p: &Tensor, m: &Tensor, v: &Tensor, g: &Tensor) -> bool {
    let all = [p, m, v, g];
    all.iter().all(|t| {
        has_cpu_kernel(t) && t.dtype() == p.dtype() && t.shape() == p.shape() && t.is_contiguous()
    })
}

/// Update `m`, `v` and `p` in place from the gradient `g` (see the module doc for the formula).
/// The tensors must pass [`adam_in_place_available`]; `m` and `v` must own their storage (not
/// share it with another tensor the caller still reads).
pub fn adam_update_in_place(
    p: &Tensor,
    m: &Tensor,
    v: &Tensor,
    g: &Tensor,
    c: &AdamCoefficients,
) -> Result<()> {
    if !adam_in_place_available(p, m, v, g) {
        Err(OpsError::Mismatch {
            op: "adam_update",
            detail: format!(
                "parameter {:?} {:?}, moments {:?} {:?} / {:?} {:?}, gradient {:?} {:?}: the in-place \
                 update needs contiguous CPU f32/f64 tensors of one shape and dtype",
                p.shape(),
                p.dtype(),
                m.shape(),
                m.dtype(),
                v.shape(),
                v.dtype(),
                g.shape(),
                g.dtype()
            ),
        })?
    }
    m.inplace_op2(
        g,
        &MomentUpdate {
            decay: c.beta1,
            squared: false,
        },
    )?;
    v.inplace_op2(
        g,
        &MomentUpdate {
            decay: c.beta2,
            squared: true,
        },
    )?;
    p.inplace_op3(m, v, &ParamUpdate(*c))
}

/// `x ← x·decay + h·(1 − decay)` with `h = g` or `g²`.
struct MomentUpdate {
    decay: f64,
    squared: bool,
}

fn moment_pass<T: Real>(x: &mut [T], g: &[T], decay: T, keep: T, squared: bool) {
    let run = |x: &mut [T], g: &[T]| {
        if squared {
            for (x, &g) in x.iter_mut().zip(g) {
                *x = *x * decay + g * g * keep;
            }
        } else {
            for (x, &g) in x.iter_mut().zip(g) {
                *x = *x * decay + g * keep;
            }
        }
    };
    if x.len() < PAR_MIN {
        run(x, g);
    } else {
        x.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .for_each(|(x, g)| run(x, g));
    }
}

fn moment_typed<T: Real>(
    op: &MomentUpdate,
    x: &mut [T],
    xl: &Layout,
    g: &[T],
    gl: &Layout,
) -> Result<()> {
    let x = contiguous_mut("adam_update", x, xl)?;
    let g = contiguous("adam_update", g, gl)?;
    if x.len() != g.len() {
        Err(OpsError::Mismatch {
            op: "adam_update",
            detail: format!("moment of {} elements, gradient of {}", x.len(), g.len()),
        })?
    }
    let decay = T::from_f64(op.decay);
    let keep = T::from_f64(1.0 - op.decay);
    moment_pass(x, g, decay, keep, op.squared);
    Ok(())
}

impl InplaceOp2 for MomentUpdate {
    fn name(&self) -> &'static str {
        "adam-moment"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(g)) => moment_typed(self, x, l1, g, l2),
            (CpuStorage::F64(x), CpuStorage::F64(g)) => moment_typed(self, x, l1, g, l2),
            (s1, _) => Err(unsupported("adam_update", s1.dtype())),
        }
    }
}

/// `p ← p − m / (√v·(1/√bc2) + ε) · (lr/bc1)`.
struct ParamUpdate(AdamCoefficients);

fn param_typed<T: Real>(
    c: &AdamCoefficients,
    p: &mut [T],
    pl: &Layout,
    m: &[T],
    ml: &Layout,
    v: &[T],
    vl: &Layout,
) -> Result<()> {
    let p = contiguous_mut("adam_update", p, pl)?;
    let m = contiguous("adam_update", m, ml)?;
    let v = contiguous("adam_update", v, vl)?;
    if p.len() != m.len() || p.len() != v.len() {
        Err(OpsError::Mismatch {
            op: "adam_update",
            detail: format!(
                "parameter of {} elements, moments of {} and {}",
                p.len(),
                m.len(),
                v.len()
            ),
        })?
    }
    let step = T::from_f64(c.step_size);
    let inv = T::from_f64(c.inv_sqrt_bc2);
    let eps = T::from_f64(c.eps);
    let run = |p: &mut [T], m: &[T], v: &[T]| {
        for ((p, &m), &v) in p.iter_mut().zip(m).zip(v) {
            let denom = v.sqrt() * inv + eps;
            *p -= (m / denom) * step;
        }
    };
    if p.len() < PAR_MIN {
        run(p, m, v);
    } else {
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks(CHUNK))
            .zip(v.par_chunks(CHUNK))
            .for_each(|((p, m), v)| run(p, m, v));
    }
    Ok(())
}

impl InplaceOp3 for ParamUpdate {
    fn name(&self) -> &'static str {
        "adam-param"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<()> {
        match (s1, s2, s3) {
            (CpuStorage::F32(p), CpuStorage::F32(m), CpuStorage::F32(v)) => {
                param_typed(&self.0, p, l1, m, l2, v, l3)
            }
            (CpuStorage::F64(p), CpuStorage::F64(m), CpuStorage::F64(v)) => {
                param_typed(&self.0, p, l1, m, l2, v, l3)
            }
            (s1, _, _) => Err(unsupported("adam_update", s1.dtype())),
        }
    }
}
