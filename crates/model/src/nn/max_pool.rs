//! Max pooling on Flex: separable (a row pass, then a column pass) and vectorised, for
//! YOLOv7's MP modules (2x2 stride 2) and the SPP pyramids (5x5 stride 1), at inference and
//! in training (there as an autodiff op with its own backward).
//!
//! Why: Flex pools through its 3-D kernel, one scalar window loop per output with integer
//! divisions, and writes an `i64` index per output even when none is asked for: 17 % of
//! ca-yolov7-n's forward at 640 px, 7 % of its training step. The max over a rectangle is the
//! max over its rows' maxes, so a row pass (`k` shifted slices, one `max` each) and a column
//! pass (`k` rows) do `2k` comparisons per output instead of `k²`, on contiguous memory. The
//! backward finds each output's input again (the first in its window, row by row, equal to
//! it: burn's choice) and adds the output's gradient there; no index tensor is kept.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::pool::MaxPool2d;
use burn::prelude::*;
use burn::tensor::TensorData;
use rayon::prelude::*;

use super::fused;
use super::fused_train::{self, tensor, values};

/// `pool(x)`: the fast path where it applies (f32 on Flex, with or without autodiff,
/// dilation 1, floor mode, the same padding on all sides, below half the kernel), else burn's
/// pool.
///
/// Shapes: `[B, C, H, W]` -> `[B, C, (H + 2p - k) / s + 1, (W + 2p - k) / s + 1]`.
pub fn forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    match fast_geometry(pool, &x) {
        Some(g) if fused::applies(&x) => pooled(x, g),
        Some(g) => Tensor::from_dispatch(<Dispatch as MaxPoolTrainOps>::max_pool2d_train(
            x.into_dispatch(),
            g.k,
            g.s,
            g.p,
        )),
        None => pool.forward(x),
    }
}

/// Max pooling as a backend extension (Flex, and Flex under autodiff with the backward
/// described in the module's doc).
#[backend_extension(Flex, Autodiff)]
pub trait MaxPoolTrainOps: Backend {
    /// `x: [B, C, H, W]` max-pooled with `kernel`, `stride`, `padding` (`[h, w]` each; padding
    /// never wins).
    fn max_pool2d_train(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self>;
}

/// `[B, C, H, W]` of a Flex tensor.
fn dims4(x: &FlexTensor) -> [usize; 4] {
    let d = x.layout().shape().to_vec();
    [d[0], d[1], d[2], d[3]]
}

/// The pool of a Flex tensor.
fn pool_flex(x: &FlexTensor, g: Geom) -> FlexTensor {
    let [b, c, h, w] = dims4(x);
    let (out, ho, wo) = pool_planes(&values(x), [b, c, h, w], g);
    tensor(out, vec![b, c, ho, wo])
}

impl MaxPoolTrainOps for Flex {
    fn max_pool2d_train(
        x: FlexTensor,
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FlexTensor {
        pool_flex(
            &x,
            Geom {
                k: kernel,
                s: stride,
                p: padding,
            },
        )
    }
}

impl<C: CheckpointStrategy> MaxPoolTrainOps for Autodiff<Flex, C> {
    fn max_pool2d_train(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct PoolBackward;

        impl Backward<Flex, 1> for PoolBackward {
            /// The input, the output and the geometry.
            type State = (FlexTensor, FlexTensor, Geom);

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let [node_x] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, y, g) = ops.state;
                if let Some(node) = node_x {
                    let dims = dims4(&x);
                    let dx = input_grad(&values(&x), &values(&y), &values(&dy), dims, g);
                    grads.register::<Flex>(node.id, tensor(dx, dims.to_vec()));
                }
            }
        }

