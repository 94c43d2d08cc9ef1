//! CSPDarknet53, YOLOv4's backbone: a 3x3 stem and five CSP Resblock stages.

use burn::prelude::*;

use crate::config::ModelConfig;
use crate::nn::act::ActKind;
use crate::nn::conv::{ConvBnAct, ConvBnActConfig};
use crate::nn::csp::{CspStage, CspStageConfig};

/// Stage widths of CSPDarknet53 (before width scaling).
pub const WIDTHS: [usize; 5] = [64, 128, 256, 512, 1024];
/// Residual units per stage of CSPDarknet53 (before depth scaling).
pub const BLOCKS: [usize; 5] = [1, 2, 8, 8, 4];
/// Width of the 3x3 stem conv (before width scaling).
pub const STEM: usize = 32;

/// Configuration of a [`CspDarknet`]; the defaults are CSPDarknet53 with all five stages.
#[derive(Config, Debug)]
pub struct CspDarknetConfig {
    /// Width of the 3x3 stem conv.
    #[config(default = "STEM")]
    pub stem: usize,
    /// Output width of each CSP stage, level 1 first; one stage per entry of both `widths`
    /// and `blocks`.
    #[config(default = "WIDTHS.to_vec()")]
    pub widths: Vec<usize>,
    /// Residual units of each stage, level 1 first.
    #[config(default = "BLOCKS.to_vec()")]
    pub blocks: Vec<usize>,
    /// Activation of every conv.
    #[config(default = "ActKind::Mish")]
    pub act: ActKind,
}

/// CSPDarknet53 cut at the deepest detection level.
///
/// Shapes: `[B, 3, H, W]` -> one map per stage run, stage `l` (1-based pyramid level) giving
/// `[B, ch(WIDTHS[l-1]), H / 2^l, W / 2^l]`. Only the stages up to the deepest detection level
/// are built: AC-YOLO (levels 2-4) has no stride-32 stage.
#[derive(Module, Debug)]
pub struct CspDarknet {
    /// The stride-1 3x3 stem conv.
    pub stem: ConvBnAct,
    /// CSP stages, level 1 first; each halves the resolution.
    pub stages: Vec<CspStage>,
}

impl CspDarknetConfig {
    /// The backbone for `cfg` (its width, depth, backbone activation and levels): the stages
    /// up to the deepest detection level.
    pub fn from_model(cfg: &ModelConfig) -> Self {
        let deepest = *cfg.levels.last().unwrap();
        Self::new()
            .with_stem(cfg.ch(STEM))
            .with_widths(WIDTHS[..deepest].iter().map(|&c| cfg.ch(c)).collect())
            .with_blocks(BLOCKS[..deepest].iter().map(|&n| cfg.n(n)).collect())
            .with_act(cfg.backbone_act)
    }

    /// Builds the backbone with Burn's default initialisation.
    pub fn init(&self, device: &Device) -> CspDarknet {
        let act = self.act;
        let stem = ConvBnActConfig::new(3, self.stem)
            .with_kernel(3)
            .with_act(act)
            .init(device);
        let mut c_in = self.stem;
        let stages = self
            .widths
            .iter()
            .zip(&self.blocks)
            .enumerate()
            .map(|(i, (&c, &blocks))| {
                let s = CspStageConfig::new(c_in, c, blocks)
                    .with_first(i == 0)
                    .with_act(act)
                    .init(device);
                c_in = c;
                s
            })
            .collect();
        CspDarknet { stem, stages }
    }
}

impl CspDarknet {
    /// Channels of pyramid level `l` (1-based).
    pub fn channels(cfg: &ModelConfig, level: usize) -> usize {
        cfg.ch(WIDTHS[level - 1])
    }

    /// All stage outputs, level 1 first.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut x = self.stem.forward(x);
        let mut outs = Vec::with_capacity(self.stages.len());
        for s in &self.stages {
            x = s.forward(x);
            outs.push(x.clone());
        }
        outs
    }
}
