//! The inference fast path of the depthwise conv + BN + activation (MobileNetV2's 3x3
//! depthwise in CA-YOLOv7's lightweight backbone): a direct NCHW kernel, BN and the
//! activation applied to each output row while it is in cache.
//!
//! Why: on Flex a depthwise conv is its own op and BN + the activation a second pass over its
//! output (threads spawned again), where ONNX Runtime fuses the three. Here each output row
//! is `k x k` shifted multiply-adds of contiguous input rows (a stride `s` conv reads its
//! input row split into `s` phases, `phase[r][j] = row[j s + r]`, so every inner loop is a
//! contiguous axpy the compiler vectorises), then `act(row * scale + shift)`.
//! Inference only (f32 on Flex, no autodiff): training keeps burn's conv and BN.

use std::mem::MaybeUninit;

use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

use super::act_kind::ActKind;
use super::fused_train::{assume_init, uninit};
use super::{conv_train, fused};

/// Output values per job: smaller planes are grouped so a job outweighs its scheduling.
const MIN_JOB_VALUES: usize = 1 << 14;

/// The shape of one depthwise convolution: `[B, C, H, W]` convolved per channel with a
/// `k x k` kernel, stride `s`, `p` zeros on every side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthwiseGeom {
    /// Images.
    pub b: usize,
    /// Channels (each its own group).
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub s: usize,
    /// Zeros on each side.
    pub p: usize,
}

impl DepthwiseGeom {
    /// Output height and width; `None` where the kernel is larger than the padded input or a
    /// size is zero.
    pub fn out_hw(&self) -> Option<(usize, usize)> {
        let side = |n: usize| {
            let padded = n.checked_add(2 * self.p)?;
            (self.s > 0 && self.k > 0 && n > 0 && padded >= self.k)
                .then(|| (padded - self.k) / self.s + 1)
        };
        Some((side(self.h)?, side(self.w)?))
    }
}

/// `(kernel, stride, padding)` where the fast path applies to `conv` on `x`: f32 on Flex
/// without autodiff ([`fused::applies`]), one group per channel (`groups = C_in = C_out`),
/// square kernel and stride, no dilation, the same padding on all sides, a kernel that fits
/// the padded input; unless the environment sets `CITRUS_DEPTHWISE=0` (burn's conv and a
/// separate BN pass: for A/B benchmarks).
pub fn applies(conv: &Conv2d, x: &Tensor<4>) -> Option<(usize, usize, usize)> {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let enabled = super::env_switch(&ENABLED, "CITRUS_DEPTHWISE");
    let [c, per_group, k, kw] = conv.weight.dims();
    let [_, cin, h, w] = x.dims();
    let [s, sw] = conv.stride;
    let p = conv_train::same_padding(conv)?;
    let depthwise = per_group == 1 && conv.groups == c && cin == c && conv.dilation == [1, 1];
    let geom = DepthwiseGeom {
        b: 1,
        c,
        h,
        w,
        k,
        s,
        p,
    };
    (enabled && depthwise && k == kw && s == sw && geom.out_hw().is_some() && fused::applies(x))
        .then_some((k, s, p))
}

/// `act(bn(conv(x)))` at inference in one pass, BN with its running statistics. Callers
/// check [`applies`], which gives `(k, s, p)`.
///
/// Shapes: `[B, C, H, W]` -> `[B, C, (H + 2p - k) / s + 1, (W + 2p - k) / s + 1]`.
pub fn conv_bn_act(
    conv: &Conv2d,
    bn: &BatchNorm,
    act: ActKind,
    x: Tensor<4>,
    (k, s, p): (usize, usize, usize),
) -> Tensor<4> {
    let device = x.device();
    let [b, c, h, w] = x.dims();
    let g = DepthwiseGeom {
        b,
        c,
        h,
        w,
        k,
        s,
        p,
    };
    let (ho, wo) = g.out_hw().expect("depthwise: shape checked by `applies`");
    let (scale, mut shift) = fused::bn_affine(bn);
    if let Some(bias) = &conv.bias {
        // bn(y + bias) = y scale + (bias scale + shift).
        let bias = bias
            .val()
            .into_data()
            .try_into_vec_as::<f32>()
            .expect("f32 bias");
        shift
            .iter_mut()
            .zip(&scale)
            .zip(&bias)
            .for_each(|((t, s), b)| *t += b * s);
    }
    let weight = conv
        .weight
        .val()
        .into_data()
        .try_into_vec_as::<f32>()
        .expect("f32 weight");
    let input = x.into_data();
    let values = input
        .as_slice::<f32>()
        .expect("f32 input (checked by `applies`)");
    let post = move |ch: usize, v: &mut [f32]| fused::apply_wide(act, v, scale[ch], shift[ch]);
    let y = forward(&g, values, &weight, &post);
    Tensor::from_data(TensorData::new(y, [b, c, ho, wo]), &device)
}

