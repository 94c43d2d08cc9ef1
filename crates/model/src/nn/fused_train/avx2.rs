//! The training kernels of [`super::kernels`] for SiLU and Mish in AVX2 + FMA intrinsics, on
//! the leading multiple of 8 values (the callers do the rest with the scalar kernels).
//!
//! Why: the auto-vectorised kernels multiply and add separately (no FMA contraction) around
//! the activation's `e^x`; the three BN kernels below were 14 % of ca-yolov7-n's training step.
//! The activation functions are [`crate::nn::fused::avx2`]'s.

use std::arch::x86_64::*;
use std::mem::MaybeUninit;

use super::kernels::BnGrad;
use crate::nn::act_kind::ActKind;
use crate::nn::fused::avx2::{mish_grad8, mish8, silu_grad8, silu8};

/// Whether the CPU runs these kernels.
pub fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Runs `$body` with `$f` and `$df` bound to the activation's 8-lane value and derivative, or
/// gives `$none` for an activation without them here.
macro_rules! silu_or_mish {
    ($act:expr, $none:expr, |$f:ident, $df:ident| $body:expr) => {
        match $act {
            ActKind::Silu => {
                let ($f, $df) = (silu8, silu_grad8);
                $body
            }
            ActKind::Mish => {
                let ($f, $df) = (mish8, mish_grad8);
                $body
            }
            _ => $none,
        }
    };
}

/// Loads 8 values at `v[i..]`; the callers keep `i + 8 <= v.len()`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load(v: &[f32], i: usize) -> __m256 {
    assert!(v.len() >= 8 && i <= v.len() - 8);
    // SAFETY: v[i..i + 8] is inside the slice (asserted, without an `i + 8` that could wrap).
    unsafe { _mm256_loadu_ps(v.as_ptr().add(i)) }
}

/// Stores 8 values at `v[i..]`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store(v: &mut [f32], i: usize, x: __m256) {
    assert!(v.len() >= 8 && i <= v.len() - 8);
    // SAFETY: v[i..i + 8] is inside the slice (asserted, without an `i + 8` that could wrap).
    unsafe { _mm256_storeu_ps(v.as_mut_ptr().add(i), x) }
}

/// Writes 8 values at `v[i..]` of a buffer that may be unwritten: through a raw pointer, with
/// no `&mut [f32]` over values that are not yet initialised.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store_uninit(v: &mut [MaybeUninit<f32>], i: usize, x: __m256) {
    assert!(v.len() >= 8 && i <= v.len() - 8);
    // SAFETY: v[i..i + 8] is inside the slice (asserted, as in `store`); `MaybeUninit<f32>`
    // has f32's layout, so the unaligned store writes 8 whole f32 values into its slots and
    // reads nothing.
    unsafe { _mm256_storeu_ps(v.as_mut_ptr().add(i).cast::<f32>(), x) }
}

/// The sum of the 8 lanes, in f64.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lanes_sum(x: __m256) -> f64 {
    let mut a = [0.0f32; 8];
    // SAFETY: `a` holds 8 values.
    unsafe { _mm256_storeu_ps(a.as_mut_ptr(), x) };
    a.iter().map(|&v| v as f64).sum()
}

/// `out = act(x * scale + shift)`; returns how many values were written, the leading ones (0
/// for another activation).
#[target_feature(enable = "avx2,fma")]
pub fn act_affine(
    act: ActKind,
    x: &[f32],
    out: &mut [MaybeUninit<f32>],
    scale: f32,
    shift: f32,
) -> usize {
    assert_eq!(x.len(), out.len());
    let done = x.len() / 8 * 8;
    let (s, t) = (_mm256_set1_ps(scale), _mm256_set1_ps(shift));
    silu_or_mish!(act, 0, |f, _df| {
        for i in (0..done).step_by(8) {
            store_uninit(out, i, f(_mm256_fmadd_ps(load(x, i), s, t)));
        }
        done
    })
}

/// `io = io * act'(x)`; returns how many values were done.
#[target_feature(enable = "avx2,fma")]
pub fn act_grad(act: ActKind, x: &[f32], io: &mut [f32]) -> usize {
    let done = x.len().min(io.len()) / 8 * 8;
    silu_or_mish!(act, 0, |_f, df| {
        for i in (0..done).step_by(8) {
            store(io, i, _mm256_mul_ps(load(io, i), df(load(x, i))));
        }
        done
    })
}

/// `(done, sum g, sum g (x - mean))` over the first `done` values, `g = dy act'(x scale +
/// shift)`; two accumulators a sum as the scalar kernel's 16 lanes.
#[target_feature(enable = "avx2,fma")]
pub fn grad_sums(
    act: ActKind,
    x: &[f32],
    dy: &[f32],
    scale: f32,
    shift: f32,
    mean: f32,
) -> (usize, f64, f64) {
    let done = x.len().min(dy.len()) / 16 * 16;
    let (s, t, m) = (
        _mm256_set1_ps(scale),
        _mm256_set1_ps(shift),
        _mm256_set1_ps(mean),
    );
    silu_or_mish!(act, (0, 0.0, 0.0), |_f, df| {
        let zero = _mm256_setzero_ps();
        let (mut g0, mut g1, mut gx0, mut gx1) = (zero, zero, zero, zero);
        for i in (0..done).step_by(16) {
            let (v0, v1) = (load(x, i), load(x, i + 8));
            let a = _mm256_mul_ps(load(dy, i), df(_mm256_fmadd_ps(v0, s, t)));
            let b = _mm256_mul_ps(load(dy, i + 8), df(_mm256_fmadd_ps(v1, s, t)));
            g0 = _mm256_add_ps(g0, a);
            g1 = _mm256_add_ps(g1, b);
            gx0 = _mm256_fmadd_ps(a, _mm256_sub_ps(v0, m), gx0);
            gx1 = _mm256_fmadd_ps(b, _mm256_sub_ps(v1, m), gx1);
        }
        (
            done,
            lanes_sum(g0) + lanes_sum(g1),
            lanes_sum(gx0) + lanes_sum(gx1),
        )
    })
}

/// `io = scale (g - mean_g - xhat mean_gx)`, `g = dy act'(z)`: dy in, dx out; returns how
/// many values were done.
#[target_feature(enable = "avx2,fma")]
pub fn bn_input_grad(act: ActKind, k: &BnGrad<'_>, io: &mut [f32]) -> usize {
    let done = k.x.len().min(io.len()) / 8 * 8;
    let c = |v: f32| _mm256_set1_ps(v);
    let (s, t, mean, istd) = (c(k.scale), c(k.shift), c(k.mean), c(k.istd));
    let (mean_g, mean_gx) = (c(k.mean_g), c(k.mean_gx));
    silu_or_mish!(act, 0, |_f, df| {
        for i in (0..done).step_by(8) {
            let v = load(k.x, i);
            let g = _mm256_mul_ps(load(io, i), df(_mm256_fmadd_ps(v, s, t)));
            let xhat = _mm256_mul_ps(_mm256_sub_ps(v, mean), istd);
            let inner = _mm256_fnmadd_ps(xhat, mean_gx, _mm256_sub_ps(g, mean_g));
            store(io, i, _mm256_mul_ps(s, inner));
        }
        done
    })
}
