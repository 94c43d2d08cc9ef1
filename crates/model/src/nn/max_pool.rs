//! Max pooling at inference on Flex: separable (a row pass, then a column pass) and
//! vectorised, for YOLOv7's MP modules (2x2 stride 2) and the SPP pyramids (5x5 stride 1).
//!
//! Why: Flex pools through its 3-D kernel, one scalar window loop per output with integer
//! divisions, and writes an `i64` index per output even when none is asked for: 17 % of
//! ca-yolov7-n's forward at 640 px. The max over a rectangle is the max over its rows' maxes,
//! so a row pass (`k` shifted slices, one `max` each) and a column pass (`k` rows) do
//! `2k` comparisons per output instead of `k²`, on contiguous memory. Training keeps burn's
//! pool, whose backward needs the indices.

use burn::nn::PaddingConfig2d;
use burn::nn::pool::MaxPool2d;
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

use super::fused;

/// `pool(x)`: the fast path where it applies (f32 on Flex without autodiff, dilation 1, floor
/// mode, the same padding on all sides, below half the kernel), else burn's pool.
///
/// Shapes: `[B, C, H, W]` -> `[B, C, (H + 2p - k) / s + 1, (W + 2p - k) / s + 1]`.
pub fn forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    match fast_geometry(pool, &x) {
        Some(g) => pooled(x, g),
        None => pool.forward(x),
    }
}

/// Kernel, stride and padding of one axis pair (`[h, w]`).
#[derive(Debug, Clone, Copy)]
struct Geom {
    k: [usize; 2],
    s: [usize; 2],
    p: [usize; 2],
}

fn fast_geometry(pool: &MaxPool2d, x: &Tensor<4>) -> Option<Geom> {
    let p = match pool.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(t, l, b, r) if t == b && l == r => [t, l],
        _ => return None,
    };
    let [_, _, h, w] = x.dims();
    let g = Geom {
        k: pool.kernel_size,
        s: pool.stride,
        p,
    };
    // Padding below half the kernel keeps every window on at least one input value (as
    // burn's pool requires); the output must not be empty.
    let fits = (0..2).all(|a| {
        g.k[a] > 0 && g.s[a] > 0 && 2 * g.p[a] < g.k[a] + 1 && [h, w][a] + 2 * g.p[a] >= g.k[a]
    });
    (fused::applies(x) && fits && pool.dilation == [1, 1] && !pool.ceil_mode).then_some(g)
}

/// The pool of every `[H, W]` plane, planes shared out among the pool's threads.
fn pooled(x: Tensor<4>, g: Geom) -> Tensor<4> {
    let device = x.device();
    let [b, c, h, w] = x.dims();
    let ho = (h + 2 * g.p[0] - g.k[0]) / g.s[0] + 1;
    let wo = (w + 2 * g.p[1] - g.k[1]) / g.s[1] + 1;
    let data = x.into_data();
    let src: &[f32] = data
        .as_slice()
        .expect("f32 data (checked by fast_geometry)");
    let mut out = vec![0.0f32; b * c * ho * wo];
    // Planes per job: enough work to amortise a job's start (~32k outputs), at least one.
    let per_job = (32_768 / (ho * wo).max(1)).clamp(1, (b * c).max(1));
    out.par_chunks_mut(per_job * ho * wo)
        .enumerate()
        .for_each(|(j, dst)| {
            let mut rows = vec![0.0f32; h * wo];
            let mut padded = vec![f32::NEG_INFINITY; w + 2 * g.p[1]];
            for (i, plane) in dst.chunks_mut(ho * wo).enumerate() {
                let x = &src[(j * per_job + i) * h * w..][..h * w];
                row_pass(x, w, g, &mut padded, &mut rows);
                column_pass(&rows, h, wo, g, plane);
            }
        });
    Tensor::from_data(TensorData::new(out, [b, c, ho, wo]), &device)
}

/// `max(a, b)` that lets a NaN win, as burn's and PyTorch's pools do (`f32::max` drops it);
/// a compare and a select, so loops over it vectorise.
#[inline(always)]
fn nan_max(a: f32, b: f32) -> f32 {
    if b > a || b.is_nan() { b } else { a }
}

