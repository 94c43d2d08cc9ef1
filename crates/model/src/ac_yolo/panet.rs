//! YOLOv4's neck as AC-YOLO changes it: SPP on the deepest level, a PANet top-down then
//! bottom-up path with blocks of 3 (AC-YOLO) or 5 (YOLOv4) convs, CBAM on the lowest level's
//! backbone features before they are fused, and the AC network before each detection conv.

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::cspdarknet::CspDarknet;
use crate::config::ModelConfig;
use crate::nn::ac_fusion::{AcFusion, AcFusionConfig};
use crate::nn::act::ActKind;
use crate::nn::cbam::{Cbam, CbamConfig};
use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
use crate::nn::spp::{SppBlock, SppBlockConfig};

/// Configuration of a [`ConvStack`].
#[derive(Config, Debug)]
pub struct ConvStackConfig {
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the 1x1 convs and of the output (the 3x3 convs have twice this).
    pub channels: usize,
    /// Number of convs, odd (AC-YOLO: 3, YOLOv4: 5).
    #[config(default = 3)]
    pub convs: usize,
    /// Activation of every conv.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// Alternating 1x1 (to `c`) and 3x3 (to `2c`) convs, odd count, ending at `c` channels.
/// Shapes: `[B, in, H, W]` -> `[B, c, H, W]`.
#[derive(Module, Debug)]
pub struct ConvStack {
    /// The convs in order (3 in AC-YOLO, 5 in YOLOv4).
    pub convs: Vec<ConvBnAct>,
}

impl ConvStackConfig {
    /// `convs` convs from `in_channels`, alternating 1x1 to `c` and 3x3 to `2c`.
    pub fn init(&self, device: &Device) -> ConvStack {
        let (c, act) = (self.channels, self.act);
        let mut c_in = self.in_channels;
        let convs = (0..self.convs)
            .map(|i| {
                let (k, o) = if i % 2 == 0 { (1, c) } else { (3, 2 * c) };
                let m = ConvBnActConfig::new(c_in, o)
                    .with_kernel(k)
                    .with_act(act)
                    .init(device);
                c_in = o;
                m
            })
            .collect();
        ConvStack { convs }
    }
}

impl ConvStack {
    /// `[B, in, H, W]` -> `[B, c, H, W]`.
    pub fn forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        for c in &self.convs {
            x = c.forward(x);
        }
        x
    }
}

/// Nearest-neighbour 2x upsampling (darknet's `[upsample]`).
pub fn upsample2(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let mut o = InterpolateOptions::new(InterpolateMode::Nearest);
    o.output_size = Some([2 * h, 2 * w]);
    interpolate(x, o)
}

/// Configuration of a [`Panet`].
#[derive(Config, Debug)]
pub struct PanetConfig {
    /// Detection levels (1-based pyramid levels, lowest first, consecutive).
    pub levels: Vec<usize>,
    /// Channels of the backbone's map at each pyramid level, level 1 first, up to the
    /// deepest detection level ([`super::cspdarknet::CspDarknetConfig::widths`]).
    pub backbone_channels: Vec<usize>,
    /// Convs per PANet block (YOLOv4: 5; AC-YOLO: 3).
    #[config(default = 3)]
    pub head_convs: usize,
    /// The AC network at each detection level.
    #[config(default = false)]
    pub ac: bool,
    /// CBAM on the lowest level's backbone map.
    #[config(default = false)]
    pub cbam: bool,
    /// Activation of every conv (YOLOv4: Leaky; AC-YOLO: Mish).
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// YOLOv4's SPP + PANet neck with AC-YOLO's CBAM and AC network as switches.
///
/// Input: the backbone's level maps (level 1 first). Output: one map per detection level,
/// lowest first, `[B, head_in(l), H / 2^l, W / 2^l]`, ready for the 3x3 detection conv.
#[derive(Module, Debug)]
pub struct Panet {
    /// CBAM on the lowest detection level's backbone map; `None` when off.
    pub cbam: Option<Cbam>,
    /// SPP block on the deepest level's backbone map.
    pub spp: SppBlock,
    /// Top-down, from the second-deepest level down: 1x1 on the level above before upsampling,
    /// 1x1 lateral on the backbone map, and the conv block after concatenation.
    pub td_reduce: Vec<ConvBnAct>,
    /// Top-down 1x1 lateral convs on the backbone maps (see `td_reduce`).
    pub td_lateral: Vec<ConvBnAct>,
    /// Top-down conv blocks after `[lateral; upsampled]` (see `td_reduce`).
    pub td_block: Vec<ConvStack>,
    /// Bottom-up, from the second-lowest level up: stride-2 3x3 and the conv block.
    pub bu_down: Vec<ConvBnAct>,
    /// Bottom-up conv blocks after `[down; top-down map]` (see `bu_down`).
    pub bu_block: Vec<ConvStack>,
    /// The AC network, one per level lowest first; empty when off. After the PANet, around
    /// the detection levels (the paper body's reading; its abstract says inside the
    /// Resblocks: docs/model-choices.md).
    pub ac: Vec<AcFusion>,
    /// 3x3 conv at 2x the level width before each 1x1 output (YOLOv4's head conv).
    pub head_conv: Vec<ConvBnAct>,
    /// Detection levels (1-based pyramid levels, lowest first), from the config.
    #[module(skip)]
    pub levels: Vec<usize>,
}

impl PanetConfig {
    /// The neck for `cfg` (its levels, width, activation, `head_convs`, `ac` and `cbam`).
    pub fn from_model(cfg: &ModelConfig) -> Self {
        let deepest = *cfg.levels.last().unwrap();
        Self::new(
            cfg.levels.clone(),
            (1..=deepest)
                .map(|l| CspDarknet::channels(cfg, l))
                .collect(),
        )
        .with_head_convs(cfg.head_convs)
        .with_ac(cfg.ac)
        .with_cbam(cfg.cbam)
        .with_act(cfg.act)
    }

