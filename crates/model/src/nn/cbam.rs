//! CBAM (Woo et al., 2018), which AC-YOLO applies to the stride-4 backbone features before
//! they are fused: channel attention, then spatial attention, each multiplied in.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};

use super::conv::conv2d;

/// Configuration of a [`Cbam`].
#[derive(Config, Debug)]
pub struct CbamConfig {
    /// Channels of the input (and output).
    pub channels: usize,
    /// MLP reduction ratio of the channel attention.
    #[config(default = 16)]
    pub reduction: usize,
    /// Kernel side of the spatial attention's conv (the paper's 7).
    #[config(default = 7)]
    pub spatial_kernel: usize,
}

/// Channel attention: `sigmoid(MLP(avgpool(x)) + MLP(maxpool(x)))`, the MLP shared
/// (two 1x1 convs with a ReLU between). Shapes: `[B, C, H, W]` -> `[B, C, H, W]`.
#[derive(Module, Debug)]
pub struct ChannelAttention {
    /// First MLP layer, `C -> max(1, C / reduction)`.
    pub fc1: Conv2d,
    /// Second MLP layer, back to `C`.
    pub fc2: Conv2d,
}

/// Spatial attention: `sigmoid(conv7x7([mean_c(x); max_c(x)]))`.
/// Shapes: `[B, C, H, W]` -> `[B, C, H, W]`.
#[derive(Module, Debug)]
pub struct SpatialAttention {
    /// The `2 -> 1` conv over the channel-mean and channel-max maps.
    pub conv: Conv2d,
}

/// Channel attention followed by spatial attention. Shapes: `[B, C, H, W]` -> same.
#[derive(Module, Debug)]
pub struct Cbam {
    /// Applied first: which channels matter.
    pub channel: ChannelAttention,
    /// Applied second: where in the map.
    pub spatial: SpatialAttention,
}

impl CbamConfig {
    /// Builds both attentions with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Cbam {
        let hidden = (self.channels / self.reduction).max(1);
        let k = self.spatial_kernel;
        let p = k / 2;
        Cbam {
            channel: ChannelAttention {
                fc1: Conv2dConfig::new([self.channels, hidden], [1, 1]).init(device),
                fc2: Conv2dConfig::new([hidden, self.channels], [1, 1]).init(device),
            },
            spatial: SpatialAttention {
                conv: Conv2dConfig::new([2, 1], [k, k])
                    .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                    .init(device),
            },
        }
    }
}

impl ChannelAttention {
    /// The attention weights alone, `[B, C, 1, 1]`.
    pub fn weights(&self, x: &Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let flat = x.clone().reshape([b, c, h * w]);
        let avg = flat.clone().mean_dim(2).reshape([b, c, 1, 1]);
        let max = flat.max_dim(2).reshape([b, c, 1, 1]);
        let mlp = |t| conv2d(&self.fc2, relu(conv2d(&self.fc1, t)));
        sigmoid(mlp(avg) + mlp(max))
    }

    /// `x` scaled by its channel weights: `[B, C, H, W]` -> same.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let a = self.weights(&x);
        x * a
    }
}

impl SpatialAttention {
    /// The attention map alone, `[B, 1, H, W]`.
    pub fn weights(&self, x: &Tensor<4>) -> Tensor<4> {
        let avg = x.clone().mean_dim(1);
        let max = x.clone().max_dim(1);
        sigmoid(conv2d(&self.conv, Tensor::cat(vec![avg, max], 1)))
    }

    /// `x` scaled by its spatial map: `[B, C, H, W]` -> same.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let a = self.weights(&x);
        x * a
    }
}

impl Cbam {
    /// Channel then spatial attention: `[B, C, H, W]` -> same.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.spatial.forward(self.channel.forward(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testing::{set_conv, to_vec};

    fn sig(v: f32) -> f32 {
        1.0 / (1.0 + (-v).exp())
    }

    /// A 2-channel 2x2 input with hand-set weights, checked against the paper's equations
    /// evaluated by hand (in plain Rust arithmetic below).
    #[test]
    fn cbam_matches_hand_computation() {
        let device = Device::default();
        let mut m = CbamConfig::new(2)
            .with_reduction(2)
            .with_spatial_kernel(1)
            .init(&device);
        // MLP: hidden = 1. fc1: w = [0.5, -1.0], b = 0.1. fc2: w = [1.0, 2.0], b = [0.0, -0.5].
        m.channel.fc1 = set_conv(m.channel.fc1, &[0.5, -1.0], Some(&[0.1]), &device);
        m.channel.fc2 = set_conv(m.channel.fc2, &[1.0, 2.0], Some(&[0.0, -0.5]), &device);
        // Spatial 1x1 conv over [mean; max]: w = [1.0, -0.5], b = 0.2.
        m.spatial.conv = set_conv(m.spatial.conv, &[1.0, -0.5], Some(&[0.2]), &device);

        let xs = [1.0f32, 2.0, 3.0, 4.0, -1.0, 0.0, 2.0, 1.0]; // c0 then c1, row-major 2x2
        let x = Tensor::<4>::from_data(TensorData::new(xs.to_vec(), [1, 2, 2, 2]), &device);
        let got = to_vec(m.forward(x));

        // Channel attention by hand.
        let avg = [2.5f32, 0.5];
        let max = [4.0f32, 2.0];
        let mlp = |d: [f32; 2]| {
            let h = (0.5 * d[0] - 1.0 * d[1] + 0.1).max(0.0);
            [1.0 * h, 2.0 * h - 0.5]
        };
        let (a, b) = (mlp(avg), mlp(max));
        let ca = [sig(a[0] + b[0]), sig(a[1] + b[1])];
        let mut y = xs;
        for (i, v) in y.iter_mut().enumerate() {
            *v *= ca[i / 4];
        }
        // Spatial attention by hand.
        let mut want = y;
        for p in 0..4 {
            let (u, v) = (y[p], y[4 + p]);
            let s = sig(1.0 * (u + v) / 2.0 - 0.5 * u.max(v) + 0.2);
            want[p] = u * s;
            want[4 + p] = v * s;
        }
        for (g, w) in got.iter().zip(want.iter()) {
            assert!((g - w).abs() < 1e-5, "got {got:?} want {want:?}");
        }
    }

    #[test]
    fn shape_is_kept() {
        let device = Device::default();
        let m = CbamConfig::new(32).init(&device);
        let x = Tensor::<4>::random([2, 32, 9, 7], burn::tensor::Distribution::Default, &device);
        assert_eq!(m.forward(x).dims(), [2, 32, 9, 7]);
    }
}
