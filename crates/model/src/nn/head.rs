//! The anchor-based detection head shared by both families: a 1x1 conv per level to
//! `anchors * (5 + classes)` channels, with YOLOv7's IDetect implicit knowledge optional.

use burn::module::Param;
use burn::nn::Initializer;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;

use super::conv::conv2d;

/// ImplicitA (a learned per-channel offset added to the input) and ImplicitM (a learned
/// per-channel scale on the output), YOLOv7's IDetect.
#[derive(Module, Debug)]
pub struct Implicit {
    /// ImplicitA, `[1, in, 1, 1]`, zeros at start.
    pub add: Param<Tensor<4>>,
    /// ImplicitM, `[1, 3 * (5 + nc), 1, 1]`, ones at start.
    pub mul: Param<Tensor<4>>,
}

/// Configuration of a [`DetectHead`].
#[derive(Config, Debug)]
pub struct DetectHeadConfig {
    /// Channels of each input level, lowest first.
    pub in_channels: Vec<usize>,
    /// Stride of each input level, lowest first (sets the objectness prior).
    pub strides: Vec<usize>,
    /// Classes the head predicts.
    #[config(default = 1)]
    pub num_classes: usize,
    /// IDetect's ImplicitA/M (YOLOv7).
    #[config(default = false)]
    pub implicit: bool,
}

/// The detection head: one 1x1 output conv per level.
///
/// Shapes: level `i` `[B, in_i, H_i, W_i]` -> `[B, 3 * (5 + nc), H_i, W_i]`, channel
/// `a * (5 + nc) + k` holding anchor `a`'s field `k` (x, y, w, h, obj, classes...).
#[derive(Module, Debug)]
pub struct DetectHead {
    /// The 1x1 output conv of each level, lowest first, biases set to YOLOv5's prior.
    pub outs: Vec<Conv2d>,
    /// IDetect's implicit parameters per level; empty when the head has none.
    pub implicit: Vec<Implicit>,
}

/// Anchors per level in both papers (so channels per level are `3 * (5 + nc)`).
pub const ANCHORS_PER_LEVEL: usize = 3;

impl DetectHeadConfig {
    /// The head with Burn's default initialisation and YOLOv5's bias prior.
    pub fn init(&self, device: &Device) -> DetectHead {
        let (in_channels, strides) = (&self.in_channels, &self.strides);
        let num_classes = self.num_classes;
        let no = 5 + num_classes;
        let c_out = ANCHORS_PER_LEVEL * no;
        let outs = in_channels
            .iter()
            .zip(strides)
            .map(|(&c, &s)| {
                let mut conv = Conv2dConfig::new([c, c_out], [1, 1]).init(device);
                // YOLOv5's prior: about 8 objects per 640 image at each level, and class
                // probability 0.6 / nc, so early training is not swamped by the loss of
                // thousands of confident background cells.
                let obj = (8.0 / (640.0 / s as f64).powi(2)).ln();
                let cls = (0.6 / (num_classes as f64 - 0.99)).ln();
                let bias: Vec<f32> = (0..c_out)
                    .map(|k| match k % no {
                        4 => obj as f32,
                        j if j >= 5 => cls as f32,
                        _ => 0.0,
                    })
                    .collect();
                conv.bias = Some(Param::from_tensor(Tensor::from_data(
                    TensorData::new(bias, [c_out]),
                    device,
                )));
                conv
            })
            .collect();
        let implicit = if self.implicit {
            in_channels
                .iter()
                .map(|&c| Implicit {
                    add: Initializer::Zeros.init([1, c, 1, 1], device),
                    mul: Initializer::Ones.init([1, c_out, 1, 1], device),
                })
                .collect()
        } else {
            vec![]
        };
        DetectHead { outs, implicit }
    }
}

impl DetectHead {
    /// One map per level, in the order given:
    /// `[B, in_i, H_i, W_i]` -> `[B, 3 * (5 + nc), H_i, W_i]`.
    pub fn forward(&self, xs: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        xs.into_iter()
            .enumerate()
            .map(|(i, x)| match self.implicit.get(i) {
                Some(im) => conv2d(&self.outs[i], x + im.add.val()) * im.mul.val(),
                None => conv2d(&self.outs[i], x),
            })
            .collect()
    }
}
