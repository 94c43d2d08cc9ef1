//! The inner loops of the training ops, each compiled for AVX-512, AVX2 and baseline x86-64
//! and picked at run time (the crate is built for baseline x86-64), with the activation
//! matched once per slice.

#[cfg(target_arch = "x86_64")]
use super::avx2;
use crate::nn::{act_kind::ActKind, fused};
use std::mem::MaybeUninit;

/// Defines `pub fn $name` that runs `$body` compiled with the widest vector unit present.
macro_rules! wide {
    ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn inner($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                /// # Safety
                /// The CPU must have AVX-512F.
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                /// # Safety
                /// The CPU must have AVX2 and FMA.
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has AVX2 and FMA, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            inner($($arg),*)
        }
    };
}

/// `$avx2` (the SiLU and Mish kernels of [`avx2`] on the leading values) where the CPU runs
/// it, else `$none`: what it did, the rest left to the auto-vectorised kernel.
macro_rules! lead {
    ($avx2:expr, $none:expr) => {{
        #[cfg(target_arch = "x86_64")]
        let done = if avx2::available() {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            unsafe { $avx2 }
        } else {
            $none
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = $none;
        done
    }};
}

/// Lanes of the reductions: partial sums in 16 f32 accumulators vectorise (a single
/// running sum would be a serial chain), then meet in f64.
const LANES: usize = 16;

#[inline(always)]
fn reduce(v: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    let mut acc = [0.0f32; LANES];
    let mut chunks = v.chunks_exact(LANES);
    for chunk in &mut chunks {
        for (a, &x) in acc.iter_mut().zip(chunk) {
            *a += f(x);
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|&x| f(x) as f64).sum();
    acc.iter().map(|&a| a as f64).sum::<f64>() + tail
}

/// `(sum f(a, b).0, sum f(a, b).1)` over two equal-length slices, vectorised as [`reduce`].
#[inline(always)]
fn reduce2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> (f32, f32)) -> (f64, f64) {
    let (mut s, mut t) = ([0.0f32; LANES], [0.0f32; LANES]);
    let (mut ca, mut cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    for (xa, xb) in (&mut ca).zip(&mut cb) {
        for l in 0..LANES {
            let (u, v) = f(xa[l], xb[l]);
            s[l] += u;
            t[l] += v;
        }
    }
    let (mut s64, mut t64) = (0.0f64, 0.0f64);
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        let (u, v) = f(x, y);
        s64 += u as f64;
        t64 += v as f64;
    }
    let total = |acc: [f32; LANES]| acc.iter().map(|&a| a as f64).sum::<f64>();
    (total(s) + s64, total(t) + t64)
}

wide! {
    /// `sum v`.
    fn sum(v: &[f32]) -> f64 {
        reduce(v, |x| x)
    }
}

wide! {
    /// `sum (v - mean)^2`.
    fn sum_sq_dev(v: &[f32], mean: f32) -> f64 {
        reduce(v, |x| (x - mean) * (x - mean))
    }
}

/// Matches the activation once, then runs `$body` with `$f` (value) and `$df`
/// (derivative) bound to its scalar functions, so each arm's loop vectorises.
macro_rules! each_act {
    ($act:expr, |$f:ident, $df:ident| $body:expr) => {
        match $act {
            ActKind::Mish => {
                let ($f, $df) = (fused::mish, mish_grad);
                $body
            }
            ActKind::Silu => {
                let ($f, $df) = (fused::silu, silu_grad);
                $body
            }
            ActKind::Leaky => {
                let ($f, $df) = (leaky, leaky_grad);
                $body
            }
            ActKind::Relu => {
                let ($f, $df) = (relu, relu_grad);
                $body
            }
            ActKind::Relu6 => {
                let ($f, $df) = (relu6, relu6_grad);
                $body
            }
            ActKind::HardSwish => {
                let ($f, $df) = (hard_swish, hard_swish_grad);
                $body
            }
            ActKind::Identity => {
                let ($f, $df) = (identity, identity_grad);
                $body
            }
        }
    };
}

/// `out = act(x * scale + shift)`, every value of `out` written.
pub fn act_affine(act: ActKind, x: &[f32], out: &mut [MaybeUninit<f32>], scale: f32, shift: f32) {
    let done = lead!(avx2::act_affine(act, x, out, scale, shift), 0);
    act_affine_wide(act, &x[done..], &mut out[done..], scale, shift)
}

wide! {
    /// [`act_affine`] auto-vectorised.
    fn act_affine_wide(act: ActKind, x: &[f32], out: &mut [MaybeUninit<f32>], scale: f32, shift: f32) {
        assert_eq!(x.len(), out.len());
        each_act!(act, |f, _df| {
            for (o, &v) in out.iter_mut().zip(x) {
                o.write(f(v * scale + shift));
            }
        })
    }
}

/// `io = io * act'(x)`: dy in, dx out.
pub fn act_grad(act: ActKind, x: &[f32], io: &mut [f32]) {
    let done = lead!(avx2::act_grad(act, x, io), 0);
    act_grad_wide(act, &x[done..], &mut io[done..])
}

wide! {
    /// [`act_grad`] auto-vectorised.
    fn act_grad_wide(act: ActKind, x: &[f32], io: &mut [f32]) {
        each_act!(act, |_f, df| {
            for (d, &v) in io.iter_mut().zip(x) {
                *d *= df(v);
            }
        })
    }
}

/// `(sum g, sum g (x - mean))` with `g = dy * act'(x * scale + shift)`.
pub fn grad_sums(
    act: ActKind,
    x: &[f32],
    dy: &[f32],
    scale: f32,
    shift: f32,
    mean: f32,
) -> (f64, f64) {
    let (done, g, gx) = lead!(
        avx2::grad_sums(act, x, dy, scale, shift, mean),
        (0, 0.0, 0.0)
    );
    let (tg, tgx) = grad_sums_wide(act, &x[done..], &dy[done..], scale, shift, mean);
    (g + tg, gx + tgx)
}

wide! {
    /// [`grad_sums`] auto-vectorised.
    fn grad_sums_wide(act: ActKind, x: &[f32], dy: &[f32], scale: f32, shift: f32, mean: f32) -> (f64, f64) {
        each_act!(act, |_f, df| {
            reduce2(x, dy, |v, d| {
                let g = d * df(v * scale + shift);
                (g, g * (v - mean))
            })
        })
    }
}

/// The per-channel constants of the input gradient of BN + act.
#[derive(Clone, Copy)]
pub struct BnGrad<'a> {
    pub x: &'a [f32],
    pub scale: f32,
    pub shift: f32,
    pub mean: f32,
    pub istd: f32,
    /// `sum g / m`.
    pub mean_g: f32,
    /// `sum g xhat / m`.
    pub mean_gx: f32,
}

