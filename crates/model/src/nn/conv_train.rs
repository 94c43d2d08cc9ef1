//! The fast path of the plain convolution (one group, no dilation, square stride and
//! symmetric padding: every conv of a [`super::conv::ConvBnAct`], the heads, CBAM and
//! CoordAttention): one autodiff op on Flex whose forward and backward are NCHW im2col + GEMM.
//! Its forward also serves inference on Flex (there with BN and the activation applied in the
//! same op, [`conv_bn_act`]).
//!
//! Why: Flex convolves through an NHWC transpose, per-tile im2col and a scatter back, and
//! burn differentiates a conv with two more convolutions (the weight gradient as a conv whose
//! kernel is the output gradient, the input gradient as a transposed conv): together about 40 %
//! of the training step in strided scalar copies, transposes and zero fills. Here, per image,
//! `col = im2col(x)` (`[Cin k k, Ho Wo]`, in bands of output rows in the forward; a 1x1
//! stride-1 conv uses `x` itself), `y = W col`, `dW += dy colᵀ`, `dbias = sum dy` and
//! `dx = col2im(Wᵀ dy)`, the products in the `gemm` crate Flex uses. Under
//! [`crate::precision::Precision::Bf16`] the products' operands are rounded to bf16 first.

use super::act_kind::ActKind;
use super::fused;
use super::fused_train::{self, values};
use crate::precision;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, backend_extension};
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::prelude::*;

mod kernels;
use kernels::{Geom, bias_grad, forward, forward_then, input_grad, weight_grad};

/// `(kernel, stride, padding)` where the fast path applies to `conv` on `x`: training on Flex
/// ([`fused_train::applies`]), one group, no dilation, square kernel and stride, the same
/// padding on all sides.
pub fn applies(conv: &Conv2d, x: &Tensor<4>) -> Option<(usize, usize, usize)> {
    let [k, kw] = conv.kernel_size;
    let [s, sw] = conv.stride;
    let pad = same_padding(conv)?;
    // Mismatched channels (a bug in a network's wiring) go to burn's conv, which says so.
    let plain = conv.groups == 1 && conv.dilation == [1, 1] && x.dims()[1] == conv.weight.dims()[1];
    let flex = fused_train::applies(x) || inference_applies(x);
    (plain && k == kw && s == sw && flex).then_some((k, s, pad))
}

/// The conv's padding where it is the same on all sides (`Valid`: 0), else `None`.
pub(super) fn same_padding(conv: &Conv2d) -> Option<usize> {
    match conv.padding {
        PaddingConfig2d::Valid => Some(0),
        PaddingConfig2d::Explicit(a, b, c, d) if a == b && b == c && c == d => Some(a),
        _ => None,
    }
}

/// True where the NCHW forward also serves inference: f32 on Flex without autodiff, unless
/// the environment sets `CITRUS_NCHW_CONV=0` (Flex's own convolution: for A/B benchmarks).
fn inference_applies(x: &Tensor<4>) -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let enabled = super::env_switch(&ENABLED, "CITRUS_NCHW_CONV");
    enabled && fused::applies(x)
}

/// `conv(x)` through the fast path. Callers check [`applies`], which gives `k, s, p`.
///
/// Shapes: `[B, Cin, H, W]` -> `[B, Cout, (H + 2p - k) / s + 1, (W + 2p - k) / s + 1]`.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>, (k, s, p): (usize, usize, usize)) -> Tensor<4> {
    debug_assert_eq!(conv.kernel_size, [k, k]);
    let bias = bias_or_zeros(conv, &x.device());
    let out = <Dispatch as ConvTrainOps>::conv2d_train(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        s,
        p,
    );
    Tensor::from_dispatch(out)
}

/// The conv's bias, or zeros where it has none (a constant: no gradient is computed for it).
fn bias_or_zeros(conv: &Conv2d, device: &Device) -> Tensor<1> {
    match &conv.bias {
        Some(b) => b.val(),
        None => Tensor::zeros([conv.weight.dims()[0]], device),
    }
}