/// What runs on each output plane once its sums are done: `post(channel, plane)`.
pub type Post<'a> = &'a (dyn Fn(usize, &mut [f32]) + Sync);

/// The depthwise convolution of `x: [B, C, H, W]` with `weight: [C, 1, k, k]`, `post` applied
/// to every output plane while it is in cache; planes shared out among the pool's threads.
///
/// # Panics
/// Where the slices' lengths are not `g`'s or the kernel does not fit the padded input.
pub fn forward(g: &DepthwiseGeom, x: &[f32], weight: &[f32], post: Post) -> Vec<f32> {
    let (ho, wo) = g
        .out_hw()
        .unwrap_or_else(|| panic!("depthwise: no output for {g:?}"));
    let (plane_in, plane_out) = (g.h * g.w, ho * wo);
    assert_eq!(
        x.len(),
        g.b * g.c * plane_in,
        "depthwise: input values for {g:?}"
    );
    assert_eq!(
        weight.len(),
        g.c * g.k * g.k,
        "depthwise: weight values for {g:?}"
    );
    let mut y = uninit(g.b * g.c * plane_out);
    y.par_chunks_mut(plane_out)
        .with_min_len(MIN_JOB_VALUES.div_ceil(plane_out))
        .enumerate()
        .for_each_init(
            || vec![Vec::new(); g.k * g.s],
            |phases, (plane, out)| {
                let ch = plane % g.c;
                let out = zeroed(out);
                let src = &x[plane * plane_in..][..plane_in];
                let kernel = &weight[ch * g.k * g.k..][..g.k * g.k];
                plane_sums(g, wo, src, kernel, phases, out);
                post(ch, out);
            },
        );
    // SAFETY: the chunks cover `y` and each was written whole by `zeroed`.
    unsafe { assume_init(y) }
}

