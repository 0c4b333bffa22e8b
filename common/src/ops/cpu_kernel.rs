//! What the hand-written CPU kernels of the custom ops share: the float types they run on and
//! access to a contiguous CPU tensor's data.

use super::OpsError;
use candle_core::{DType, Layout, Result, Storage, Tensor, WithDType};
use std::ops::{Add, AddAssign, Div, Mul, Sub, SubAssign};

/// The float types the kernels run on (f32, f64); `WithDType::from_f64` converts constants.
pub(crate) trait Real:
    WithDType
    + Copy
    + Send
    + Sync
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + AddAssign
    + SubAssign
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    fn from_usize(n: usize) -> Self;
    /// `floor(self)` as an index for `self >= 0` (a truncating cast, which unlike `floor` needs
    /// no libm call); NaN gives 0 (Rust's saturating float-to-int cast).
    fn floor_index_nonneg(self) -> isize;
    /// `exp(self) − 1`, accurate near 0.
    fn exp_m1(self) -> Self;
    fn sqrt(self) -> Self;
    /// The slice as `f32`, if `Self` is `f32` (for the kernels written for f32 only).
    fn as_f32(s: &[Self]) -> Option<&[f32]>;
    /// The mutable slice as `f32`, if `Self` is `f32`.
    fn as_f32_mut(s: &mut [Self]) -> Option<&mut [f32]>;
    /// The vector as `Vec<Self>`, if `Self` is `f32`.
    fn from_f32_vec(v: Vec<f32>) -> Option<Vec<Self>>;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn from_usize(n: usize) -> Self {
        n as f32
    }
    fn floor_index_nonneg(self) -> isize {
        self as isize
    }
    fn exp_m1(self) -> Self {
        self.exp_m1()
    }
    fn sqrt(self) -> Self {
        self.sqrt()
    }
    fn as_f32(s: &[f32]) -> Option<&[f32]> {
        Some(s)
    }
    fn as_f32_mut(s: &mut [f32]) -> Option<&mut [f32]> {
        Some(s)
    }
    fn from_f32_vec(v: Vec<f32>) -> Option<Vec<f32>> {
        Some(v)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn from_usize(n: usize) -> Self {
        n as f64
    }
    fn floor_index_nonneg(self) -> isize {
        self as isize
    }
    fn exp_m1(self) -> Self {
        self.exp_m1()
    }
    fn sqrt(self) -> Self {
        self.sqrt()
    }
    fn as_f32(_: &[f64]) -> Option<&[f32]> {
        None
    }
    fn as_f32_mut(_: &mut [f64]) -> Option<&mut [f32]> {
        None
    }
    fn from_f32_vec(_: Vec<f32>) -> Option<Vec<f64>> {
        None
    }
}

/// A fused op's intermediate result, kept in the op for its backward instead of as a node of
/// candle's graph (which would give it a zero tensor and an add in `backward`).
pub(crate) enum KeptData {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// Whether this CPU has AVX2 and FMA, which the vectorised f32 kernels need (x86-64 only).
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether a tensor can go through the CPU kernels (CPU device, f32 or f64).
pub(crate) fn has_cpu_kernel(t: &Tensor) -> bool {
    t.device().is_cpu() && matches!(t.dtype(), DType::F32 | DType::F64)
}

/// The error for a dtype the kernels do not take.
pub(crate) fn unsupported(op: &'static str, dtype: DType) -> candle_core::Error {
    OpsError::DType {
        op,
        dtype,
        supported: "the CPU kernel takes f32 or f64 (the public op falls back to candle ops)",
    }
    .into()
}

/// The part of `data` a contiguous layout covers.
pub(crate) fn contiguous<'a, T>(
    op: &'static str,
    data: &'a [T],
    layout: &Layout,
) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => Err(OpsError::Mismatch {
            op,
            detail: "internal: custom op got a non-contiguous tensor".into(),
        })?,
    }
}

/// The part of `data` a contiguous layout covers, for a kernel that writes it in place.
pub(crate) fn contiguous_mut<'a, T>(
    op: &'static str,
    data: &'a mut [T],
    layout: &Layout,
) -> Result<&'a mut [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&mut data[start..end]),
        None => Err(OpsError::Mismatch {
            op,
            detail: "internal: in-place op got a non-contiguous tensor".into(),
        })?,
    }
}

/// The data of a contiguous CPU tensor's storage as `&[T]`.
pub(crate) fn cpu_slice<'a, T: WithDType>(
    op: &'static str,
    storage: &'a Storage,
    layout: &Layout,
) -> Result<&'a [T]> {
    match storage {
        Storage::Cpu(cpu) => contiguous(op, cpu.as_slice::<T>()?, layout),
        _ => Err(OpsError::Mismatch {
            op,
            detail: "internal: custom op kernel called on a non-CPU tensor".into(),
        })?,
    }
}
