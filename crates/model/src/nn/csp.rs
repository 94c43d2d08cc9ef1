//! CSPDarknet's building blocks (YOLOv4): the residual unit and the CSP Resblock stage.

use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};

/// Configuration of a [`ResUnit`].
#[derive(Config, Debug)]
pub struct ResUnitConfig {
    /// Channels of the input and output.
    pub channels: usize,
    /// Width of the 1x1 bottleneck.
    pub hidden: usize,
    /// Activation of both convs.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// Darknet residual unit: `x + conv3x3(conv1x1(x))`. Shapes: `[B, C, H, W]` -> same.
#[derive(Module, Debug)]
pub struct ResUnit {
    /// 1x1 conv to the hidden width.
    pub cv1: ConvBnAct,
    /// 3x3 conv back to the unit's width.
    pub cv2: ConvBnAct,
}

impl ResUnitConfig {
    /// A unit `channels` wide with a `hidden`-wide bottleneck, Burn's default initialisation.
    pub fn init(&self, device: &Device) -> ResUnit {
        ResUnit {
            cv1: ConvBnActConfig::new(self.channels, self.hidden)
                .with_act(self.act)
                .init(device),
            cv2: ConvBnActConfig::new(self.hidden, self.channels)
                .with_kernel(3)
                .with_act(self.act)
                .init(device),
        }
    }
}

impl ResUnit {
    /// `[B, C, H, W]` -> same.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        x.clone() + self.cv2.forward(self.cv1.forward(x))
    }
}

/// Configuration of a [`CspStage`].
#[derive(Config, Debug)]
pub struct CspStageConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output (and of the downsampling conv).
    pub out_channels: usize,
    /// Residual units in the main path (CSPDarknet53: 1, 2, 8, 8, 4).
    pub blocks: usize,
    /// Darknet's first stage keeps full width in both CSP paths (and halves inside the
    /// residual units); later stages split into two halves.
    #[config(default = false)]
    pub first: bool,
    /// Activation of every conv in the stage.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// One CSP Resblock stage: a stride-2 conv, then Cross-Stage-Partial split: one path through
/// `blocks` residual units, the other a 1x1 shortcut, concatenated and fused by a 1x1 conv.
///
/// Shapes: `[B, in, H, W]` -> `[B, out, H/2, W/2]`.
#[derive(Module, Debug)]
pub struct CspStage {
    /// Stride-2 3x3 conv that halves the resolution.
    pub down: ConvBnAct,
    /// 1x1 conv into the residual path.
    pub split_main: ConvBnAct,
    /// 1x1 conv of the partial shortcut path.
    pub split_short: ConvBnAct,
    /// The residual units of the main path.
    pub blocks: Vec<ResUnit>,
    /// 1x1 transition conv after the residual units.
    pub post: ConvBnAct,
    /// 1x1 conv fusing `[main; shortcut]` to the stage's width.
    pub fuse: ConvBnAct,
}

impl CspStageConfig {
    /// Builds the stage with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> CspStage {
        let (c, act) = (self.out_channels, self.act);
        let part = if self.first { c } else { c / 2 };
        let hidden = if self.first { c / 2 } else { part };
        let cba = |i, o| ConvBnActConfig::new(i, o).with_act(act).init(device);
        CspStage {
            down: ConvBnActConfig::new(self.in_channels, c)
                .with_kernel(3)
                .with_stride(2)
                .with_act(act)
                .init(device),
            split_main: cba(c, part),
            split_short: cba(c, part),
            blocks: (0..self.blocks)
                .map(|_| ResUnitConfig::new(part, hidden).with_act(act).init(device))
                .collect(),
            post: cba(part, part),
            fuse: cba(2 * part, c),
        }
    }
}

impl CspStage {
    /// `[B, in, H, W]` -> `[B, out, H/2, W/2]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.down.forward(x);
        let short = self.split_short.forward(x.clone());
        let mut main = self.split_main.forward(x);
        for b in &self.blocks {
            main = b.forward(main);
        }
        let main = self.post.forward(main);
        self.fuse.forward(Tensor::cat(vec![main, short], 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_shapes() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([1, 16, 32, 24], &device);
        for first in [true, false] {
            let s = CspStageConfig::new(16, 32, 2)
                .with_first(first)
                .init(&device);
            assert_eq!(s.forward(x.clone()).dims(), [1, 32, 16, 12]);
            assert_eq!(s.blocks.len(), 2);
        }
    }
}
