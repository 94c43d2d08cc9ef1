//! The inference fast path of conv + BatchNorm + activation: BN folded into a per-channel
//! scale and shift, applied together with the activation in one in-place pass over the conv
//! output.
//!
//! Why: on Flex every element-wise op is its own single-threaded pass over memory, and BN at
//! inference is four of them (sub, div, mul, add), Mish seven more, each with libm's scalar
//! `exp`. One pass with a vectorisable `exp`, split over the cores, does the same arithmetic.
//! Only for tensors without autodiff (inference, validation): training keeps burn's ops, whose
//! backward it needs, and BN's batch statistics.

use burn::nn::BatchNorm;
use burn::prelude::*;
use burn::tensor::DType;

use super::act_kind::ActKind;

#[cfg(target_arch = "x86_64")]
pub(super) mod avx2;

/// Tensors smaller than this many elements per thread are not split across threads (spawning
/// costs tens of microseconds).
const MIN_PER_THREAD: usize = 1 << 15;

/// True where the fast path applies: f32 data on Flex without autodiff (on a GPU the pass
/// would copy the tensor to the host and back).
pub fn applies<const D: usize>(x: &Tensor<D>) -> bool {
    let device = x.device();
    x.dtype() == DType::F32 && !device.is_autodiff() && device == Device::flex()
}

/// `bn(x) = x * scale + shift` per channel, with BN's running statistics.
pub fn bn_affine(bn: &BatchNorm) -> (Vec<f32>, Vec<f32>) {
    let v = |t: Tensor<1>| t.into_data().try_into_vec_as::<f32>().unwrap();
    let (gamma, beta) = (v(bn.gamma.val()), v(bn.beta.val()));
    let (mean, var) = (v(bn.running_mean.value()), v(bn.running_var.value()));
    affine(&gamma, &beta, &mean, &var, bn.epsilon)
}

/// BN's per-channel `(scale, shift)` from its parameters and running statistics:
/// `scale = gamma / sqrt(var + eps)`, `shift = beta - mean scale`.
pub fn affine(
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    epsilon: f64,
) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = gamma
        .iter()
        .zip(var)
        .map(|(g, v)| g / (v + epsilon as f32).sqrt())
        .collect();
    let shift = beta
        .iter()
        .zip(mean)
        .zip(&scale)
        .map(|((b, m), s)| b - m * s)
        .collect();
    (scale, shift)
}

/// `act(bn(x))` at inference for `x: [B, C, ...]`, in one pass. Callers check [`applies`].
pub fn bn_act<const D: usize>(x: Tensor<D>, bn: &BatchNorm, act: ActKind) -> Tensor<D> {
    let (scale, shift) = bn_affine(bn);
    let plane: usize = x.dims()[2..].iter().product();
    map_in_place(x, plane, &move |c, v: &mut [f32]| {
        apply_wide(act, v, scale[c], shift[c])
    })
}

/// Work unit of [`act`], which has no per-channel parameters: a multiple of any SIMD width.
const ACT_BLOCK: usize = 4096;

/// `act(x)` at inference, in one pass. Callers check [`applies`].
pub fn act<const D: usize>(x: Tensor<D>, act: ActKind) -> Tensor<D> {
    map_in_place(x, ACT_BLOCK, &move |_, v: &mut [f32]| {
        apply_wide(act, v, 1.0, 0.0)
    })
}

/// `v = act(v * scale + shift)` compiled for the widest vector unit the CPU has: the crate is
/// built for baseline x86-64 (4 lanes), AVX2 has 8 and AVX-512 16.
pub(super) fn apply_wide(act: ActKind, v: &mut [f32], scale: f32, shift: f32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { apply_avx512(act, v, scale, shift) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { apply_avx2(act, v, scale, shift) };
        }
    }
    apply(act, v, |x| x * scale + shift)
}

/// [`apply`] compiled for AVX-512.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn apply_avx512(act: ActKind, v: &mut [f32], scale: f32, shift: f32) {
    apply(act, v, |x| x * scale + shift)
}

/// [`apply`] compiled for AVX2, SiLU and Mish in intrinsics.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn apply_avx2(act: ActKind, v: &mut [f32], scale: f32, shift: f32) {
    // SiLU and Mish in intrinsics (the polynomial in FMAs); the tail and the rest
    // auto-vectorised.
    let done = match act {
        ActKind::Silu => avx2::silu(v, scale, shift),
        ActKind::Mish => avx2::mish(v, scale, shift),
        _ => 0,
    };
    apply(act, &mut v[done..], |x| x * scale + shift)
}

/// Runs `f(channel, plane)` over every `[.., plane]` run of the tensor's contiguous data (the
/// buffer is reused when the tensor owns it alone), planes shared out among the threads.
fn map_in_place<const D: usize>(
    x: Tensor<D>,
    plane: usize,
    f: &(dyn Fn(usize, &mut [f32]) + Sync),
) -> Tensor<D> {
    let device = x.device();
    let channels = if D > 1 { x.dims()[1] } else { 1 };
    let mut data = x.into_data();
    let values: &mut [f32] = data
        .as_mut_slice()
        .expect("f32 data (checked by `applies`)");
    let plane = plane.max(1);
    let planes = values.len().div_ceil(plane);
    let threads = threads()
        .min(values.len() / MIN_PER_THREAD)
        .clamp(1, planes.max(1));
    // Whole planes per thread, so a plane's channel is known from its index.
    let per_thread = planes.div_ceil(threads).max(1) * plane;
    let chunks = values.len().div_ceil(per_thread);
    std::thread::scope(|s| {
        for (t, chunk) in values.chunks_mut(per_thread).enumerate() {
            let mut work = move || {
                for (i, p) in chunk.chunks_mut(plane).enumerate() {
                    f((t * per_thread / plane + i) % channels, p);
                }
            };
            // The calling thread takes the last share instead of idling at the join.
            if t + 1 == chunks {
                work();
            } else {
                s.spawn(work);
            }
        }
    });
    Tensor::from_data(data, &device)
}

