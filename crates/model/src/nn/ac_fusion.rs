//! AC-YOLO's AC network: each detection level is concatenated with context from its
//! neighbours, the level below brought down by a stride-2 conv and the level above brought up
//! by a stride-2 transposed conv, each with half the target level's channels.

use burn::nn::conv::{ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig, bn_act};
use crate::flops;

/// Configuration of a [`DeconvBnAct`].
#[derive(Config, Debug)]
pub struct DeconvBnActConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output.
    pub out_channels: usize,
    /// Activation after BN.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// Transposed conv (k2, s2) + BN + activation: an exact 2x learned upsampling.
/// Shapes: `[B, in, H, W]` -> `[B, out, 2H, 2W]`.
#[derive(Module, Debug)]
pub struct DeconvBnAct {
    /// The bias-free k2 s2 transposed convolution.
    pub deconv: ConvTranspose2d,
    /// Batch norm over the output channels (YOLOv5/v7 settings, as in [`ConvBnAct`]).
    pub bn: BatchNorm,
    /// Activation after BN (not a parameter).
    #[module(skip)]
    pub act: ActKind,
}

impl DeconvBnActConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> DeconvBnAct {
        DeconvBnAct {
            deconv: ConvTranspose2dConfig::new([self.in_channels, self.out_channels], [2, 2])
                .with_stride([2, 2])
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(self.out_channels)
                .with_epsilon(1e-3)
                .with_momentum(0.03)
                .init(device),
            act: self.act,
        }
    }
}

impl DeconvBnAct {
    /// `[B, in, H, W]` -> `[B, out, 2H, 2W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        flops::record_conv_transpose(&self.deconv.weight.dims(), &x.dims());
        bn_act(self.deconv.forward(x), &self.bn, self.act)
    }
}

/// Configuration of an [`AcFusion`] for one detection level.
#[derive(Config, Debug)]
pub struct AcFusionConfig {
    /// Channels of the target level.
    pub channels: usize,
    /// Channels of the level below (stride / 2), when there is one.
    pub below: Option<usize>,
    /// Channels of the level above (stride * 2), when there is one.
    pub above: Option<usize>,
    /// Activation of both context convs.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// The AC network at one level: the level's map concatenated with context from its
/// neighbours, each resampled to the level's size at half its width.
///
/// Shapes: target `[B, C, H, W]`, below `[B, Cb, 2H, 2W]`, above `[B, Ca, H/2, W/2]` ->
/// `[B, C + C/2 * (sides present), H, W]`, ordered `[target; from below; from above]`.
#[derive(Module, Debug)]
pub struct AcFusion {
    /// Stride-2 3x3 conv bringing the finer level down; `None` at the lowest level.
    pub from_below: Option<ConvBnAct>,
    /// Stride-2 transposed conv bringing the coarser level up; `None` at the top level.
    pub from_above: Option<DeconvBnAct>,
}

impl AcFusionConfig {
    /// Builds the context convs for the sides that exist.
    pub fn init(&self, device: &Device) -> AcFusion {
        let half = (self.channels / 2).max(1);
        AcFusion {
            from_below: self.below.map(|c| {
                ConvBnActConfig::new(c, half)
                    .with_kernel(3)
                    .with_stride(2)
                    .with_act(self.act)
                    .init(device)
            }),
            from_above: self.above.map(|c| {
                DeconvBnActConfig::new(c, half)
                    .with_act(self.act)
                    .init(device)
            }),
        }
    }

    /// Channels of the fused output: `C + C/2` per side present.
    pub fn out_channels(&self) -> usize {
        let half = (self.channels / 2).max(1);
        self.channels + half * (self.below.is_some() as usize + self.above.is_some() as usize)
    }
}

impl AcFusion {
    /// Concatenates `[target; from below; from above]` along channels. A side is left out
    /// when either its module or its map is missing.
    pub fn forward(
        &self,
        target: Tensor<4>,
        below: Option<Tensor<4>>,
        above: Option<Tensor<4>>,
    ) -> Tensor<4> {
        let mut parts = vec![target];
        if let (Some(m), Some(x)) = (&self.from_below, below) {
            parts.push(m.forward(x));
        }
        if let (Some(m), Some(x)) = (&self.from_above, above) {
            parts.push(m.forward(x));
        }
        Tensor::cat(parts, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn middle_and_edge_levels() {
        let device = Device::default();
        // P3 (128 ch, 20x20) with P2 below (64 ch, 40x40) and P4 above (256 ch, 10x10).
        let cfg = AcFusionConfig::new(128)
            .with_below(Some(64))
            .with_above(Some(256));
        let m = cfg.init(&device);
        let y = m.forward(
            Tensor::zeros([2, 128, 20, 20], &device),
            Some(Tensor::zeros([2, 64, 40, 40], &device)),
            Some(Tensor::zeros([2, 256, 10, 10], &device)),
        );
        assert_eq!(y.dims(), [2, cfg.out_channels(), 20, 20]);
        assert_eq!(cfg.out_channels(), 256);
        // The top level has only the level below.
        let cfg = AcFusionConfig::new(256).with_below(Some(128));
        let m = cfg.init(&device);
        assert!(m.from_above.is_none());
        let y = m.forward(
            Tensor::zeros([1, 256, 10, 10], &device),
            Some(Tensor::zeros([1, 128, 20, 20], &device)),
            None,
        );
        assert_eq!(y.dims(), [1, 384, 10, 10]);
    }
}
