//! YOLOv7's neck (yolov7.yaml layers 51-104): SPPCSPC, a top-down path of ELAN-H blocks, a
//! bottom-up path through MP-2 modules (MP-2-CA in CA-YOLOv7), and a RepConv per level.

use burn::prelude::*;

use crate::ac_yolo::panet::upsample2;
use crate::config::ModelConfig;
use crate::nn::act::ActKind;
use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
use crate::nn::elan::{Elan, ElanConfig};
use crate::nn::mp::{Mp, MpConfig};
use crate::nn::repconv::{RepConv, RepConvConfig};
use crate::nn::spp::{Sppcspc, SppcspcConfig};

/// Configuration of a [`Yolov7Neck`].
#[derive(Config, Debug)]
pub struct Yolov7NeckConfig {
    /// Channels of the backbone maps at strides 8, 16, 32.
    pub in_channels: [usize; 3],
    /// Neck widths at strides 8, 16, 32; each must be twice the one before, as the
    /// bottom-up path concatenates an MP block's output with the level above.
    #[config(default = "WIDTHS")]
    pub widths: [usize; 3],
    /// 3x3 convs in each ELAN-H's chain.
    #[config(default = 4)]
    pub depth: usize,
    /// CA-YOLOv7's MP-2-CA: Coordinate Attention in the bottom-up MP-2 modules.
    #[config(default = false)]
    pub coord_attention: bool,
    /// Activation of every conv.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

/// YOLOv7's PAN neck; CA-YOLOv7 differs only in MP-2-CA on the bottom-up path.
///
/// Input: backbone maps at strides 8, 16, 32. Output: `[B, 2*w_l, H/s, W/s]` per level with
/// `w = (128, 256, 512)` scaled.
#[derive(Module, Debug)]
pub struct Yolov7Neck {
    /// SPPCSPC on the stride-32 map.
    pub sppcspc: Sppcspc,
    /// Top-down 1x1 convs on the level above before upsampling (stride 16, then 8).
    pub td_reduce: Vec<ConvBnAct>,
    /// Top-down 1x1 lateral convs on the backbone maps (stride 16, then 8).
    pub td_lateral: Vec<ConvBnAct>,
    /// Top-down ELAN-H after `[lateral; upsampled]` (stride 16, then 8).
    pub td_elan: Vec<Elan>,
    /// Bottom-up MP-2 (MP-2-CA in CA-YOLOv7) downsampling (to stride 16, then 32).
    pub bu_mp: Vec<Mp>,
    /// Bottom-up ELAN-H after `[down; top-down map]` (stride 16, then 32).
    pub bu_elan: Vec<Elan>,
    /// RepConv per output level, stride 8 first, doubling the width.
    pub rep: Vec<RepConv>,
}

/// Neck widths at strides 8, 16, 32 (yolov7.yaml: 128, 256, 512).
pub const WIDTHS: [usize; 3] = [128, 256, 512];

impl Yolov7NeckConfig {
    /// The neck for `cfg` over backbone maps of `in_channels` (strides 8, 16, 32).
    pub fn from_model(cfg: &ModelConfig, in_channels: [usize; 3]) -> Self {
        Self::new(in_channels)
            .with_widths(widths(cfg))
            .with_depth(2 * cfg.n(2))
            .with_coord_attention(cfg.coord_attention)
            .with_act(cfg.act)
    }

    /// Channels of each output (the head's input), stride 8 first.
    pub fn out_channels(&self) -> Vec<usize> {
        self.widths.iter().map(|&c| 2 * c).collect()
    }

    /// Builds the neck with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Yolov7Neck {
        let (act, w, depth) = (self.act, self.widths, self.depth);
        let in_channels = self.in_channels;
        let cba = |i, o| ConvBnActConfig::new(i, o).with_act(act).init(device);
        let elan_h = |i, h, o| {
            ElanConfig::new(i, h, o)
                .with_depth(depth)
                .with_head(true)
                .with_act(act)
                .init(device)
        };
        // Top-down from stride 32 to 8: level i gets the level above reduced to w[i].
        let (mut td_reduce, mut td_lateral, mut td_elan) = (vec![], vec![], vec![]);
        for i in [1usize, 0] {
            td_reduce.push(cba(w[i + 1], w[i]));
            td_lateral.push(cba(in_channels[i], w[i]));
            td_elan.push(elan_h(2 * w[i], w[i], w[i]));
        }
        let (mut bu_mp, mut bu_elan) = (vec![], vec![]);
        for i in [1usize, 2] {
            bu_mp.push(
                MpConfig::new(w[i - 1], w[i - 1])
                    .with_coord_attention(self.coord_attention)
                    .with_act(act)
                    .init(device),
            );
            bu_elan.push(elan_h(2 * w[i], w[i], w[i]));
        }
        Yolov7Neck {
            sppcspc: SppcspcConfig::new(in_channels[2], w[2])
                .with_act(act)
                .init(device),
            td_reduce,
            td_lateral,
            td_elan,
            bu_mp,
            bu_elan,
            rep: (0..3)
                .map(|i| {
                    RepConvConfig::new(w[i], 2 * w[i])
                        .with_act(act)
                        .init(device)
                })
                .collect(),
        }
    }
}

impl Yolov7Neck {
    /// The backbone's three maps, stride 8 first -> the three head inputs, stride 8 first.
    pub fn forward(&self, feats: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        let top = self.sppcspc.forward(feats[2].clone());
        let mut td = vec![top.clone()];
        for (j, i) in [1usize, 0].into_iter().enumerate() {
            let up = upsample2(self.td_reduce[j].forward(td[j].clone()));
            let lat = self.td_lateral[j].forward(feats[i].clone());
            td.push(self.td_elan[j].forward(Tensor::cat(vec![lat, up], 1)));
        }
        // td = [stride 32 (SPPCSPC), 16, 8].
        let mut p = vec![td[2].clone()];
        for j in 0..2 {
            let down = self.bu_mp[j].forward(p[j].clone());
            let skip = td[1 - j].clone();
            p.push(self.bu_elan[j].forward(Tensor::cat(vec![down, skip], 1)));
        }
        p.into_iter()
            .zip(&self.rep)
            .map(|(x, r)| r.forward(x))
            .collect()
    }

    /// Channels of each output (the head's input), stride 8 first.
    pub fn out_channels(cfg: &ModelConfig) -> Vec<usize> {
        widths(cfg).iter().map(|&c| 2 * c).collect()
    }
}

/// [`WIDTHS`] scaled by `cfg.width`: the first rounded up to a multiple of 8, each next level
/// twice the one before, as the bottom-up path needs (an MP block doubles its input's width
/// and is concatenated with the level above: at width 0.35 rounding each level on its own
/// gave 48, 96, 184 and 2 x 96 + 184 channels where the ELAN expected 2 x 184).
fn widths(cfg: &ModelConfig) -> [usize; 3] {
    debug_assert_eq!(WIDTHS, [128, 256, 512]);
    let w = cfg.ch(WIDTHS[0]);
    [w, 2 * w, 4 * w]
}
