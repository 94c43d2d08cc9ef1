//! YOLOv7's RepConv (RepVGG-style) before each detection output: a 3x3 and a 1x1 conv (each
//! with BN) in parallel, plus a BN identity path when the shape is kept, summed then activated.

use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig, bn_act};

/// Configuration of a [`RepConv`].
#[derive(Config, Debug)]
pub struct RepConvConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output; the identity branch exists only when equal to the input's.
    pub out_channels: usize,
    /// Activation applied once to the sum of the branches.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

/// YOLOv7's RepConv. The branches stay apart at inference too: no re-parameterisation into
/// one 3x3 conv, so checkpoints keep the training layout.
///
/// Shapes: `[B, in, H, W]` -> `[B, out, H, W]`.
#[derive(Module, Debug)]
pub struct RepConv {
    /// 3x3 conv + BN branch (no activation).
    pub dense: ConvBnAct,
    /// 1x1 conv + BN branch (no activation).
    pub point: ConvBnAct,
    /// BN-only identity branch; present only when `in == out`.
    pub identity: Option<BatchNorm>,
    /// Activation applied once to the sum (not a parameter).
    #[module(skip)]
    pub act: ActKind,
}

impl RepConvConfig {
    /// Builds the branches with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> RepConv {
        let (i, o) = (self.in_channels, self.out_channels);
        // Branches are linear: the activation is applied once, after the sum.
        let branch = |k| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_act(ActKind::Identity)
                .init(device)
        };
        RepConv {
            dense: branch(3),
            point: branch(1),
            identity: (i == o).then(|| BatchNormConfig::new(i).init(device)),
            act: self.act,
        }
    }
}

impl RepConv {
    /// `[B, in, H, W]` -> `[B, out, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = self.dense.forward(x.clone()) + self.point.forward(x.clone());
        if let Some(bn) = &self.identity {
            y = y + bn_act(x, bn, ActKind::Identity);
        }
        self.act.forward(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([1, 8, 6, 6], &device);
        assert_eq!(
            RepConvConfig::new(8, 16)
                .with_act(ActKind::Silu)
                .init(&device)
                .forward(x.clone())
                .dims(),
            [1, 16, 6, 6]
        );
        let r = RepConvConfig::new(8, 8)
            .with_act(ActKind::Silu)
            .init(&device);
        assert!(r.identity.is_some());
        assert_eq!(r.forward(x).dims(), [1, 8, 6, 6]);
    }
}
