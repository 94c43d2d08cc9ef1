//! YOLOv7's backbones: the E-ELAN backbone of the paper, and the MobileNetV2 option that
//! CA-YOLOv7's conclusion proposes for a lighter robot computer.

use burn::prelude::*;

use crate::config::{Backbone, ModelConfig};
use crate::nn::act::ActKind;
use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
use crate::nn::elan::{Elan, ElanConfig};
use crate::nn::inverted_residual::{InvertedResidual, InvertedResidualConfig};
use crate::nn::mp::{Mp, MpConfig};

/// Configuration of an [`ElanBackbone`]; the defaults are yolov7.yaml's at width and depth 1.
#[derive(Config, Debug)]
pub struct ElanBackboneConfig {
    /// Output channels of the four 3x3 stem convs (the second and fourth stride 2).
    #[config(default = "[32, 64, 64, 128]")]
    pub stem: [usize; 4],
    /// (hidden, out) channels of the E-ELAN at stride 4.
    #[config(default = "(64, 256)")]
    pub elan1: (usize, usize),
    /// (hidden, out) channels of the E-ELANs at strides 8, 16, 32.
    #[config(default = "ElanBackbone::STAGES")]
    pub stages: [(usize, usize); 3],
    /// 3x3 convs in each E-ELAN's chain.
    #[config(default = 4)]
    pub depth: usize,
    /// Activation of every conv.
    #[config(default = "ActKind::Silu")]
    pub act: ActKind,
}

impl ElanBackboneConfig {
    /// The backbone for `cfg` (its width, depth and backbone activation).
    pub fn from_model(cfg: &ModelConfig) -> Self {
        let ch = |c| cfg.ch(c);
        Self::new()
            .with_stem([32, 64, 64, 128].map(ch))
            .with_elan1((ch(64), ch(256)))
            .with_stages(ElanBackbone::STAGES.map(|(h, o)| (ch(h), ch(o))))
            // 4 chain convs at depth 1.0, 2 at nano
            .with_depth(2 * cfg.n(2))
            .with_act(cfg.backbone_act)
    }

    /// Channels of the stride 8, 16, 32 outputs.
    pub fn out_channels(&self) -> [usize; 3] {
        self.stages.map(|(_, o)| o)
    }

    /// Builds the backbone with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> ElanBackbone {
        let act = self.act;
        let cba = |i, o, k, s| {
            ConvBnActConfig::new(i, o)
                .with_kernel(k)
                .with_stride(s)
                .with_act(act)
                .init(device)
        };
        let [s0, s1, s2, s3] = self.stem;
        let stem = vec![
            cba(3, s0, 3, 1),
            cba(s0, s1, 3, 2),
            cba(s1, s2, 3, 1),
            cba(s2, s3, 3, 2),
        ];
        let elan = |i, h, o| {
            ElanConfig::new(i, h, o)
                .with_depth(self.depth)
                .with_act(act)
                .init(device)
        };
        let (h1, o1) = self.elan1;
        let elan1 = elan(s3, h1, o1);
        let mut c_in = o1;
        let (mut mp, mut elans) = (vec![], vec![]);
        for (h, o) in self.stages {
            mp.push(MpConfig::new(c_in, c_in / 2).with_act(act).init(device));
            elans.push(elan(c_in, h, o));
            c_in = o;
        }
        ElanBackbone {
            stem,
            elan1,
            mp,
            elans,
        }
    }
}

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

/// Configuration of a [`MobileNet`]; the defaults are MobileNetV2 at width and depth 1.
#[derive(Config, Debug)]
pub struct MobileNetConfig {
    /// Output channels of the stride-2 3x3 stem conv.
    #[config(default = 32)]
    pub stem: usize,
    /// (t, c, n, s) rows of the table, channels and repeats scaled: expansion, output
    /// channels, blocks, stride of the first block. Rows 3, 5 and 7 end at strides 8, 16, 32.
    #[config(default = "MOBILENET_V2.to_vec()")]
    pub rows: Vec<(usize, usize, usize, usize)>,
    /// Activation of every conv but the blocks' linear projections.
    #[config(default = "ActKind::Relu6")]
    pub act: ActKind,
}

impl MobileNetConfig {
    /// The backbone for `cfg` (its width, depth and backbone activation).
    pub fn from_model(cfg: &ModelConfig) -> Self {
        Self::new()
            .with_stem(cfg.ch(32))
            .with_rows(
                MOBILENET_V2
                    .iter()
                    .map(|&(t, c, n, s)| (t, cfg.ch(c), cfg.n(n), s))
                    .collect(),
            )
            .with_act(cfg.backbone_act)
    }

    /// Channels of the stride 8, 16, 32 outputs (rows 3, 5 and 7).
    pub fn out_channels(&self) -> [usize; 3] {
        [2, 4, 6].map(|row| self.rows[row].1)
    }

    /// Builds the backbone with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> MobileNet {
        let act = self.act;
        let mut c_in = self.stem;
        let stem = ConvBnActConfig::new(3, c_in)
            .with_kernel(3)
            .with_stride(2)
            .with_act(act)
            .init(device);
        let (mut blocks, mut taps) = (vec![], vec![]);
        for (row, &(t, c, n, s)) in self.rows.iter().enumerate() {
            for i in 0..n {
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
        MobileNet { stem, blocks, taps }
    }
}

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

/// Configuration of a [`Yolov7Backbone`]: which backbone, and its settings.
#[derive(Config, Debug)]
pub enum Yolov7BackboneConfig {
    /// yolov7.yaml's E-ELAN backbone.
    Elan(ElanBackboneConfig),
    /// The MobileNetV2 option.
    Mobilenet(MobileNetConfig),
}

impl Yolov7BackboneConfig {
    /// The backbone `cfg.backbone` names, for `cfg`.
    pub fn from_model(cfg: &ModelConfig) -> Self {
        match cfg.backbone {
            Backbone::Elan => Self::Elan(ElanBackboneConfig::from_model(cfg)),
            Backbone::Mobilenet => Self::Mobilenet(MobileNetConfig::from_model(cfg)),
        }
    }

    /// Channels of the stride 8, 16, 32 outputs.
    pub fn out_channels(&self) -> [usize; 3] {
        match self {
            Self::Elan(c) => c.out_channels(),
            Self::Mobilenet(c) => c.out_channels(),
        }
    }

    /// Builds the backbone with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> Yolov7Backbone {
        match self {
            Self::Elan(c) => Yolov7Backbone::Elan(c.init(device)),
            Self::Mobilenet(c) => Yolov7Backbone::Mobilenet(c.init(device)),
        }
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
    /// Channels of the stride 8, 16, 32 outputs.
    pub fn channels(cfg: &ModelConfig) -> [usize; 3] {
        Yolov7BackboneConfig::from_model(cfg).out_channels()
    }

    /// `[B, 3, H, W]` -> the maps at strides 8, 16, 32, with [`Self::channels`] channels.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        match self {
            Self::Elan(b) => b.forward(x),
            Self::Mobilenet(b) => b.forward(x),
        }
    }
}