/// `io = gamma istd (g - mean_g - xhat mean_gx)` (`gamma istd` being `scale`), with
/// `g = dy act'(z)`: dy in, dx out.
pub fn bn_input_grad(act: ActKind, k: BnGrad<'_>, io: &mut [f32]) {
    let done = lead!(avx2::bn_input_grad(act, &k, io), 0);
    let rest = BnGrad {
        x: &k.x[done..],
        ..k
    };
    bn_input_grad_wide(act, rest, &mut io[done..])
}

wide! {
    /// [`bn_input_grad`] auto-vectorised.
    fn bn_input_grad_wide(act: ActKind, k: BnGrad<'_>, io: &mut [f32]) {
        let BnGrad { x, scale, shift, mean, istd, mean_g, mean_gx } = k;
        each_act!(act, |_f, df| {
            for (d, &v) in io.iter_mut().zip(x) {
                let g = *d * df(v * scale + shift);
                let xhat = (v - mean) * istd;
                *d = scale * (g - mean_g - xhat * mean_gx);
            }
        })
    }
}

/// Mish' in the closed form of [`fused::mish`]: with `e = e^z`, `n = e (e + 2)`,
/// `t = tanh(softplus z) = n / (n + 2)` and `sigmoid z = e / (1 + e)`,
/// `d/dz z t = t + z sigmoid(z) (1 - t^2)`. `z` is clamped at 20 inside `e` as in the forward.
#[inline(always)]
fn mish_grad(z: f32) -> f32 {
    let e = fused::exp(z.min(20.0));
    let n = e * (e + 2.0);
    let t = n / (n + 2.0);
    t + z * (e / (1.0 + e)) * (1.0 - t * t)
}

/// SiLU' `s (1 + z (1 - s))`, `s = sigmoid z`.
#[inline(always)]
fn silu_grad(z: f32) -> f32 {
    let s = 1.0 / (1.0 + fused::exp(-z));
    s * (1.0 + z * (1.0 - s))
}

#[inline(always)]
fn leaky(z: f32) -> f32 {
    if z > 0.0 { z } else { 0.1 * z }
}

#[inline(always)]
fn leaky_grad(z: f32) -> f32 {
    if z > 0.0 { 1.0 } else { 0.1 }
}

#[inline(always)]
fn relu(z: f32) -> f32 {
    z.max(0.0)
}

#[inline(always)]
fn relu_grad(z: f32) -> f32 {
    if z > 0.0 { 1.0 } else { 0.0 }
}

#[inline(always)]
fn relu6(z: f32) -> f32 {
    z.clamp(0.0, 6.0)
}

#[inline(always)]
fn relu6_grad(z: f32) -> f32 {
    if z > 0.0 && z < 6.0 { 1.0 } else { 0.0 }
}

#[inline(always)]
fn hard_swish(z: f32) -> f32 {
    z * (z / 6.0 + 0.5).clamp(0.0, 1.0)
}

/// `d/dz z clamp(z / 6 + 1/2, 0, 1)`: 0 below -3, 1 above 3, `z / 3 + 1/2` between.
#[inline(always)]
fn hard_swish_grad(z: f32) -> f32 {
    if z < -3.0 {
        0.0
    } else if z > 3.0 {
        1.0
    } else {
        z / 3.0 + 0.5
    }
}

#[inline(always)]
fn identity(z: f32) -> f32 {
    z
}

#[inline(always)]
fn identity_grad(_: f32) -> f32 {
    1.0
}
