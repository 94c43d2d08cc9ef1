//! Activation selector: the papers switch between Mish (AC-YOLO), LeakyReLU (YOLOv4's neck,
//! darknet), SiLU (YOLOv7) and ReLU6 / hard-swish (MobileNet), so it is a config value.

use burn::prelude::*;
use burn::tensor::activation;
use serde::{Deserialize, Serialize};

/// Which non-linearity a block applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ActKind {
    #[default]
    Mish,
    /// LeakyReLU with darknet's slope 0.1.
    Leaky,
    Silu,
    Relu,
    Relu6,
    HardSwish,
    Identity,
}

impl ActKind {
    /// Applies the activation element-wise. Shapes: `[...]` -> `[...]`.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self {
            ActKind::Mish => activation::mish(x),
            ActKind::Leaky => activation::leaky_relu(x, 0.1),
            ActKind::Silu => activation::silu(x),
            ActKind::Relu => activation::relu(x),
            ActKind::Relu6 => activation::relu6(x),
            ActKind::HardSwish => activation::hard_swish(x),
            ActKind::Identity => x,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
