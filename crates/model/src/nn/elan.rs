//! YOLOv7's Efficient Layer Aggregation blocks: the backbone's E-ELAN and the neck's ELAN-H,
//! one module with two settings (which chain outputs are kept, and the chain's width).

use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};

/// Configuration of an [`Elan`] (E-ELAN in the backbone, ELAN-H with `head` in the neck).
#[derive(Config, Debug)]
pub struct ElanConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Width of the two 1x1 entry convs.
    pub hidden_channels: usize,
    /// Channels of the output (the final 1x1 conv).
    pub out_channels: usize,
    /// Number of 3x3 convs in the chain (YOLOv7: 4).
    #[config(default = 4)]
    pub depth: usize,
    /// Backbone E-ELAN keeps every second chain output at full width; the neck's ELAN-H keeps
    /// every output with a chain at half width.
    #[config(default = false)]
    pub head: bool,
    /// Activation of every conv in the block.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

/// `out(cat[kept chain outputs (last first); cv2(x); cv1(x)])` where the chain of 3x3 convs
/// starts from `cv2(x)`. Shapes: `[B, in, H, W]` -> `[B, out, H, W]`.
#[derive(Module, Debug)]
pub struct Elan {
    /// 1x1 entry conv whose output goes straight to the concatenation.
    pub cv1: ConvBnAct,
    /// 1x1 entry conv that starts the chain.
    pub cv2: ConvBnAct,
    /// The 3x3 convs, each fed the previous one's output.
    pub chain: Vec<ConvBnAct>,
    /// 1x1 conv fusing the concatenation to the output width.
    pub out: ConvBnAct,
    /// A chain output is kept when its distance from the last is a multiple of this
    /// (2 for E-ELAN, 1 for ELAN-H).
    #[module(skip)]
    pub keep_every: usize,
}

impl ElanConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Elan {
        let h = self.hidden_channels;
        let w = if self.head { (h / 2).max(1) } else { h };
        let act = self.act;
        let keep_every = if self.head { 1 } else { 2 };
        let chain: Vec<ConvBnAct> = (0..self.depth)
            .map(|i| {
                ConvBnActConfig::new(if i == 0 { h } else { w }, w)
                    .with_kernel(3)
                    .with_act(act)
                    .init(device)
            })
            .collect();
        let kept = (0..self.depth)
            .filter(|i| (self.depth - 1 - i).is_multiple_of(keep_every))
            .count();
        let cat = 2 * h + kept * w;
        Elan {
            cv1: ConvBnActConfig::new(self.in_channels, h)
                .with_act(act)
                .init(device),
            cv2: ConvBnActConfig::new(self.in_channels, h)
                .with_act(act)
                .init(device),
            chain,
            out: ConvBnActConfig::new(cat, self.out_channels)
                .with_act(act)
                .init(device),
            keep_every,
        }
    }
}

impl Elan {
    /// `[B, in, H, W]` -> `[B, out, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let a = self.cv1.forward(x.clone());
        let b = self.cv2.forward(x);
        let n = self.chain.len();
        let mut parts = Vec::with_capacity(n + 2);
        let mut y = b.clone();
        for (i, c) in self.chain.iter().enumerate() {
            y = c.forward(y);
            if (n - 1 - i).is_multiple_of(self.keep_every) {
                parts.push(y.clone());
            }
        }
        parts.reverse();
        parts.push(b);
        parts.push(a);
        self.out.forward(Tensor::cat(parts, 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backbone_and_head_widths_follow_yolov7() {
        let device = Device::default();
        // Backbone layer 4-11 of yolov7.yaml: 128 -> (64 x 4 kept) -> 256.
        let e = ElanConfig::new(128, 64, 256).init(&device);
        assert_eq!(e.out.conv.weight.dims()[1], 4 * 64);
        // Neck layers 56-63: 512 -> (256, 256, 4 x 128) = 1024 -> 256.
        let h = ElanConfig::new(512, 256, 256).with_head(true).init(&device);
        assert_eq!(h.out.conv.weight.dims()[1], 1024);
        let x = Tensor::<4>::zeros([1, 128, 8, 8], &device);
        assert_eq!(e.forward(x).dims(), [1, 256, 8, 8]);
        let x = Tensor::<4>::zeros([1, 512, 4, 4], &device);
        assert_eq!(h.forward(x).dims(), [1, 256, 4, 4]);
    }
}