/// The worker count of the compute pool: `RAYON_NUM_THREADS`, which also sizes the rayon pool
/// Flex runs on, else every available core.
fn threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// `v = act(pre(v))` element-wise; one loop per activation so each one vectorises.
#[inline(always)]
fn apply(act: ActKind, v: &mut [f32], pre: impl Fn(f32) -> f32) {
    match act {
        ActKind::Mish => v.iter_mut().for_each(|x| *x = mish(pre(*x))),
        ActKind::Silu => v.iter_mut().for_each(|x| *x = silu(pre(*x))),
        ActKind::Leaky => v.iter_mut().for_each(|x| {
            let y = pre(*x);
            *x = if y > 0.0 { y } else { 0.1 * y };
        }),
        ActKind::Relu => v.iter_mut().for_each(|x| *x = pre(*x).max(0.0)),
        ActKind::Relu6 => v.iter_mut().for_each(|x| *x = pre(*x).clamp(0.0, 6.0)),
        ActKind::HardSwish => v.iter_mut().for_each(|x| {
            let y = pre(*x);
            *x = y * (y / 6.0 + 0.5).clamp(0.0, 1.0);
        }),
        ActKind::Identity => v.iter_mut().for_each(|x| *x = pre(*x)),
    }
}

/// Mish in the closed form of [`super::act::mish`]: `x n / (n + 2)`, `n = e^x (e^x + 2)`.
#[inline(always)]
pub fn mish(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// SiLU `x / (1 + e^-x)`.
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp(-x))
}

/// Cody-Waite split of ln 2 for [`exp`] (and its AVX2 twin): `LN2_HI` has few significant
/// bits, so `k * LN2_HI` is exact.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// Adding 1.5 * 2^23 rounds to an integer k held in the low mantissa bits (|k| < 2^22), so k is
/// read off as an integer without a float-to-int conversion, which does not vectorise.
const ROUND: f32 = 12_582_912.0;
/// `e^r`'s Taylor coefficients, degree 6 first: Horner's order.
const EXP_TAYLOR: [f32; 7] = [
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
    1.0,
    1.0,
];

/// `e^x` without branches or calls, so loops over it vectorise: `x = k ln2 + r` with
/// `|r| <= ln2 / 2`, `e^r` by its degree-6 Taylor polynomial (relative error below 2e-7 there),
/// `2^k` built in the exponent bits. `x` is clamped to the normal range of f32.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let k_int = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = EXP_TAYLOR[0];
    for &c in &EXP_TAYLOR[1..] {
        p = c + r * p;
    }
    p * f32::from_bits(k_int.wrapping_add(127) << 23)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::ConvBnActConfig;
    use burn::module::{Param, RunningState};
    use burn::tensor::Distribution;

    #[test]
    fn exp_is_accurate_over_the_range() {
        let mut worst = 0.0f64;
        // Below about -87 e^x is subnormal in f32 and keeps fewer bits anyway.
        for i in -86_000..88_000 {
            let x = i as f32 * 1e-3;
            let want = (x as f64).exp();
            worst = worst.max(((exp(x) as f64 - want) / want).abs());
        }
        assert!(worst < 5e-7, "relative error {worst}");
        assert!((0.0..1e-37).contains(&exp(-1000.0)));
        assert!(exp(1000.0).is_finite());
    }

    fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    fn close(a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "element {i}: {x} vs {y}"
            );
        }
    }

    /// The fused pass equals burn's BN (running statistics) followed by the activation, for
    /// every activation, with non-trivial statistics, on a tensor large enough to be split
    /// across threads and with a shared buffer (copied, not overwritten).
    #[test]
    fn bn_act_matches_burns_ops() {
        let device = Device::default();
        let c = 5;
        let mut m = ConvBnActConfig::new(3, c).with_kernel(3).init(&device);
        let per = |v: [f32; 5]| Tensor::<1>::from_floats(v, &device);
        m.bn.gamma = Param::from_tensor(per([1.5, -0.5, 0.8, 2.0, 1.0]));
        m.bn.beta = Param::from_tensor(per([0.1, -1.0, 0.0, 3.0, -0.2]));
        m.bn.running_mean = RunningState::new(per([0.3, -2.0, 1.0, 0.0, 0.5]));
        m.bn.running_var = RunningState::new(per([0.5, 2.0, 1.0, 4.0, 0.01]));
        let x = Tensor::<4>::random([2, c, 80, 90], Distribution::Normal(0.0, 4.0), &device);
        assert!(applies(&x));
        let keep = x.clone();
        for act in ActKind::ALL {
            let want = to_vec(act.forward_generic(m.bn.forward(x.clone())));
            let got = to_vec(bn_act(x.clone(), &m.bn, act));
            close(&got, &want, 2e-5);
        }
        assert_eq!(to_vec(keep), to_vec(x));
    }

    #[test]
    fn act_matches_burns_ops_including_extremes() {
        let device = Device::default();
        let mut v: Vec<f32> = (0..100_000).map(|i| (i as f32 - 50_000.0) * 2e-3).collect();
        v.extend([-1e4, -100.0, -30.0, 30.0, 100.0, 1e4]);
        let x = Tensor::<1>::from_floats(v.as_slice(), &device);
        for a in ActKind::ALL {
            close(
                &to_vec(act(x.clone(), a)),
                &to_vec(a.forward_generic(x.clone())),
                2e-6,
            );
        }
    }
}
