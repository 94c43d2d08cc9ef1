//! MobileNetV2's inverted residual block, for CA-YOLOv7's lightweight backbone option.

use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};

#[derive(Config, Debug)]
pub struct InvertedResidualConfig {
    pub in_channels: usize,
    pub out_channels: usize,
    pub stride: usize,
    /// Expansion ratio t of the MobileNetV2 table.
    pub expand: usize,
    #[config(default = "ActKind::Relu6")]
    pub act: ActKind,
}

/// 1x1 expand (skipped when t = 1), 3x3 depthwise (stride s), 1x1 linear projection, and a
/// residual when the shape is kept. Shapes: `[B, in, H, W]` -> `[B, out, H/s, W/s]`.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    pub expand: Option<ConvBnAct>,
    pub depthwise: ConvBnAct,
    pub project: ConvBnAct,
    #[module(skip)]
    pub residual: bool,
}

impl InvertedResidualConfig {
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