        let g = Geom {
            k: kernel,
            s: stride,
            p: padding,
        };
        let prep = PoolBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful();
        let x = x.into_primitive();
        let y = pool_flex(&x, g);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((x, y.clone(), g), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `dx` of the pool: each output's gradient added to the first input of its window (row by
/// row, then along the row) equal to the output, a NaN output to the first NaN; planes in
/// parallel (windows overlap within a plane only).
fn input_grad(x: &[f32], y: &[f32], dy: &[f32], [b, c, h, w]: [usize; 4], g: Geom) -> Vec<f32> {
    let (ho, wo) = (g.out(0, h), g.out(1, w));
    let mut dx = vec![0.0f32; b * c * h * w];
    dx.par_chunks_mut(h * w)
        .enumerate()
        .for_each(|(plane, dxp)| {
            let xp = &x[plane * h * w..][..h * w];
            let (yp, dyp) = (
                &y[plane * ho * wo..][..ho * wo],
                &dy[plane * ho * wo..][..ho * wo],
            );
            for oh in 0..ho {
                let rows = g.window(0, oh, h);
                for ow in 0..wo {
                    let cols = g.window(1, ow, w);
                    let m = yp[oh * wo + ow];
                    let hit = rows
                        .clone()
                        .flat_map(|ih| cols.clone().map(move |iw| ih * w + iw))
                        .find(|&i| xp[i] == m || (m.is_nan() && xp[i].is_nan()));
                    // Every window holds its max; `find` fails only on a NaN-free mismatch,
                    // which the forward cannot produce.
                    if let Some(i) = hit {
                        dxp[i] += dyp[oh * wo + ow];
                    }
                }
            }
        });
    dx
}

/// Kernel, stride and padding of one axis pair (`[h, w]`).
#[derive(Debug, Clone, Copy)]
struct Geom {
    k: [usize; 2],
    s: [usize; 2],
    p: [usize; 2],
}

impl Geom {
    /// Output size along `axis` (0: rows, 1: columns) of an input `n` long.
    fn out(&self, axis: usize, n: usize) -> usize {
        (n + 2 * self.p[axis] - self.k[axis]) / self.s[axis] + 1
    }

    /// The input positions along `axis` inside output `o`'s window (padding left out) of an
    /// input `n` long.
    fn window(&self, axis: usize, o: usize, n: usize) -> std::ops::Range<usize> {
        let (k, s, p) = (self.k[axis], self.s[axis], self.p[axis]);
        (o * s).saturating_sub(p)..(o * s + k).saturating_sub(p).min(n)
    }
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
    let flex = fused::applies(x) || fused_train::applies(x);
    (flex && fits && pool.dilation == [1, 1] && !pool.ceil_mode).then_some(g)
}

/// The pool of `x` without autodiff.
fn pooled(x: Tensor<4>, g: Geom) -> Tensor<4> {
    let device = x.device();
    let dims = x.dims();
    let data = x.into_data();
    let src: &[f32] = data
        .as_slice()
        .expect("f32 data (checked by fast_geometry)");
    let (out, ho, wo) = pool_planes(src, dims, g);
    Tensor::from_data(TensorData::new(out, [dims[0], dims[1], ho, wo]), &device)
}

/// The pool of every `[H, W]` plane of `src` (`[B, C, H, W]`), planes shared out among the
/// pool's threads: the values and `Ho`, `Wo`.
fn pool_planes(src: &[f32], [b, c, h, w]: [usize; 4], g: Geom) -> (Vec<f32>, usize, usize) {
    let (ho, wo) = (g.out(0, h), g.out(1, w));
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
    (out, ho, wo)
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
    for (oh, dst) in out.chunks_exact_mut(wo).enumerate() {
        let win = g.window(0, oh, h);
        dst.copy_from_slice(&rows[win.start * wo..][..wo]);
        for ih in win.start + 1..win.end {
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

    /// In training, the values and the input gradient equal burn's pool's (inputs without
    /// ties, where the chosen input is unique), and a plateau's gradient goes to one input.
    #[test]
    fn training_matches_burns_pool_and_gradient() {
        let device = Device::flex().autodiff();
        let cases = [
            (2, 2, 0, [2, 3, 7, 9]),
            (2, 2, 0, [1, 2, 40, 36]),
            (5, 1, 2, [2, 3, 11, 6]),
            (3, 2, 1, [1, 5, 10, 13]),
            (13, 1, 6, [1, 2, 20, 20]),
        ];
        for (k, s, p, shape) in cases {
            let pool = MaxPoolConfigFor(k, s, p).init();
            let x0 = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let (xa, xb) = (
                x0.clone().detach().require_grad(),
                x0.detach().require_grad(),
            );
            assert!(fast_geometry(&pool, &xa).is_some(), "{k} {s} {p} {shape:?}");
            let (ya, yb) = (forward(&pool, xa.clone()), pool.forward(xb.clone()));
            assert_eq!(
                to_vec(ya.clone()),
                to_vec(yb.clone()),
                "{k} {s} {p} {shape:?}"
            );
            let r = Tensor::<4>::random(yb.dims(), Distribution::Normal(0.0, 1.0), &device);
            let ga = (ya * r.clone()).sum().backward();
            let gb = (yb * r).sum().backward();
            assert_eq!(
                to_vec(xa.grad(&ga).unwrap()),
                to_vec(xb.grad(&gb).unwrap()),
                "{k} {s} {p} {shape:?}"
            );
        }
        // A constant plane: every window ties; each output's gradient lands once, on the
        // input burn picks (its window's first).
        for (k, s, p) in [(2, 2, 0), (5, 1, 2)] {
            let pool = MaxPoolConfigFor(k, s, p).init();
            let (xa, xb) = (
                Tensor::<4>::ones([1, 1, 6, 6], &device).require_grad(),
                Tensor::<4>::ones([1, 1, 6, 6], &device).require_grad(),
            );
            let ga = forward(&pool, xa.clone()).sum().backward();
            let gb = pool.forward(xb.clone()).sum().backward();
            let dx = to_vec(xa.grad(&ga).unwrap());
            assert_eq!(dx, to_vec(xb.grad(&gb).unwrap()), "ties, {k} {s} {p}");
            let outputs = if s == 2 { 9.0 } else { 36.0 };
            assert_eq!(dx.iter().sum::<f32>(), outputs);
        }
    }

    /// Where the fast path does not apply (burn's fast path for training turned off,
    /// asymmetric padding, dilation), burn's pool runs.
    #[test]
    fn falls_back_to_burn() {
        let x = Tensor::<4>::zeros([1, 1, 8, 8], &Device::flex().autodiff());
        let off = fused_train::with_fast_path(false, || {
            fast_geometry(&MaxPoolConfigFor(2, 2, 0).init(), &x).is_none()
        });
        assert!(off);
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