    /// Neck width of level `l`: half the backbone's channels there (YOLOv4: 128/256/512).
    pub fn width(&self, level: usize) -> usize {
        self.backbone_channels[level - 1] / 2
    }

    /// Channels of each output (the head's input), lowest level first.
    pub fn out_channels(&self) -> Vec<usize> {
        self.levels.iter().map(|&l| 2 * self.width(l)).collect()
    }

    /// Builds the neck with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Panet {
        let lv = self.levels.clone();
        let act = self.act;
        let w = |l| self.width(l);
        let bc = |l| self.backbone_channels[l - 1];
        let cba = |i, o, k, s| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_stride(s)
                .with_act(act)
                .init(device)
        };
        let stack = |i, c| {
            ConvStackConfig::new(i, c)
                .with_convs(self.head_convs)
                .with_act(act)
                .init(device)
        };
        let top = *lv.last().unwrap();
        let (mut td_reduce, mut td_lateral, mut td_block) = (vec![], vec![], vec![]);
        for &l in lv.iter().rev().skip(1) {
            td_reduce.push(cba(w(l + 1), w(l), 1, 1));
            td_lateral.push(cba(bc(l), w(l), 1, 1));
            td_block.push(stack(2 * w(l), w(l)));
        }
        let (mut bu_down, mut bu_block) = (vec![], vec![]);
        for &l in lv.iter().skip(1) {
            bu_down.push(cba(w(l - 1), w(l), 3, 2));
            bu_block.push(stack(2 * w(l), w(l)));
        }
        let mut ac = vec![];
        let mut head_conv = vec![];
        for (i, &l) in lv.iter().enumerate() {
            let mut head_in = w(l);
            if self.ac {
                let f = AcFusionConfig::new(w(l))
                    .with_below((i > 0).then(|| w(l - 1)))
                    .with_above((i + 1 < lv.len()).then(|| w(l + 1)))
                    .with_act(act);
                head_in = f.out_channels();
                ac.push(f.init(device));
            }
            head_conv.push(cba(head_in, 2 * w(l), 3, 1));
        }
        Panet {
            cbam: self.cbam.then(|| CbamConfig::new(bc(lv[0])).init(device)),
            spp: SppBlockConfig::new(bc(top), w(top))
                .with_act(act)
                .init(device),
            td_reduce,
            td_lateral,
            td_block,
            bu_down,
            bu_block,
            ac,
            head_conv,
            levels: lv,
        }
    }
}

impl Panet {
    /// Neck width of level `l`: half the backbone's channels there (YOLOv4: 128/256/512).
    pub fn width(cfg: &ModelConfig, level: usize) -> usize {
        CspDarknet::channels(cfg, level) / 2
    }

    /// `feats` are all the backbone's stage outputs, level 1 first; one map per detection
    /// level comes back, lowest first.
    pub fn forward(&self, feats: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        let lv = &self.levels;
        let n = lv.len();
        // Backbone maps of the detection levels, lowest first.
        let mut c: Vec<Tensor<4>> = lv.iter().map(|&l| feats[l - 1].clone()).collect();
        if let Some(cbam) = &self.cbam {
            c[0] = cbam.forward(c[0].clone());
        }
        // Top-down: td[i] for level index i.
        let mut td: Vec<Option<Tensor<4>>> = vec![None; n];
        td[n - 1] = Some(self.spp.forward(c[n - 1].clone()));
        for (j, i) in (0..n - 1).rev().enumerate() {
            let up = upsample2(self.td_reduce[j].forward(td[i + 1].clone().unwrap()));
            let lat = self.td_lateral[j].forward(c[i].clone());
            td[i] = Some(self.td_block[j].forward(Tensor::cat(vec![lat, up], 1)));
        }
        let td: Vec<Tensor<4>> = td.into_iter().map(Option::unwrap).collect();
        // Bottom-up.
        let mut p = vec![td[0].clone()];
        for i in 1..n {
            let down = self.bu_down[i - 1].forward(p[i - 1].clone());
            p.push(self.bu_block[i - 1].forward(Tensor::cat(vec![down, td[i].clone()], 1)));
        }
        // AC context fusion (all levels read the pre-fusion maps), then the head conv.
        (0..n)
            .map(|i| {
                let x = match self.ac.get(i) {
                    Some(f) => f.forward(
                        p[i].clone(),
                        (i > 0).then(|| p[i - 1].clone()),
                        p.get(i + 1).cloned(),
                    ),
                    None => p[i].clone(),
                };
                self.head_conv[i].forward(x)
            })
            .collect()
    }

    /// Channels of each output (the head's input), lowest level first.
    pub fn out_channels(cfg: &ModelConfig) -> Vec<usize> {
        PanetConfig::from_model(cfg).out_channels()
    }
}
