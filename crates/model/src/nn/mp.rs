//! YOLOv7's MP downsampling module, and CA-YOLOv7's MP-2-CA: a max-pool path beside a
//! two-conv path (1x1, then 3x3 stride 2), with Coordinate Attention optionally at the end of
//! the two-conv path.

use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};
use super::coord_attention::{CoordAttention, CoordAttentionConfig};
use super::max_pool;

/// Configuration of an [`Mp`] (MP-1, MP-2, or MP-2-CA with `coord_attention`).
#[derive(Config, Debug)]
pub struct MpConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Width of each path; the output has twice this. MP-1 (backbone) uses `in / 2`, MP-2
    /// (neck) uses `in`.
    pub branch_channels: usize,
    /// CA-YOLOv7's change: Coordinate Attention at the end of the two-conv path.
    #[config(default = false)]
    pub coord_attention: bool,
    /// Activation of every conv in the module.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

/// YOLOv7's MP module: `cat[ca(conv3x3_s2(conv1x1(x))); conv1x1(maxpool2(x))]`.
/// Shapes: `[B, in, H, W]` -> `[B, 2 * branch, H/2, W/2]`.
#[derive(Module, Debug)]
pub struct Mp {
    /// 2x2 stride-2 max pool of the pooling path.
    pub pool: MaxPool2d,
    /// 1x1 conv after the pool.
    pub pool_conv: ConvBnAct,
    /// 1x1 conv opening the two-conv path.
    pub conv1: ConvBnAct,
    /// Stride-2 3x3 conv of the two-conv path.
    pub conv2: ConvBnAct,
    /// Coordinate Attention after `conv2` (MP-2-CA); `None` in plain YOLOv7.
    pub ca: Option<CoordAttention>,
}

impl MpConfig {
    /// Builds the module with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Mp {
        let (i, c, act) = (self.in_channels, self.branch_channels, self.act);
        Mp {
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            pool_conv: ConvBnActConfig::new(i, c).with_act(act).init(device),
            conv1: ConvBnActConfig::new(i, c).with_act(act).init(device),
            conv2: ConvBnActConfig::new(c, c)
                .with_kernel(3)
                .with_stride(2)
                .with_act(act)
                .init(device),
            ca: self
                .coord_attention
                .then(|| CoordAttentionConfig::new(c).init(device)),
        }
    }
}

impl Mp {
    /// `[B, in, H, W]` -> `[B, 2 * branch, H/2, W/2]`, the conv path first.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let pooled = self
            .pool_conv
            .forward(max_pool::forward(&self.pool, x.clone()));
        let mut conv = self.conv2.forward(self.conv1.forward(x));
        if let Some(ca) = &self.ca {
            conv = ca.forward(conv);
        }
        Tensor::cat(vec![conv, pooled], 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mp1_and_mp2_ca_shapes() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([2, 64, 16, 16], &device);
        let mp1 = MpConfig::new(64, 32).init(&device);
        assert_eq!(mp1.forward(x.clone()).dims(), [2, 64, 8, 8]);
        let mp2 = MpConfig::new(64, 64)
            .with_coord_attention(true)
            .init(&device);
        assert!(mp2.ca.is_some());
        assert_eq!(mp2.forward(x).dims(), [2, 128, 8, 8]);
    }
}
