//! Coordinate Attention (Hou et al., CVPR 2021), which CA-YOLOv7 places in the two-conv branch
//! of the MP-2 downsampling module: attention factorised along H and along W, so the weights
//! keep the position of the fruit in each direction.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;

use super::act::ActKind;
use super::conv::{bn_act, conv2d};

/// Configuration of a [`CoordAttention`].
#[derive(Config, Debug)]
pub struct CoordAttentionConfig {
    /// Channels of the input (and output).
    pub channels: usize,
    /// Reduction ratio of the shared 1x1 conv (the paper's 32; never below 8 channels).
    #[config(default = 32)]
    pub reduction: usize,
    /// The paper's hard-swish; selectable for ablations.
    #[config(default = "ActKind::HardSwish")]
    pub act: ActKind,
}

/// `x * a_h * a_w` with
/// `[z_h; z_w] = act(bn(conv1x1([avgpool_W(x); avgpool_H(x)])))`,
/// `a_h = sigmoid(conv_h(z_h))`, `a_w = sigmoid(conv_w(z_w))`.
///
/// Shapes: `[B, C, H, W]` -> `[B, C, H, W]`; internally `[B, mip, H + W, 1]`,
/// `mip = max(8, C / reduction)`.
#[derive(Module, Debug)]
pub struct CoordAttention {
    /// Shared `C -> mip` 1x1 conv over both pooled directions at once.
    pub conv1: Conv2d,
    /// Batch norm after `conv1`.
    pub bn: BatchNorm,
    /// `mip -> C` 1x1 conv giving the attention along H.
    pub conv_h: Conv2d,
    /// `mip -> C` 1x1 conv giving the attention along W.
    pub conv_w: Conv2d,
    /// Non-linearity after `bn` (not a parameter).
    #[module(skip)]
    pub act: ActKind,
}

impl CoordAttentionConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> CoordAttention {
        let mip = (self.channels / self.reduction).max(8);
        CoordAttention {
            conv1: Conv2dConfig::new([self.channels, mip], [1, 1]).init(device),
            // Burn's (= PyTorch's) BN defaults, eps 1e-5 and momentum 0.1, as the CA reference
            // code; YOLOv7's initialize_weights would set 1e-3 / 0.03 (docs/model-choices.md).
            bn: BatchNormConfig::new(mip).init(device),
            conv_h: Conv2dConfig::new([mip, self.channels], [1, 1]).init(device),
            conv_w: Conv2dConfig::new([mip, self.channels], [1, 1]).init(device),
            act: self.act,
        }
    }
}

impl CoordAttention {
    /// `[B, C, H, W]` -> `[B, C, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let pool_h = x.clone().mean_dim(3); // [B, C, H, 1]
        let pool_w = x.clone().mean_dim(2).swap_dims(2, 3); // [B, C, W, 1]
        let z = conv2d(&self.conv1, Tensor::cat(vec![pool_h, pool_w], 2));
        let z = bn_act(z, &self.bn, self.act);
        let mip = z.dims()[1];
        let z_h = z.clone().narrow(2, 0, h);
        let z_w = z.narrow(2, h, w).swap_dims(2, 3); // [B, mip, 1, W]
        debug_assert_eq!(z_w.dims(), [b, mip, 1, w]);
        let a_h = sigmoid(conv2d(&self.conv_h, z_h));
        let a_w = sigmoid(conv2d(&self.conv_w, z_w));
        debug_assert_eq!(a_h.dims(), [b, c, h, 1]);
        x * a_h * a_w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::testing::{set_conv, to_vec};

    fn sig(v: f32) -> f32 {
        1.0 / (1.0 + (-v).exp())
    }

    /// One channel, 2x3 input, identity non-linearity, hand-set 1x1 weights; BN at its initial
    /// running statistics (mean 0, var 1) divides by sqrt(1 + eps).
    #[test]
    fn matches_hand_computation() {
        let device = Device::default();
        let mut m = CoordAttentionConfig::new(1)
            .with_act(ActKind::Identity)
            .init(&device);
        let mip = 8;
        // conv1: channel 0 of mip gets weight 2, the others 0; bias 0.5 everywhere.
        let mut w1 = vec![0.0f32; mip];
        w1[0] = 2.0;
        m.conv1 = set_conv(m.conv1, &w1, Some(&vec![0.5; mip]), &device);
        let mut wh = vec![0.0f32; mip];
        wh[0] = 1.0;
        wh[1] = -1.0;
        m.conv_h = set_conv(m.conv_h, &wh, Some(&[0.1]), &device);
        let mut ww = vec![0.0f32; mip];
        ww[0] = -0.5;
        m.conv_w = set_conv(m.conv_w, &ww, Some(&[0.0]), &device);

        let xs = [1.0f32, 2.0, 3.0, -1.0, 0.0, 4.0]; // H=2, W=3
        let x = Tensor::<4>::from_data(TensorData::new(xs.to_vec(), [1, 1, 2, 3]), &device);
        let got = to_vec(m.forward(x));

        let bn = |v: f32| v / (1.0f32 + 1e-5).sqrt();
        let row_mean = [2.0f32, 1.0];
        let col_mean = [0.0f32, 1.0, 3.5];
        // z channel 0 = bn(2 * pool + 0.5), channel 1 = bn(0.5); a_h uses both.
        let a_h: Vec<f32> = row_mean
            .iter()
            .map(|&p| sig(bn(2.0 * p + 0.5) - bn(0.5) + 0.1))
            .collect();
        let a_w: Vec<f32> = col_mean
            .iter()
            .map(|&p| sig(-0.5 * bn(2.0 * p + 0.5)))
            .collect();
        for i in 0..2 {
            for j in 0..3 {
                let want = xs[i * 3 + j] * a_h[i] * a_w[j];
                let g = got[i * 3 + j];
                assert!((g - want).abs() < 1e-5, "({i},{j}): {g} vs {want}");
            }
        }
    }

    #[test]
    fn shape_is_kept() {
        let device = Device::default();
        let m = CoordAttentionConfig::new(64).init(&device);
        let x = Tensor::<4>::random([2, 64, 5, 11], burn::tensor::Distribution::Default, &device);
        assert_eq!(m.forward(x).dims(), [2, 64, 5, 11]);
    }
}