/// `act(bn(conv(x)))` at inference (Flex, no autodiff) in one op: BN (running statistics)
/// and the activation are applied to each band of the conv's output right after its
/// product, while it is in cache, instead of in a pass of their own. Callers check
/// [`applies`] and that `x` has no autodiff ([`fused::applies`]).
///
/// Shapes: as [`conv2d`].
pub fn conv_bn_act(
    conv: &Conv2d,
    bn: &BatchNorm,
    act: ActKind,
    x: Tensor<4>,
    (k, s, p): (usize, usize, usize),
) -> Tensor<4> {
    debug_assert_eq!(conv.kernel_size, [k, k]);
    debug_assert!(!x.device().is_autodiff());
    let bias = bias_or_zeros(conv, &x.device());
    let out = <Dispatch as ConvInferOps>::conv2d_bn_act(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        bn.running_mean.value().into_dispatch(),
        bn.running_var.value().into_dispatch(),
        bn.epsilon,
        act,
        s,
        p,
    );
    Tensor::from_dispatch(out)
}

/// The inference conv + BN + activation as a backend extension (Flex only: training takes
/// [`ConvTrainOps`] and BN's batch statistics).
#[backend_extension(Flex)]
pub trait ConvInferOps: Backend {
    /// [`ConvTrainOps::conv2d_train`], then `act((y - mean) / sqrt(var + eps) gamma + beta)`
    /// per output channel (`gamma`, `beta`, `mean`, `var`: `[Cout]`).
    ///
    /// # Panics
    /// As [`ConvTrainOps::conv2d_train`], and where `gamma`, `beta`, `mean` or `var` is not
    /// `[Cout]`.
    #[allow(clippy::too_many_arguments)]
    fn conv2d_bn_act(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        epsilon: f64,
        act: ActKind,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self>;
}

impl ConvInferOps for Flex {
    fn conv2d_bn_act(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        mean: FlexTensor,
        var: FlexTensor,
        epsilon: f64,
        act: ActKind,
        stride: usize,
        padding: usize,
    ) -> FlexTensor {
        let g = Geom::of(&x, &weight, stride, padding);
        for (what, v) in [
            ("the bias", &bias),
            ("BN's gamma", &gamma),
            ("BN's beta", &beta),
            ("BN's running mean", &mean),
            ("BN's running variance", &var),
        ] {
            g.check_per_channel(what, v.layout().shape());
        }
        let [gamma, beta, mean, var] = [&gamma, &beta, &mean, &var].map(values);
        let (scale, shift) = fused::affine(&gamma, &beta, &mean, &var, epsilon);
        let post = |co: usize, v: &mut [f32]| fused::apply_wide(act, v, scale[co], shift[co]);
        let (x, w) = (values(&x), values(&weight));
        forward_then(
            &g,
            &precision::operand(&x),
            &precision::operand(&w),
            &values(&bias),
            Some(&post),
        )
    }
}

/// The convolution as a backend extension (Flex, and Flex under autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait ConvTrainOps: Backend {
    /// `x: [B, Cin, H, W]` convolved with `weight: [Cout, Cin, k, k]`, stride and padding `p`,
    /// plus `bias: [Cout]`.
    ///
    /// # Panics
    /// Before any work, where the shapes do not make that convolution: ranks, a kernel that is
    /// not square, the weight's input channels not `x`'s, a bias not `[Cout]`, an empty
    /// dimension, stride 0, a kernel larger than the padded input, or sizes that overflow.
    fn conv2d_train(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self>;
}

impl ConvTrainOps for Flex {
    fn conv2d_train(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        stride: usize,
        padding: usize,
    ) -> FlexTensor {
        let g = Geom::of(&x, &weight, stride, padding);
        g.check_per_channel("the bias", bias.layout().shape());
        let (x, w) = (values(&x), values(&weight));
        forward(
            &g,
            &precision::operand(&x),
            &precision::operand(&w),
            &values(&bias),
        )
    }
}

impl<C: CheckpointStrategy> ConvTrainOps for Autodiff<Flex, C> {
    fn conv2d_train(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct ConvBackward;

        impl Backward<Flex, 3> for ConvBackward {
            /// The input, the weight, stride and padding.
            type State = (FlexTensor, FlexTensor, usize, usize);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let [node_x, node_w, node_b] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, w, stride, padding) = ops.state;
                let g = Geom::of(&x, &w, stride, padding);
                let (xs, ws, dys) = (values(&x), values(&w), values(&dy));
                // Under bf16 the products' operands are rounded; the bias gradient (a sum,
                // no product) and everything returned stay f32.
                let dyp = precision::operand(&dys);
                if let Some(node) = node_w {
                    let xs = precision::operand(&xs);
                    grads.register::<Flex>(node.id, weight_grad(&g, &xs, &dyp));
                }
                if let Some(node) = node_b {
                    grads.register::<Flex>(node.id, bias_grad(&g, &dys));
                }
                if let Some(node) = node_x {
                    let ws = precision::operand(&ws);
                    grads.register::<Flex>(node.id, input_grad(&g, &ws, &dyp));
                }
            }
        }