/// `v` zero-filled, as the values it now holds.
fn zeroed(v: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    v.fill(MaybeUninit::new(0.0));
    // SAFETY: every element was initialised just above; MaybeUninit<f32> has f32's layout.
    unsafe { &mut *(v as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

/// `out += conv(x)` of one plane (`out`: `[Ho, Wo]`, zeroed by the caller), compiled for the
/// widest vector unit the CPU has (the crate is built for baseline x86-64: 4 lanes; AVX2 has
/// 8, AVX-512 16), one dispatch per plane.
fn plane_sums(
    g: &DepthwiseGeom,
    wo: usize,
    x: &[f32],
    kernel: &[f32],
    phases: &mut [Vec<f32>],
    out: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            return unsafe { plane_sums_avx512(g, wo, x, kernel, phases, out) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { plane_sums_avx2(g, wo, x, kernel, phases, out) };
        }
    }
    sums(g, wo, x, kernel, phases, out, |a, w, x| a + w * x);
}

/// [`plane_sums`] for AVX-512 (fused multiply-adds).
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn plane_sums_avx512(
    g: &DepthwiseGeom,
    wo: usize,
    x: &[f32],
    kernel: &[f32],
    phases: &mut [Vec<f32>],
    out: &mut [f32],
) {
    sums(g, wo, x, kernel, phases, out, |a, w, x| x.mul_add(w, a));
}

/// [`plane_sums`] for AVX2 + FMA.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn plane_sums_avx2(
    g: &DepthwiseGeom,
    wo: usize,
    x: &[f32],
    kernel: &[f32],
    phases: &mut [Vec<f32>],
    out: &mut [f32],
) {
    sums(g, wo, x, kernel, phases, out, |a, w, x| x.mul_add(w, a));
}

/// The sums of [`plane_sums`], `madd(acc, w, x)` the multiply-add. Per output row the valid
/// taps (rows inside the input, read through their `s` phases when `s > 1`) are gathered,
/// then the columns whose whole window lies inside are summed in blocks of 16 and 8 held in
/// registers across all taps (one store per value, not one per tap), the rest (the padded
/// edges, a short tail) column by column.
#[inline(always)]
fn sums(
    g: &DepthwiseGeom,
    wo: usize,
    x: &[f32],
    kernel: &[f32],
    phases: &mut [Vec<f32>],
    out: &mut [f32],
    madd: impl Fn(f32, f32, f32) -> f32 + Copy,
) {
    let (k, s) = (g.k, g.s);
    // Per kx: where output column ox reads, ox + base, in phase r.
    let taps_x: Vec<(isize, usize)> = (0..k)
        .map(|kx| {
            let t = kx as isize - g.p as isize;
            (t.div_euclid(s as isize), t.rem_euclid(s as isize) as usize)
        })
        .collect();
    let phase_len = |r: usize| g.w.saturating_sub(r).div_ceil(s) as isize;
    // Columns every kx reads inside: 0 <= ox + base < len(phase r).
    let lo = taps_x.iter().map(|&(b, _)| (-b).max(0)).max().unwrap_or(0) as usize;
    let hi = taps_x
        .iter()
        .map(|&(b, r)| (phase_len(r) - b).clamp(0, wo as isize))
        .min()
        .unwrap_or(0) as usize;
    let mut rows: Vec<(usize, &[f32])> = Vec::with_capacity(k);
    for (oy, acc) in out.chunks_exact_mut(wo).enumerate() {
        rows.clear();
        for ky in 0..k {
            if let Some(iy) = (oy * s + ky).checked_sub(g.p).filter(|&iy| iy < g.h) {
                let row = &x[iy * g.w..][..g.w];
                if s > 1 {
                    split_phases(row, &mut phases[ky * s..][..s]);
                }
                rows.push((ky, row));
            }
        }
        // Blocks of 16 (of 8 in a narrow row), the last one ending at `hi` and overlapping
        // the one before (its columns computed twice, the same values) instead of a tail.
        let n = if hi >= lo + 16 { 16 } else { 8 };
        let mut done = lo;
        if hi >= lo + n {
            let mut ox = lo;
            loop {
                let at = ox.min(hi - n);
                let out = &mut acc[at..at + n];
                match n {
                    16 => block::<16>(&rows, &taps_x, kernel, k, s, phases, at, out, madd),
                    _ => block::<8>(&rows, &taps_x, kernel, k, s, phases, at, out, madd),
                }
                if at + n >= hi {
                    break;
                }
                ox += n;
            }
            done = hi;
        }
        for c in (0..lo).chain(done..wo) {
            let mut v = 0.0;
            for &(ky, row) in &rows {
                for (kx, &(base, r)) in taps_x.iter().enumerate() {
                    let src: &[f32] = if s > 1 { &phases[ky * s + r] } else { row };
                    let i = c as isize + base;
                    if i >= 0 && (i as usize) < src.len() {
                        v = madd(v, kernel[ky * k + kx], src[i as usize]);
                    }
                }
            }
            acc[c] = v;
        }
    }
}

/// `N` output columns from `ox` whose window lies inside the input: the sums over the taps
/// in `N` accumulators (registers), stored once into `out`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block<const N: usize>(
    rows: &[(usize, &[f32])],
    taps_x: &[(isize, usize)],
    kernel: &[f32],
    k: usize,
    s: usize,
    phases: &[Vec<f32>],
    ox: usize,
    out: &mut [f32],
    madd: impl Fn(f32, f32, f32) -> f32 + Copy,
) {
    let mut acc = [0.0f32; N];
    for &(ky, row) in rows {
        for (kx, &(base, r)) in taps_x.iter().enumerate() {
            let src: &[f32] = if s > 1 { &phases[ky * s + r] } else { row };
            let from = (ox as isize + base) as usize;
            let run: &[f32; N] = src[from..from + N].try_into().expect("N values");
            let w = kernel[ky * k + kx];
            for (a, &v) in acc.iter_mut().zip(run) {
                *a = madd(*a, w, v);
            }
        }
    }
    out.copy_from_slice(&acc);
}

