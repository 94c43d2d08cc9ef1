//! Spatial pyramid pooling: YOLOv4's SPP block and YOLOv7's SPPCSPC.

use burn::nn::PaddingConfig2d;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::prelude::*;

use super::act::ActKind;
use super::conv::{ConvBnAct, ConvBnActConfig};
use super::max_pool;

/// The pooling kernels of both papers.
pub const SPP_KERNELS: [usize; 3] = [5, 9, 13];

fn pools() -> Vec<MaxPool2d> {
    SPP_KERNELS
        .iter()
        .map(|&k| {
            MaxPool2dConfig::new([k, k])
                .with_strides([1, 1])
                .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
                .init()
        })
        .collect()
}

/// `[x; pool5(x); pool9(x); pool13(x)]`. Shapes: `[B, C, H, W]` -> `[B, 4C, H, W]`.
///
/// The 9 and 13 pools are computed as the 5 pool applied twice and three times (YOLOv5's
/// SPPF): a stride-1 max over a window of 5 of a max over 5 is the max over 9, padding
/// included, so the values are the same at 75 instead of 275 comparisons per output (the 13
/// pool was 16 % of ac-yolo-n's forward).
fn pyramid(pools: &[MaxPool2d], x: Tensor<4>) -> Tensor<4> {
    debug_assert_eq!(SPP_KERNELS, [5, 9, 13]);
    let p5 = |x: Tensor<4>| max_pool::forward(&pools[0], x);
    let a = p5(x.clone());
    let b = p5(a.clone());
    let c = p5(b.clone());
    Tensor::cat(vec![x, a, b, c], 1)
}

/// Configuration of an [`SppBlock`].
#[derive(Config, Debug)]
pub struct SppBlockConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output (the 3x3 convs run at twice this).
    pub out_channels: usize,
    /// Activation of every conv in the block (YOLOv4's neck: Leaky; AC-YOLO: Mish).
    #[config(default = "ActKind::Leaky")]
    pub act: ActKind,
}

/// YOLOv4's SPP block on the deepest level: three convs (1x1, 3x3, 1x1), the pyramid, three
/// convs again. Shapes: `[B, in, H, W]` -> `[B, out, H, W]`.
#[derive(Module, Debug)]
pub struct SppBlock {
    /// The 1x1, 3x3, 1x1 convs before the pyramid.
    pub pre: Vec<ConvBnAct>,
    /// Stride-1 max pools with kernels [`SPP_KERNELS`], padded to keep the size.
    pub pools: Vec<MaxPool2d>,
    /// The 1x1 (from `4 * out`), 3x3, 1x1 convs after the pyramid.
    pub post: Vec<ConvBnAct>,
}

impl SppBlockConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> SppBlock {
        let (c, act) = (self.out_channels, self.act);
        let cba = |i, o, k| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_act(act)
                .init(device)
        };
        SppBlock {
            pre: vec![
                cba(self.in_channels, c, 1),
                cba(c, 2 * c, 3),
                cba(2 * c, c, 1),
            ],
            pools: pools(),
            post: vec![cba(4 * c, c, 1), cba(c, 2 * c, 3), cba(2 * c, c, 1)],
        }
    }
}

impl SppBlock {
    /// `[B, in, H, W]` -> `[B, out, H, W]`.
    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        for c in &self.pre {
            x = c.forward(x);
        }
        x = pyramid(&self.pools, x);
        for c in &self.post {
            x = c.forward(x);
        }
        x
    }
}

/// Configuration of an [`Sppcspc`].
#[derive(Config, Debug)]
pub struct SppcspcConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output and of both paths.
    pub out_channels: usize,
    /// Activation of every conv in the block.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

