//! SiLU and Mish after the BN affine, eight values at a time in AVX2 + FMA intrinsics.
//!
//! Why: auto-vectorised, [`super::exp`]'s polynomial compiles to separate multiplies and adds
//! (Rust does not contract `a * b + c` into an FMA); with the activations this made the fused
//! pass 12 % of ca-yolov7-n's inference. Here the polynomial is Horner in FMAs. `1 / d` stays a
//! division: `rcp` refined by one Newton step measured no faster in the training step, and its
//! last-bit bias sent one seed of `crates/train/tests/learns.rs` into a bad basin (val mAP50
//! 0.04 against 0.42 with the division; session 15).

use std::arch::x86_64::*;

use super::{EXP_TAYLOR, LN2_HI, LN2_LO, ROUND};

/// `e^x` as [`super::exp`], with its constants: `x = k ln2 + r`, a degree-6 polynomial in `r`,
/// `2^k` in the exponent bits.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8(x: __m256) -> __m256 {
    let x = _mm256_min_ps(
        _mm256_max_ps(x, _mm256_set1_ps(-87.0)),
        _mm256_set1_ps(88.0),
    );
    let shifted = _mm256_fmadd_ps(
        x,
        _mm256_set1_ps(std::f32::consts::LOG2_E),
        _mm256_set1_ps(ROUND),
    );
    let k = _mm256_sub_ps(shifted, _mm256_set1_ps(ROUND));
    let k_int = _mm256_sub_epi32(
        _mm256_castps_si256(shifted),
        _mm256_set1_epi32(ROUND.to_bits() as i32),
    );
    let r = _mm256_fnmadd_ps(k, _mm256_set1_ps(LN2_HI), x);
    let r = _mm256_fnmadd_ps(k, _mm256_set1_ps(LN2_LO), r);
    let mut p = _mm256_set1_ps(EXP_TAYLOR[0]);
    for &c in &EXP_TAYLOR[1..] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let two_k = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        k_int,
        _mm256_set1_epi32(127),
    )));
    _mm256_mul_ps(p, two_k)
}

/// `1 / d`, correctly rounded.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn recip8(d: __m256) -> __m256 {
    _mm256_div_ps(_mm256_set1_ps(1.0), d)
}

/// `1 / (1 + e^-x)`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn sigmoid8(x: __m256) -> __m256 {
    let e = exp8(_mm256_sub_ps(_mm256_setzero_ps(), x));
    recip8(_mm256_add_ps(e, _mm256_set1_ps(1.0)))
}

/// `x / (1 + e^-x)`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn silu8(x: __m256) -> __m256 {
    _mm256_mul_ps(x, sigmoid8(x))
}

/// `x n / (n + 2)`, `n = e^x (e^x + 2)`, `e^x` clamped at `e^20` as in [`super::mish`].
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn mish8(x: __m256) -> __m256 {
    let e = exp8(_mm256_min_ps(x, _mm256_set1_ps(20.0)));
    let n = _mm256_mul_ps(e, _mm256_add_ps(e, _mm256_set1_ps(2.0)));
    _mm256_mul_ps(
        _mm256_mul_ps(x, n),
        recip8(_mm256_add_ps(n, _mm256_set1_ps(2.0))),
    )
}

/// SiLU' `s (1 + z (1 - s))`, `s = sigmoid z`, as `fused_train`'s scalar `silu_grad`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn silu_grad8(z: __m256) -> __m256 {
    let one = _mm256_set1_ps(1.0);
    let s = sigmoid8(z);
    _mm256_mul_ps(s, _mm256_fmadd_ps(z, _mm256_sub_ps(one, s), one))
}

/// Mish' `t + z sigmoid(z) (1 - t^2)`, `t = n / (n + 2)`, as `fused_train`'s scalar
/// `mish_grad` (`e^z` clamped at `e^20`).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn mish_grad8(z: __m256) -> __m256 {
    let (one, two) = (_mm256_set1_ps(1.0), _mm256_set1_ps(2.0));
    let e = exp8(_mm256_min_ps(z, _mm256_set1_ps(20.0)));
    let n = _mm256_mul_ps(e, _mm256_add_ps(e, two));
    let t = _mm256_mul_ps(n, recip8(_mm256_add_ps(n, two)));
    let sig = _mm256_mul_ps(e, recip8(_mm256_add_ps(e, one)));
    let one_minus_t2 = _mm256_fnmadd_ps(t, t, one);
    _mm256_fmadd_ps(_mm256_mul_ps(z, sig), one_minus_t2, t)
}

/// `v = $f(v * scale + shift)` over the leading multiple of 8 values; returns how many.
macro_rules! map8 {
    ($v:expr, $scale:expr, $shift:expr, $f:ident) => {{
        let (s, t) = (_mm256_set1_ps($scale), _mm256_set1_ps($shift));
        let done = $v.len() / 8 * 8;
        for chunk in $v[..done].chunks_exact_mut(8) {
            // SAFETY: the chunk holds 8 values.
            let x = unsafe { _mm256_loadu_ps(chunk.as_ptr()) };
            let y = $f(_mm256_fmadd_ps(x, s, t));
            // SAFETY: as above.
            unsafe { _mm256_storeu_ps(chunk.as_mut_ptr(), y) };
        }
        done
    }};
}

/// SiLU of the BN affine over the leading multiple of 8 values of `v`; returns how many.
#[target_feature(enable = "avx2,fma")]
pub(super) fn silu(v: &mut [f32], scale: f32, shift: f32) -> usize {
    map8!(v, scale, shift, silu8)
}

/// Mish of the BN affine over the leading multiple of 8 values of `v`; returns how many.
#[target_feature(enable = "avx2,fma")]
pub(super) fn mish(v: &mut [f32], scale: f32, shift: f32) -> usize {
    map8!(v, scale, shift, mish8)
}
