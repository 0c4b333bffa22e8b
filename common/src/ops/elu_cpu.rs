//! ELU(α = 1) in place on the CPU, the activation fused into the convolutions: `expm1` of the
//! non-positive values, eight at a time with AVX2 + FMA in f32 (libm's scalar `expm1` took about
//! half of a full-resolution decoder layer's forward), one at a time otherwise.
//!
//! The vector `expm1(x)` for `x ≤ 0`: `x = n·ln 2 + r` with `|r| ≤ ln 2 / 2` (Cody–Waite, two
//! parts of ln 2), `expm1(r)` from its Taylor series to `r⁸/8!` (truncation below 1e-9 relative), and
//! `expm1(x) = 2ⁿ·expm1(r) + (2ⁿ − 1)`, exact for `n = 0` and without cancellation otherwise, so
//! the result is accurate to a few ulp near 0 as well as towards −1.

use super::cpu_kernel::{has_avx2_fma, Real};

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m256, _mm256_add_epi32, _mm256_blendv_ps, _mm256_castsi256_ps, _mm256_cmp_ps,
    _mm256_cvtps_epi32, _mm256_fmadd_ps, _mm256_fnmadd_ps, _mm256_loadu_ps, _mm256_max_ps,
    _mm256_min_ps, _mm256_mul_ps, _mm256_round_ps, _mm256_set1_epi32, _mm256_set1_ps,
    _mm256_slli_epi32, _mm256_storeu_ps, _mm256_sub_ps, _CMP_LE_OQ, _MM_FROUND_NO_EXC,
    _MM_FROUND_TO_NEAREST_INT,
};

/// ELU(α = 1) of every element, in place: `x` for `x > 0`, `exp(x) − 1` otherwise (NaN stays NaN).
pub(crate) fn elu_in_place<T: Real>(v: &mut [T]) {
    if let Some(v) = T::as_f32_mut(v) {
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked above), all `elu_f32_avx2` needs.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                elu_f32_avx2(v)
            };
            return;
        }
    }
    for v in v {
        if *v <= T::ZERO {
            *v = v.exp_m1();
        }
    }
}

/// [`elu_in_place`] on f32 with AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn elu_f32_avx2(v: &mut [f32]) {
    let (chunks, tail) = v.as_chunks_mut::<8>();
    for chunk in chunks {
        // SAFETY: `chunk` holds the 8 floats read.
        let x = unsafe { _mm256_loadu_ps(chunk.as_ptr()) };
        let neg = _mm256_cmp_ps::<_CMP_LE_OQ>(x, _mm256_set1_ps(0.0));
        let y = _mm256_blendv_ps(x, expm1_nonpositive(x), neg);
        // SAFETY: `chunk` holds the 8 floats written.
        unsafe { _mm256_storeu_ps(chunk.as_mut_ptr(), y) };
    }
    for v in tail {
        if *v <= 0.0 {
            *v = v.exp_m1();
        }
    }
}

/// `exp(x) − 1` of each lane for `x ≤ 0` (lanes above 0 give `expm1(0)`, below −87 about −1).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn expm1_nonpositive(x: __m256) -> __m256 {
    const LN2_HI: f32 = 0.693_359_4; // 0.693359375: 9 significant bits, n·LN2_HI is exact
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1/k! for k = 8 down to 2.
    const INV_FACT: [f32; 7] = [
        2.480_158_7e-5,
        1.984_127e-4,
        1.388_888_9e-3,
        8.333_333e-3,
        4.166_666_8e-2,
        0.166_666_67,
        0.5,
    ];
    let x = _mm256_max_ps(_mm256_min_ps(x, _mm256_set1_ps(0.0)), _mm256_set1_ps(-87.0));
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(std::f32::consts::LOG2_E),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
    // (expm1(r) − r) / r² = 1/2! + r/3! + … + r⁶/8!, by Horner.
    let mut p = _mm256_set1_ps(INV_FACT[0]);
    for &c in &INV_FACT[1..] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let em1_r = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), r);
    // 2ⁿ from the exponent bits (n in −126..=0: a normal float).
    let n_int = _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127));
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(n_int));
    _mm256_fmadd_ps(scale, em1_r, _mm256_sub_ps(scale, _mm256_set1_ps(1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector ELU is within 2 ulp of the correctly rounded `expm1` (from f64) for tiny, small,
    /// moderate and very negative inputs, leaves the positive ones and NaN alone, and gives −1 for
    /// −∞; odd lengths take the scalar tail.
    #[test]
    fn elu_matches_expm1_to_two_ulp() {
        let mut xs: Vec<f32> = vec![0.0, -0.0, 1.5, 3e-8, f32::NEG_INFINITY, -200.0, -87.5];
        for e in -40..=2 {
            for m in [1.0f32, 1.37, 2.9, 5.5, 7.77] {
                xs.push(-m * 10f32.powi(e));
            }
        }
        xs.extend((0..4000).map(|i| -(i as f32) * 0.0231));
        xs.push(-0.1); // odd length: a scalar tail
        let mut ys = xs.clone();
        ys.push(f32::NAN);
        elu_in_place(&mut ys);
        assert!(ys.pop().is_some_and(f32::is_nan), "ELU(NaN) is NaN");
        for (&x, &y) in xs.iter().zip(&ys) {
            let want = if x > 0.0 {
                x
            } else {
                (x as f64).exp_m1() as f32
            };
            let ulp = want.abs().max(f32::MIN_POSITIVE) * f32::EPSILON;
            assert!(
                (y - want).abs() <= 2.0 * ulp,
                "ELU({x:e}) = {y:e}, expm1 gives {want:e}"
            );
        }
    }
}