        let prep = ConvBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let (x, w, b) = (
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
        );
        let g = Geom::of(&x, &w, stride, padding);
        g.check_per_channel("the bias", b.layout().shape());
        let (xs, ws) = (values(&x), values(&w));
        let y = forward(
            &g,
            &precision::operand(&xs),
            &precision::operand(&ws),
            &values(&b),
        );
        match prep {
            OpsKind::Tracked(prep) => prep.finish((x, w, stride, padding), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Distribution;

    fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    fn close(what: &str, a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len(), "{what}");
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * scale,
                "{what} element {i}: {x} vs {y} (scale {scale})"
            );
        }
    }

    const CASES: [(usize, usize, usize, usize, usize, usize, usize, usize); 6] = [
        (3, 5, 7, 13, 11, 3, 1, 1),
        (2, 4, 6, 13, 12, 3, 2, 1),
        (2, 6, 5, 9, 10, 1, 1, 0),
        (1, 3, 4, 17, 15, 6, 2, 2),
        (2, 4, 3, 8, 9, 5, 1, 2),
        (2, 3, 4, 7, 7, 1, 2, 0),
    ];

    /// The conv of one case (a bias on every other case), a random input for it and the
    /// case's name.
    fn case(
        (b, cin, cout, h, w, k, s, p): (usize, usize, usize, usize, usize, usize, usize, usize),
        device: &Device,
    ) -> (Conv2d, Tensor<4>, String) {
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias((h + w) % 2 == 1)
            .init(device);
        let x = Tensor::<4>::random([b, cin, h, w], Distribution::Normal(0.0, 1.0), device);
        (
            conv,
            x,
            format!("b{b} {cin}->{cout} {h}x{w} k{k} s{s} p{p}"),
        )
    }

    /// Runs `f(threads)` inside a rayon pool of one thread and of five: one band per image, and
    /// several (the banded forward's two regimes).
    fn on_pools(f: impl Fn(usize) + Sync) {
        for threads in [1, 5] {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| f(threads));
        }
    }

    /// Without autodiff (inference) the same forward serves, and equals Flex's convolution.
    #[test]
    fn inference_matches_flexs_conv() {
        let device = Device::flex();
        for c in CASES {
            let (conv, x, what) = case(c, &device);
            let geom = applies(&conv, &x).expect("the fast path applies at inference");
            close(
                &what,
                &to_vec(conv2d(&conv, x.clone(), geom)),
                &to_vec(conv.forward(x)),
            );
        }
    }

    /// The forward runs in bands of output rows (for the threads, and for the cache): the
    /// same values as Flex's conv on one thread and on five, including more bands than rows
    /// (a 1-row output), 1x1 convs and an im2col large enough to be cut for the cache.
    #[test]
    fn banded_forward_matches_flexs_conv() {
        let device = Device::flex();
        let extra = [
            (1, 4, 6, 3, 9, 3, 2, 0),
            (1, 5, 3, 11, 6, 1, 1, 0),
            (2, 16, 8, 64, 61, 3, 1, 1),
        ];
        on_pools(|threads| {
            for c in CASES.into_iter().chain(extra) {
                let (conv, x, what) = case(c, &device);
                let geom = applies(&conv, &x).expect("the fast path applies at inference");
                close(
                    &format!("{what} on {threads} threads"),
                    &to_vec(conv2d(&conv, x.clone(), geom)),
                    &to_vec(conv.forward(x)),
                );
            }
        });
    }

    /// The fused inference op equals burn's conv, BN (running statistics) and activation, on
    /// one thread (one band per image) and on five (several), every activation.
    #[test]
    fn conv_bn_act_matches_burns_ops() {
        use burn::module::{Param, RunningState};
        use burn::nn::BatchNormConfig;
        let device = Device::flex();
        on_pools(|threads| {
            for c in CASES {
                let (conv, x, what) = case(c, &device);
                let cout = conv.weight.dims()[0];
                let mut bn = BatchNormConfig::new(cout).with_epsilon(1e-3).init(&device);
                let per = |mean: f64, std: f64| {
                    Tensor::<1>::random([cout], Distribution::Normal(mean, std), &device)
                };
                bn.gamma = Param::from_tensor(per(1.0, 0.5));
                bn.beta = Param::from_tensor(per(0.0, 1.0));
                bn.running_mean = RunningState::new(per(0.0, 1.0));
                bn.running_var = RunningState::new(per(0.0, 1.0).abs() + 0.05);
                let geom = applies(&conv, &x).expect("the fast path applies at inference");
                for act in ActKind::ALL {
                    let want = act.forward_generic(bn.forward(conv.forward(x.clone())));
                    let got = conv_bn_act(&conv, &bn, act, x.clone(), geom);
                    close(
                        &format!("{what} {act:?} on {threads} threads"),
                        &to_vec(got),
                        &to_vec(want),
                    );
                }
            }
        });
    }

    /// The training op on zero tensors of these shapes (`bias`: its length).
    fn train_op(
        device: &Device,
        x: [usize; 4],
        w: [usize; 4],
        bias: usize,
        (s, p): (usize, usize),
    ) -> Tensor<4> {
        let t4 = |shape: [usize; 4]| Tensor::<4>::zeros(shape, device).into_dispatch();
        let b = Tensor::<1>::zeros([bias], device).into_dispatch();
        Tensor::from_dispatch(<Dispatch as ConvTrainOps>::conv2d_train(
            t4(x),
            t4(w),
            b,
            s,
            p,
        ))
    }

    // Shapes that do not make the convolution are refused before any kernel reads them (the
    // kernels read the weight as Cout x Cin k k with Cin from x and k from one dimension).

    #[test]
    #[should_panic(expected = "takes 2 input channels, the input [1, 3, 8, 8] has 3")]
    fn weight_of_other_input_channels_is_refused() {
        train_op(&Device::flex(), [1, 3, 8, 8], [4, 2, 3, 3], 4, (1, 1));
    }

    #[test]
    #[should_panic(expected = "takes 4 input channels, the input [1, 3, 8, 8] has 3")]
    fn weight_of_other_input_channels_is_refused_under_autodiff() {
        train_op(
            &Device::flex().autodiff(),
            [1, 3, 8, 8],
            [4, 4, 3, 3],
            4,
            (1, 1),
        );
    }

    #[test]
    #[should_panic(expected = "the kernel must be square")]
    fn non_square_kernel_is_refused() {
        train_op(&Device::flex(), [1, 3, 8, 8], [4, 3, 3, 1], 4, (1, 1));
    }

    #[test]
    #[should_panic(expected = "the bias must be [4] (one value per output channel), got shape [3]")]
    fn bias_of_other_length_is_refused() {
        train_op(&Device::flex(), [1, 3, 8, 8], [4, 3, 3, 3], 3, (1, 1));
    }

    #[test]
    #[should_panic(expected = "the bias must be [4]")]
    fn bias_of_other_length_is_refused_under_autodiff() {
        train_op(
            &Device::flex().autodiff(),
            [1, 3, 8, 8],
            [4, 3, 3, 3],
            9,
            (1, 1),
        );
    }

    #[test]
    #[should_panic(expected = "kernel 5 larger than the padded input (2 + 2 x 1)")]
    fn kernel_larger_than_the_padded_input_is_refused() {
        train_op(&Device::flex(), [1, 3, 2, 8], [4, 3, 5, 5], 4, (1, 1));
    }

    #[test]
    #[should_panic(expected = "the stride must be positive")]
    fn stride_zero_is_refused() {
        train_op(&Device::flex(), [1, 3, 8, 8], [4, 3, 3, 3], 4, (0, 1));
    }

    #[test]
    #[should_panic(expected = "BN's gamma must be [4]")]
    fn bn_parameters_of_other_length_are_refused() {
        let device = Device::flex();
        let v = |n: usize| Tensor::<1>::ones([n], &device).into_dispatch();
        let t4 = |shape: [usize; 4]| Tensor::<4>::zeros(shape, &device).into_dispatch();
        <Dispatch as ConvInferOps>::conv2d_bn_act(
            t4([1, 3, 8, 8]),
            t4([4, 3, 3, 3]),
            v(4),
            v(2),
            v(4),
            v(4),
            v(4),
            1e-3,
            ActKind::Silu,
            1,
            1,
        );
    }

    #[test]
    #[should_panic(expected = "takes 2 input channels")]
    fn fused_inference_refuses_mismatched_weights() {
        let device = Device::flex();
        let v = |n: usize| Tensor::<1>::ones([n], &device).into_dispatch();
        let t4 = |shape: [usize; 4]| Tensor::<4>::zeros(shape, &device).into_dispatch();
        <Dispatch as ConvInferOps>::conv2d_bn_act(
            t4([1, 3, 8, 8]),
            t4([4, 2, 3, 3]),
            v(4),
            v(4),
            v(4),
            v(4),
            v(4),
            1e-3,
            ActKind::Silu,
            1,
            1,
        );
    }

    /// Output and the gradients of input and weight equal burn's conv for the kernels,
    /// strides and paddings the networks use, odd sizes and one image as well as several.
    #[test]
    fn matches_burns_conv_and_gradients() {
        let device = Device::flex().autodiff();
        for c in CASES {
            let (conv, x0, what) = case(c, &device);
            let (xa, xb) = (
                x0.clone().detach().require_grad(),
                x0.detach().require_grad(),
            );
            let geom = applies(&conv, &xa).expect("the fast path applies");
            let ya = conv2d(&conv, xa.clone(), geom);
            let yb = conv.forward(xb.clone());
            close(
                &format!("{what} y"),
                &to_vec(ya.clone()),
                &to_vec(yb.clone()),
            );
            let weights = Tensor::<4>::random(yb.dims(), Distribution::Normal(0.0, 1.0), &device);
            let ga = (ya * weights.clone()).sum().backward();
            let gb = (yb * weights).sum().backward();
            close(
                &format!("{what} dx"),
                &to_vec(xa.grad(&ga).unwrap()),
                &to_vec(xb.grad(&gb).unwrap()),
            );
            // Both graphs share the weight: each backward has its own gradients.
            close(
                &format!("{what} dW"),
                &to_vec(conv.weight.grad(&ga).unwrap()),
                &to_vec(conv.weight.grad(&gb).unwrap()),
            );
            if let Some(bias) = &conv.bias {
                close(
                    &format!("{what} dbias"),
                    &to_vec(bias.grad(&ga).unwrap()),
                    &to_vec(bias.grad(&gb).unwrap()),
                );
            }
        }
    }
}