/// `rows[ih, ow]` = the max of input row `ih` over output column `ow`'s window (padding as
/// -inf, which never wins).
fn row_pass(x: &[f32], w: usize, g: Geom, padded: &mut [f32], rows: &mut [f32]) {
    let (k, s, p) = (g.k[1], g.s[1], g.p[1]);
    let wo = rows.len() / (x.len() / w).max(1);
    for (src, dst) in x.chunks_exact(w).zip(rows.chunks_exact_mut(wo)) {
        padded[p..p + w].copy_from_slice(src);
        if s == 1 {
            // k shifted slices: each step an element-wise max of two contiguous runs.
            dst.copy_from_slice(&padded[..wo]);
            for j in 1..k {
                for (d, &v) in dst.iter_mut().zip(&padded[j..j + wo]) {
                    *d = nan_max(*d, v);
                }
            }
        } else {
            for (ow, d) in dst.iter_mut().enumerate() {
                let win = &padded[ow * s..ow * s + k];
                *d = win[1..].iter().fold(win[0], |m, &v| nan_max(m, v));
            }
        }
    }
}

/// `out[oh, ow]` = the max of `rows` over output row `oh`'s window of input rows (those
/// inside the image: a padded row is -inf everywhere).
fn column_pass(rows: &[f32], h: usize, wo: usize, g: Geom, out: &mut [f32]) {
    let (k, s, p) = (g.k[0], g.s[0], g.p[0]);
    for (oh, dst) in out.chunks_exact_mut(wo).enumerate() {
        let top = (oh * s).saturating_sub(p);
        let bottom = (oh * s + k).saturating_sub(p).min(h);
        dst.copy_from_slice(&rows[top * wo..][..wo]);
        for ih in top + 1..bottom {
            for (d, &v) in dst.iter_mut().zip(&rows[ih * wo..][..wo]) {
                *d = nan_max(*d, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::pool::MaxPool2dConfig;
    use burn::tensor::Distribution;

    fn to_vec(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    /// Bit-for-bit burn's pool (NaN and -inf included) for the MP, SPP and other shapes:
    /// odd sizes that floor, padding, a kernel as large as the padded input, several planes
    /// per job and planes split over jobs.
    #[test]
    fn matches_burns_pool() {
        let device = Device::flex();
        let cases = [
            // (kernel, stride, padding, [b, c, h, w])
            (2, 2, 0, [2, 3, 7, 9]),
            (2, 2, 0, [1, 4, 64, 80]),
            (2, 2, 0, [1, 3, 300, 300]),
            (5, 1, 2, [2, 3, 11, 6]),
            (5, 1, 2, [1, 2, 1, 1]),
            (3, 2, 1, [1, 5, 10, 13]),
            (3, 1, 0, [3, 1, 3, 8]),
            (13, 1, 6, [1, 2, 20, 20]),
        ];
        for (k, s, p, shape) in cases {
            let pool = MaxPoolConfigFor(k, s, p).init();
            let mut x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device)
                .into_data()
                .try_into_vec_as::<f32>()
                .unwrap();
            // Special values where both passes meet them.
            x[0] = f32::NAN;
            let n = x.len();
            if n > 7 {
                x[7] = f32::NEG_INFINITY;
                x[n - 2] = f32::INFINITY;
            }
            let x = Tensor::<4>::from_data(TensorData::new(x, shape), &device);
            assert!(fast_geometry(&pool, &x).is_some(), "{k} {s} {p} {shape:?}");
            let want = to_vec(pool.forward(x.clone()));
            let got = to_vec(forward(&pool, x));
            assert_eq!(want.len(), got.len(), "{k} {s} {p} {shape:?}");
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                    "{k} {s} {p} {shape:?} element {i}: {a} vs {b}"
                );
            }
        }
    }

    /// Where the fast path does not apply (autodiff, asymmetric padding, dilation), burn's
    /// pool runs.
    #[test]
    fn falls_back_to_burn() {
        let x = Tensor::<4>::zeros([1, 1, 8, 8], &Device::flex().autodiff());
        assert!(fast_geometry(&MaxPoolConfigFor(2, 2, 0).init(), &x).is_none());
        let x = Tensor::<4>::zeros([1, 1, 8, 8], &Device::flex());
        let asym = MaxPool2dConfig::new([3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 0, 0, 0))
            .init();
        assert!(fast_geometry(&asym, &x).is_none());
        let dilated = MaxPool2dConfig::new([3, 3]).with_dilation([2, 2]).init();
        assert!(fast_geometry(&dilated, &x).is_none());
    }

    /// A square pool of kernel `k`, stride `s`, padding `p` on every side.
    struct MaxPoolConfigFor(usize, usize, usize);

    impl MaxPoolConfigFor {
        fn init(&self) -> MaxPool2d {
            let Self(k, s, p) = *self;
            MaxPool2dConfig::new([k, k])
                .with_strides([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .init()
        }
    }
}
