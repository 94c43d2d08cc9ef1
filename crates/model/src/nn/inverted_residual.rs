//! MobileNetV2's inverted residual block, for CA-YOLOv7's lightweight backbone option.

use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};

/// Configuration of an [`InvertedResidual`]: one entry of MobileNetV2's (t, c, n, s) table.
#[derive(Config, Debug)]
pub struct InvertedResidualConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output (the table's c).
    pub out_channels: usize,
    /// Stride of the depthwise conv (the table's s on a row's first block, else 1).
    pub stride: usize,
    /// Expansion ratio t of the MobileNetV2 table.
    pub expand: usize,
    /// Activation of the expand and depthwise convs (the projection is linear).
    #[config(default = "ActKind::Relu6")]
    pub act: ActKind,
}

/// 1x1 expand (skipped when t = 1), 3x3 depthwise (stride s), 1x1 linear projection, and a
/// residual when the shape is kept. Shapes: `[B, in, H, W]` -> `[B, out, H/s, W/s]`.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    /// 1x1 conv to `t * in` channels; `None` when t = 1.
    pub expand: Option<ConvBnAct>,
    /// 3x3 depthwise conv carrying the stride.
    pub depthwise: ConvBnAct,
    /// 1x1 linear projection to the output width.
    pub project: ConvBnAct,
    /// Whether the input is added back (stride 1 and equal widths).
    #[module(skip)]
    pub residual: bool,
}

impl InvertedResidualConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> InvertedResidual {
        let hidden = self.in_channels * self.expand;
        InvertedResidual {
            expand: (self.expand != 1).then(|| {
                ConvBnActConfig::new(self.in_channels, hidden)
                    .with_act(self.act)
                    .init(device)
            }),
            depthwise: ConvBnActConfig::new(hidden, hidden)
                .with_kernel(3)
                .with_stride(self.stride)
                .with_groups(hidden)
                .with_act(self.act)
                .init(device),
            project: ConvBnActConfig::new(hidden, self.out_channels)
                .with_act(ActKind::Identity)
                .init(device),
            residual: self.stride == 1 && self.in_channels == self.out_channels,
        }
    }
}

impl InvertedResidual {
    /// `[B, in, H, W]` -> `[B, out, H/s, W/s]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = x.clone();
        if let Some(e) = &self.expand {
            y = e.forward(y);
        }
        let y = self.project.forward(self.depthwise.forward(y));
        if self.residual { x + y } else { y }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_residual() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([1, 16, 12, 12], &device);
        let b = InvertedResidualConfig::new(16, 16, 1, 6).init(&device);
        assert!(b.residual);
        assert_eq!(b.forward(x.clone()).dims(), [1, 16, 12, 12]);
        let b = InvertedResidualConfig::new(16, 24, 2, 1).init(&device);
        assert!(!b.residual && b.expand.is_none());
        assert_eq!(b.forward(x).dims(), [1, 24, 6, 6]);
    }
}