/// `phases[r][j] = row[j s + r]` for `s = phases.len()`.
#[inline(always)]
fn split_phases(row: &[f32], phases: &mut [Vec<f32>]) {
    let s = phases.len();
    for (r, phase) in phases.iter_mut().enumerate() {
        phase.resize(row.len().saturating_sub(r).div_ceil(s), 0.0);
    }
    if let [even, odd] = phases {
        // Stride 2, the common case: one pass over pairs.
        for ((pair, e), o) in row.chunks_exact(2).zip(even.iter_mut()).zip(odd.iter_mut()) {
            (*e, *o) = (pair[0], pair[1]);
        }
        if row.len() % 2 == 1 {
            even[row.len() / 2] = row[row.len() - 1];
        }
        return;
    }
    for (r, phase) in phases.iter_mut().enumerate() {
        for (j, v) in phase.iter_mut().enumerate() {
            *v = row[j * s + r];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
    use burn::tensor::Distribution;

    fn to_vec(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    /// A depthwise ConvBnAct with non-trivial BN statistics.
    fn block(c: usize, k: usize, s: usize, act: ActKind, device: &Device) -> ConvBnAct {
        let mut b = ConvBnActConfig::new(c, c)
            .with_kernel(k)
            .with_stride(s)
            .with_groups(c)
            .with_act(act)
            .init(device);
        let r = |lo: f64, hi: f64| Tensor::<1>::random([c], Distribution::Uniform(lo, hi), device);
        b.bn.gamma = b.bn.gamma.map(|_| r(0.5, 1.5));
        b.bn.beta = b.bn.beta.map(|_| r(-0.5, 0.5));
        b.bn.running_mean = burn::module::RunningState::new(r(-0.3, 0.3));
        b.bn.running_var = burn::module::RunningState::new(r(0.5, 2.0));
        b
    }

    /// Burn's grouped conv and its BN + activation ops, the reference.
    fn reference(b: &ConvBnAct, x: Tensor<4>) -> Tensor<4> {
        b.act.forward(b.bn.forward(b.conv.forward(x)))
    }

    #[test]
    fn matches_burns_grouped_conv_bn_and_act() {
        let device = Device::default();
        // (batch, channels, h, w, k, stride): odd and even sides, strides 1-3, a 5x5 kernel,
        // planes narrower than the kernel's reach.
        let cases = [
            (1, 8, 13, 11, 3, 1),
            (2, 5, 12, 16, 3, 2),
            (1, 3, 9, 10, 5, 1),
            (2, 4, 11, 7, 5, 2),
            (1, 6, 10, 13, 3, 3),
            (3, 2, 2, 3, 3, 2),
            (1, 4, 1, 1, 3, 1),
            (1, 3, 6, 41, 3, 2),
            (2, 2, 5, 37, 3, 1),
            (1, 2, 4, 20, 3, 1),
        ];
        for (i, &(n, c, h, w, k, s)) in cases.iter().enumerate() {
            let act = [ActKind::Relu6, ActKind::Silu, ActKind::Mish][i % 3];
            let blk = block(c, k, s, act, &device);
            let x = Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.0, 2.0), &device);
            let geom = applies(&blk.conv, &x).expect("a depthwise conv on Flex");
            let got = conv_bn_act(&blk.conv, &blk.bn, act, x.clone(), geom);
            let want = reference(&blk, x);
            assert_eq!(got.dims(), want.dims(), "case {i}");
            for (j, (a, b)) in to_vec(got).iter().zip(to_vec(want)).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "case {i} value {j}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn block_forward_takes_the_path_and_bias_is_kept() {
        let device = Device::default();
        let mut blk = block(6, 3, 1, ActKind::Silu, &device);
        let bias = Tensor::<1>::random([6], Distribution::Uniform(-1.0, 1.0), &device);
        blk.conv.bias = Some(burn::module::Param::from_tensor(bias));
        let x = Tensor::<4>::random([2, 6, 9, 8], Distribution::Normal(0.0, 1.0), &device);
        let want = to_vec(reference(&blk, x.clone()));
        for (a, b) in to_vec(blk.forward(x)).iter().zip(want) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn grouped_but_not_depthwise_is_left_to_burn() {
        let device = Device::default();
        let conv = burn::nn::conv::Conv2dConfig::new([8, 8], [3, 3])
            .with_groups(4)
            .with_padding(burn::nn::PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let x = Tensor::<4>::zeros([1, 8, 6, 6], &device);
        assert_eq!(applies(&conv, &x), None);
    }

    #[test]
    #[should_panic(expected = "depthwise: input values")]
    fn wrong_input_length_panics_before_work() {
        let g = DepthwiseGeom {
            b: 1,
            c: 2,
            h: 4,
            w: 4,
            k: 3,
            s: 1,
            p: 1,
        };
        forward(&g, &[0.0; 31], &[0.0; 18], &|_, _| {});
    }
}
