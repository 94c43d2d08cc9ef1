//! Activation selector: the papers switch between Mish (AC-YOLO), LeakyReLU (YOLOv4's neck,
//! darknet), SiLU (YOLOv7) and ReLU6 / hard-swish (MobileNet), so it is a config value.

pub use super::act_kind::ActKind;
use super::{fused, fused_train};
use burn::prelude::*;
use burn::tensor::activation;

impl ActKind {
    /// Applies the activation element-wise. Shapes: `[...]` -> `[...]`.
    ///
    /// Without autodiff (inference) this is one in-place pass ([`fused::act`]); in training on
    /// Flex one autodiff op with its own backward ([`fused_train::act`]); else burn's ops
    /// ([`Self::forward_generic`]).
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self {
            ActKind::Identity => x,
            _ if fused::applies(&x) => fused::act(x, *self),
            _ if fused_train::applies(&x) => fused_train::act(x, *self),
            _ => self.forward_generic(x),
        }
    }

    /// The activation composed of burn's tensor ops (any backend, differentiable).
    pub fn forward_generic<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self {
            ActKind::Mish => mish(x),
            ActKind::Leaky => activation::leaky_relu(x, 0.1),
            ActKind::Silu => silu(x),
            ActKind::Relu => activation::relu(x),
            ActKind::Relu6 => activation::relu6(x),
            ActKind::HardSwish => activation::hard_swish(x),
            ActKind::Identity => x,
        }
    }
}

/// Mish `x * tanh(softplus(x))` in the closed form `x * n / (n + 2)`, `n = e^x (e^x + 2)`
/// (since `tanh(ln(1 + e^x)) = ((1 + e^x)^2 - 1) / ((1 + e^x)^2 + 1)`): one `exp` and four
/// cheap element-wise ops instead of burn's softplus + tanh chain, which measured about 5x
/// slower on Flex (the backward pass is composed of the same cheap ops). `x` is clamped at 20
/// inside the exponential only, where `n / (n + 2)` is 1 to f32 precision.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let e = x.clone().clamp_max(20.0).exp();
    let n = e.clone() * (e + 2.0);
    x * n.clone() / (n + 2.0)
}

/// SiLU `x * sigmoid(x)` as `x / (1 + e^-x)`; `-x` is clamped at 80 so `e^-x` stays finite.
pub fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone() / (x.neg().clamp_max(80.0).exp() + 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_forms_match_burns_mish_and_silu_with_gradients() {
        let device = Device::flex().autodiff();
        let v: Vec<f32> = (0..400).map(|i| (i as f32 - 200.0) * 0.25).collect(); // -50..50
        let x = || Tensor::<1>::from_floats(v.as_slice(), &device).require_grad();
        for (ours, theirs) in [
            (
                mish as fn(Tensor<1>) -> Tensor<1>,
                activation::mish as fn(Tensor<1>) -> Tensor<1>,
            ),
            (silu, activation::silu),
        ] {
            let (a, b) = (x(), x());
            let (ya, yb) = (ours(a.clone()), theirs(b.clone()));
            let ga = ya.clone().sum().backward();
            let gb = yb.clone().sum().backward();
            let diff =
                |p: Tensor<1>, q: Tensor<1>| -> f32 { (p - q).abs().max().into_scalar::<f32>() };
            assert!(diff(ya, yb) < 1e-5);
            assert!(diff(a.grad(&ga).unwrap(), b.grad(&gb).unwrap()) < 1e-4);
        }
    }

    #[test]
    fn mish_and_leaky_match_closed_forms() {
        let device = Device::default();
        let xs = [-2.0f32, -0.5, 0.0, 0.7, 3.0];
        let x = Tensor::<1>::from_floats(xs, &device);
        let mish: Vec<f32> = ActKind::Mish
            .forward(x.clone())
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        let leaky: Vec<f32> = ActKind::Leaky
            .forward(x)
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        for (i, &v) in xs.iter().enumerate() {
            let m = v * (1.0 + v.exp()).ln().tanh();
            assert!((mish[i] - m).abs() < 1e-5, "mish({v}) = {} != {m}", mish[i]);
            let l = if v > 0.0 { v } else { 0.1 * v };
            assert!((leaky[i] - l).abs() < 1e-6);
        }
    }
}