/// YOLOv7's SPPCSPC: an SPP path (1x1, 3x3, 1x1, pyramid, 1x1, 3x3) beside a 1x1 shortcut,
/// concatenated and fused. Shapes: `[B, in, H, W]` -> `[B, out, H, W]`.
#[derive(Module, Debug)]
pub struct Sppcspc {
    /// 1x1 conv opening the SPP path.
    pub cv1: ConvBnAct,
    /// 1x1 conv of the shortcut path.
    pub cv2: ConvBnAct,
    /// 3x3 conv of the SPP path, before the pyramid.
    pub cv3: ConvBnAct,
    /// 1x1 conv of the SPP path, feeding the pyramid.
    pub cv4: ConvBnAct,
    /// Stride-1 max pools with kernels [`SPP_KERNELS`], padded to keep the size.
    pub pools: Vec<MaxPool2d>,
    /// 1x1 conv from the pyramid's `4 * out` channels.
    pub cv5: ConvBnAct,
    /// 3x3 conv closing the SPP path.
    pub cv6: ConvBnAct,
    /// 1x1 conv fusing `[spp path; shortcut]`.
    pub cv7: ConvBnAct,
}

impl SppcspcConfig {
    /// Builds the block with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Sppcspc {
        let (c, act) = (self.out_channels, self.act);
        let cba = |i, o, k| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_act(act)
                .init(device)
        };
        Sppcspc {
            cv1: cba(self.in_channels, c, 1),
            cv2: cba(self.in_channels, c, 1),
            cv3: cba(c, c, 3),
            cv4: cba(c, c, 1),
            pools: pools(),
            cv5: cba(4 * c, c, 1),
            cv6: cba(c, c, 3),
            cv7: cba(2 * c, c, 1),
        }
    }
}

impl Sppcspc {
    /// `[B, in, H, W]` -> `[B, out, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x1 = self
            .cv4
            .forward(self.cv3.forward(self.cv1.forward(x.clone())));
        let y1 = self.cv6.forward(self.cv5.forward(pyramid(&self.pools, x1)));
        let y2 = self.cv2.forward(x);
        self.cv7.forward(Tensor::cat(vec![y1, y2], 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes() {
        let device = Device::default();
        let x = Tensor::<4>::zeros([1, 32, 10, 10], &device);
        assert_eq!(
            SppBlockConfig::new(32, 16)
                .with_act(ActKind::Leaky)
                .init(&device)
                .forward(x.clone())
                .dims(),
            [1, 16, 10, 10]
        );
        assert_eq!(
            SppcspcConfig::new(32, 16)
                .with_act(ActKind::Silu)
                .init(&device)
                .forward(x)
                .dims(),
            [1, 16, 10, 10]
        );
    }

    #[test]
    fn cascaded_pools_equal_the_direct_ones() {
        let device = Device::default();
        // Distinct values (no ties), an odd map smaller than the 13 window on one side.
        let (h, w) = (11, 17);
        let v: Vec<f32> = (0..2 * h * w)
            .map(|i| ((i * 7919) % 1009) as f32 - 500.0)
            .collect();
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 2, h, w]), &device);
        let got: Vec<f32> = pyramid(&pools(), x.clone())
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        let mut parts = vec![x.clone()];
        parts.extend(pools().iter().map(|p| p.forward(x.clone())));
        let want: Vec<f32> = Tensor::cat(parts, 1)
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        assert_eq!(got, want);
    }

    #[test]
    fn pyramid_pools_keep_the_maximum() {
        let device = Device::default();
        let mut v = vec![0.0f32; 49];
        v[24] = 5.0; // centre of a 7x7 map
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, 1, 7, 7]), &device);
        let y: Vec<f32> = pyramid(&pools(), x)
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        // Channel 1 is the 5x5 pool: the centre's 5x5 neighbourhood holds 5, a corner does not.
        assert_eq!(y[49 + 24], 5.0);
        assert_eq!(y[49], 0.0);
        // The 13x13 pool covers the whole map.
        assert!(y[3 * 49..].iter().all(|&a| a == 5.0));
    }
}
