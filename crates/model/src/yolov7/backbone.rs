//! YOLOv7's backbones: the E-ELAN backbone of the paper, and the MobileNetV2 option that
//! CA-YOLOv7's conclusion proposes for a lighter robot computer.

use burn::prelude::*;

use crate::config::{Backbone, ModelConfig};
use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
use crate::nn::elan::{Elan, ElanConfig};
use crate::nn::inverted_residual::{InvertedResidual, InvertedResidualConfig};
use crate::nn::mp::{Mp, MpConfig};

/// yolov7.yaml's backbone: stem of four convs (stride 4), ELAN, then three MP-1 + ELAN
/// stages. Outputs at strides 8, 16, 32 (layers 24, 37, 50).
#[derive(Module, Debug)]
pub struct ElanBackbone {
    /// Four 3x3 convs, two of them stride 2.
    pub stem: Vec<ConvBnAct>,
    /// The E-ELAN at stride 4.
    pub elan1: Elan,
    /// MP-1 downsampling of the stages at strides 8, 16, 32.
    pub mp: Vec<Mp>,
    /// E-ELAN of the stages at strides 8, 16, 32; their outputs are the backbone's.
    pub elans: Vec<Elan>,
}

impl ElanBackbone {
    /// (ELAN hidden, ELAN out) of stages at strides 8, 16, 32.
    const STAGES: [(usize, usize); 3] = [(128, 512), (256, 1024), (256, 1024)];

    /// The backbone for `cfg` (its width, depth and backbone activation).
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let act = cfg.backbone_act;
        let ch = |c| cfg.ch(c);
        let depth = 2 * cfg.n(2); // 4 chain convs at depth 1.0, 2 at nano
        let cba = |i, o, k, s| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_stride(s)
                .with_act(act)
                .init(device)
        };
        let stem = vec![
            cba(3, ch(32), 3, 1),
            cba(ch(32), ch(64), 3, 2),
            cba(ch(64), ch(64), 3, 1),
            cba(ch(64), ch(128), 3, 2),
        ];
        let elan = |i, h, o| {
            ElanConfig::new(i, h, o)
                .with_depth(depth)
                .with_act(act)
                .init(device)
        };
        let elan1 = elan(ch(128), ch(64), ch(256));
        let mut c_in = ch(256);
        let (mut mp, mut elans) = (vec![], vec![]);
        for (h, o) in Self::STAGES {
            mp.push(MpConfig::new(c_in, c_in / 2).with_act(act).init(device));
            elans.push(elan(c_in, ch(h), ch(o)));
            c_in = ch(o);
        }
        Self {
            stem,
            elan1,
            mp,
            elans,
        }
    }

    /// `[B, 3, H, W]` -> the maps at strides 8, 16, 32.
    pub fn forward(&self, mut x: Tensor<4>) -> Vec<Tensor<4>> {
        for c in &self.stem {
            x = c.forward(x);
        }
        x = self.elan1.forward(x);
        let mut outs = vec![];
        for (mp, elan) in self.mp.iter().zip(&self.elans) {
            x = elan.forward(mp.forward(x));
            outs.push(x.clone());
        }
        outs
    }
}

/// MobileNetV2's (t, c, n, s) table (CA-YOLOv7 names no MobileNet version: V2 is our choice,
/// docs/model-choices.md).
pub const MOBILENET_V2: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

/// MobileNetV2 features at strides 8, 16, 32 (after table rows 3, 5 and 7).
#[derive(Module, Debug)]
pub struct MobileNet {
    /// Stride-2 3x3 stem conv.
    pub stem: ConvBnAct,
    /// Every inverted residual block of the table, in order.
    pub blocks: Vec<InvertedResidual>,
    /// Indices into `blocks` whose outputs are returned.
    #[module(skip)]
    pub taps: Vec<usize>,
}

impl MobileNet {
    /// The backbone for `cfg` (its width, depth and backbone activation).
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let act = cfg.backbone_act;
        let mut c_in = cfg.ch(32);
        let stem = ConvBnActConfig::new(3, c_in)
            .with_kernel(3)
            .with_stride(2)
            .with_act(act)
            .init(device);
        let (mut blocks, mut taps) = (vec![], vec![]);
        for (row, &(t, c, n, s)) in MOBILENET_V2.iter().enumerate() {
            let c = cfg.ch(c);
            for i in 0..cfg.n(n) {
                blocks.push(
                    InvertedResidualConfig::new(c_in, c, if i == 0 { s } else { 1 }, t)
                        .with_act(act)
                        .init(device),
                );
                c_in = c;
            }
            if row == 2 || row == 4 || row == 6 {
                taps.push(blocks.len() - 1);
            }
        }
        Self { stem, blocks, taps }
    }

    /// `[B, 3, H, W]` -> the maps at strides 8, 16, 32.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut x = self.stem.forward(x);
        let mut outs = vec![];
        for (i, b) in self.blocks.iter().enumerate() {
            x = b.forward(x);
            if self.taps.contains(&i) {
                outs.push(x.clone());
            }
        }
        outs
    }
}

/// Either backbone; the neck only needs the three maps and their channels.
#[derive(Module, Debug)]
pub enum Yolov7Backbone {
    /// yolov7.yaml's E-ELAN backbone (the paper's).
    Elan(ElanBackbone),
    /// The lighter MobileNetV2 option.
    Mobilenet(MobileNet),
}

impl Yolov7Backbone {
    /// The backbone `cfg.backbone` names.
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        match cfg.backbone {
            Backbone::Elan => Self::Elan(ElanBackbone::new(cfg, device)),
            Backbone::Mobilenet => Self::Mobilenet(MobileNet::new(cfg, device)),
        }
    }

    /// Channels of the stride 8, 16, 32 outputs.
    pub fn channels(cfg: &ModelConfig) -> [usize; 3] {
        match cfg.backbone {
            Backbone::Elan => ElanBackbone::STAGES.map(|(_, o)| cfg.ch(o)),
            Backbone::Mobilenet => [cfg.ch(32), cfg.ch(96), cfg.ch(320)],
        }
    }

    /// `[B, 3, H, W]` -> the maps at strides 8, 16, 32, with [`Self::channels`] channels.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        match self {
            Self::Elan(b) => b.forward(x),
            Self::Mobilenet(b) => b.forward(x),
        }
    }
}
