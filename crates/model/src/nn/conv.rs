//! Conv + BatchNorm + activation: the unit every YOLO is built from (darknet's
//! "convolutional" layer, YOLOv7's `Conv`, AC-YOLO's CBM when the activation is Mish).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;

use super::act::ActKind;
use super::{conv_train, depthwise, fused, fused_train};
use crate::flops;

/// Configuration of a [`ConvBnAct`].
#[derive(Config, Debug)]
pub struct ConvBnActConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output (the conv's filters).
    pub out_channels: usize,
    /// Square kernel side; the padding is `kernel / 2`.
    #[config(default = 1)]
    pub kernel: usize,
    /// Stride in both directions (2 for the downsampling convs).
    #[config(default = 1)]
    pub stride: usize,
    /// Conv groups (`in_channels` for MobileNetV2's depthwise conv).
    #[config(default = 1)]
    pub groups: usize,
    /// Activation after BN: Mish in CSPDarknet (CBM), Leaky in YOLOv4's neck, SiLU in YOLOv7.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// `act(bn(conv(x)))` with "same" padding (k/2), no conv bias (BN has one).
///
/// Shapes: `[B, in, H, W]` -> `[B, out, ceil(H/stride), ceil(W/stride)]`.
#[derive(Module, Debug)]
pub struct ConvBnAct {
    /// The bias-free convolution.
    pub conv: Conv2d,
    /// Batch norm over the conv's output channels.
    pub bn: BatchNorm,
    /// Activation applied after BN (not a parameter: not saved in checkpoints).
    #[module(skip)]
    pub act: ActKind,
}

impl ConvBnActConfig {
    /// Builds the block with Burn's default initialisation and YOLOv5/v7's BN settings.
    pub fn init(&self, device: &Device) -> ConvBnAct {
        let pad = self.kernel / 2;
        let conv = Conv2dConfig::new(
            [self.in_channels, self.out_channels],
            [self.kernel, self.kernel],
        )
        .with_stride([self.stride, self.stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_groups(self.groups)
        .with_bias(false)
        .init(device);
        // YOLOv5/v7's BN settings (PyTorch momentum 0.03, eps 1e-3): steadier running stats
        // with the small batches a CPU affords.
        let bn = BatchNormConfig::new(self.out_channels)
            .with_epsilon(1e-3)
            .with_momentum(0.03)
            .init(device);
        ConvBnAct {
            conv,
            bn,
            act: self.act,
        }
    }
}

impl ConvBnAct {
    /// `[B, in, H, W]` -> `[B, out, ceil(H/stride), ceil(W/stride)]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        // Inference on Flex: BN and the activation applied inside the conv's op.
        if let Some(geom) = depthwise::applies(&self.conv, &x) {
            let y = depthwise::conv_bn_act(&self.conv, &self.bn, self.act, x, geom);
            flops::record_conv(&self.conv.weight.dims(), &y.dims());
            return y;
        }
        if fused::applies(&x)
            && let Some(geom) = conv_train::applies(&self.conv, &x)
        {
            let y = conv_train::conv_bn_act(&self.conv, &self.bn, self.act, x, geom);
            flops::record_conv(&self.conv.weight.dims(), &y.dims());
            return y;
        }
        bn_act(conv2d(&self.conv, x), &self.bn, self.act)
    }

    /// Channels of the output, read from the conv's weight.
    pub fn out_channels(&self) -> usize {
        self.conv.weight.dims()[0]
    }
}

/// `act(bn(x))` by the fastest path that applies: without autodiff (inference) one in-place
/// pass with BN's running statistics ([`fused::bn_act`]); in training on Flex one autodiff op
/// with its own backward ([`fused_train::bn_act`]); else burn's ops (other backends, or a
/// frozen BN on the training device, which burn runs with its running statistics).
///
/// Shapes: `[B, C, ...]` -> `[B, C, ...]`.
pub fn bn_act<const D: usize>(x: Tensor<D>, bn: &BatchNorm, act: ActKind) -> Tensor<D> {
    if fused::applies(&x) {
        return fused::bn_act(x, bn, act);
    }
    if fused_train::applies(&x) && bn.training.is_enabled() {
        return fused_train::bn_act(x, bn, act);
    }
    act.forward(bn.forward(x))
}

/// A plain convolution that also reports its FLOPs to [`flops`] when counting.
///
/// On Flex a conv of one group without dilation runs as an op of its own ([`conv_train`]:
/// NCHW im2col + GEMM, with its own backward in training); otherwise burn's.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let y = match conv_train::applies(conv, &x) {
        Some(geom) => conv_train::conv2d(conv, x, geom),
        None => conv.forward(x),
    };
    flops::record_conv(&conv.weight.dims(), &y.dims());
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_same_and_strided() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([2, 3, 17, 16], &device);
        let c = ConvBnActConfig::new(3, 8).with_kernel(3).init(&device);
        assert_eq!(c.forward(x.clone()).dims(), [2, 8, 17, 16]);
        let c = ConvBnActConfig::new(3, 8)
            .with_kernel(3)
            .with_stride(2)
            .init(&device);
        assert_eq!(c.forward(x).dims(), [2, 8, 9, 8]);
    }
}
