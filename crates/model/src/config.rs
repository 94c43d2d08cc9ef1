//! The model's TOML configuration: one file per variant in `configs/`, read from its
//! `[model]` table (the same file carries the `[train]` table the trainer reads).
//!
//! Every architectural change of the two papers is a switch here, so the ablations (YOLOv4,
//! +AC, +AC+Mish, ...) and the plain baselines are configurations, not copies of code.

use std::path::Path;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::nn::act::ActKind;

/// Network family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// YOLOv4 and AC-YOLO: CSPDarknet, SPP, PANet, optional AC network and CBAM.
    AcYolo,
    /// YOLOv7 and CA-YOLOv7: E-ELAN (or MobileNet) backbone, SPPCSPC, ELAN-H neck, MP-2(-CA).
    Yolov7,
}

/// Backbone of the YOLOv7 family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Backbone {
    #[default]
    Elan,
    Mobilenet,
}

fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}
fn three() -> usize {
    3
}
fn one_class() -> usize {
    1
}

/// `[model]` table of a config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Human-readable variant name (`ac-yolo-n`, ...), stored in checkpoints.
    pub name: String,
    pub family: Family,
    #[serde(default = "one_class")]
    pub num_classes: usize,
    /// Channel multiplier (YOLOv5-style width_multiple; channels rounded up to 8).
    #[serde(default = "one")]
    pub width: f64,
    /// Block-count multiplier (depth_multiple; at least one block).
    #[serde(default = "one")]
    pub depth: f64,
    /// Activation of the neck and head (AC-YOLO: Mish instead of YOLOv4's LeakyReLU).
    pub act: ActKind,
    /// Activation of the backbone (CSPDarknet: Mish; YOLOv7: SiLU; MobileNet: ReLU6).
    pub backbone_act: ActKind,
    /// Pyramid levels with a detection output, lowest first: level l has stride 2^l.
    /// AC-YOLO: [2, 3, 4]; YOLOv4 and YOLOv7: [3, 4, 5].
    pub levels: Vec<usize>,
    /// AC-YOLO family: the AC context-fusion network at each detection level.
    #[serde(default)]
    pub ac: bool,
    /// AC-YOLO family: CBAM on the lowest level's backbone features before fusion.
    #[serde(default)]
    pub cbam: bool,
    /// AC-YOLO family: convs per PANet block (YOLOv4: 5; AC-YOLO: 3).
    #[serde(default = "three")]
    pub head_convs: usize,
    /// YOLOv7 family: backbone choice.
    #[serde(default)]
    pub backbone: Backbone,
    /// YOLOv7 family: Coordinate Attention in the neck's MP-2 modules (CA-YOLOv7).
    #[serde(default)]
    pub coord_attention: bool,
    /// YOLOv7 family: IDetect's implicit knowledge (ImplicitA before, ImplicitM after).
    #[serde(default = "yes")]
    pub implicit: bool,
    /// Anchors `[w, h]` in input pixels, three per level, lowest level first.
    pub anchors: Vec<[[f32; 2]; 3]>,
}

#[derive(Deserialize)]
struct ConfigFile {
    model: ModelConfig,
}

impl ModelConfig {
    /// Reads the `[model]` table of a TOML file (other tables are left to their readers).
    pub fn from_file(path: impl AsRef<Path>) -> anyhow::Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Self::from_toml(&text).with_context(|| format!("invalid config {}", path.display()))
    }

    pub fn from_toml(text: &str) -> anyhow::Result<Self> {
        let file: ConfigFile = toml::from_str(text)?;
        file.model.validate()?;
        Ok(file.model)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        if self.levels.is_empty() || self.levels.windows(2).any(|w| w[1] != w[0] + 1) {
            bail!(
                "levels must be consecutive and increasing, got {:?}",
                self.levels
            );
        }
        let (lo, hi) = match self.family {
            Family::AcYolo => (1, 5),
            Family::Yolov7 => (3, 5),
        };
        if self.levels[0] < lo || *self.levels.last().unwrap() > hi {
            bail!(
                "levels {:?} outside {lo}..={hi} for {:?}",
                self.levels,
                self.family
            );
        }
        if self.family == Family::Yolov7 && self.levels != [3, 4, 5] {
            bail!("the YOLOv7 family detects at levels [3, 4, 5]");
        }
        if self.anchors.len() != self.levels.len() {
            bail!(
                "{} anchor triples for {} levels",
                self.anchors.len(),
                self.levels.len()
            );
        }
        if self.anchors.iter().flatten().flatten().any(|&v| !(v > 0.0)) {
            bail!("anchors must be positive");
        }
        if !(self.width > 0.0 && self.depth > 0.0) || self.num_classes == 0 {
            bail!("width, depth and num_classes must be positive");
        }
        if self.head_convs != 3 && self.head_convs != 5 {
            bail!(
                "head_convs is 3 (AC-YOLO) or 5 (YOLOv4), got {}",
                self.head_convs
            );
        }
        Ok(())
    }

    /// Scaled channel count: `ceil(c * width / 8) * 8`, at least 8.
    pub fn ch(&self, c: usize) -> usize {
        (((c as f64 * self.width) / 8.0).ceil() as usize * 8).max(8)
    }

    /// Scaled block count: `round(n * depth)`, at least 1.
    pub fn n(&self, n: usize) -> usize {
        ((n as f64 * self.depth).round() as usize).max(1)
    }

    pub fn strides(&self) -> Vec<usize> {
        self.levels.iter().map(|&l| 1 << l).collect()
    }

    pub fn max_stride(&self) -> usize {
        1 << self
            .levels
            .iter()
            .max()
            .copied()
            .unwrap_or(5)
            .max(match self.family {
                Family::AcYolo => 0,
                Family::Yolov7 => 5,
            })
    }

    pub fn outputs_per_anchor(&self) -> usize {
        5 + self.num_classes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_config_parses() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") && p.file_name().unwrap() != "robot.toml"
            {
                ModelConfig::from_file(&p).unwrap();
                n += 1;
            }
        }
        assert!(
            n >= 7,
            "expected the seven model configs in {}",
            dir.display()
        );
    }

    #[test]
    fn bad_configs_are_errors() {
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo.toml"),
        )
        .unwrap();
        assert!(ModelConfig::from_toml(&base).is_ok());
        let bad = base.replace("levels = [2, 3, 4]", "levels = [2, 4]");
        assert!(ModelConfig::from_toml(&bad).is_err());
        let bad = base.replace("head_convs = 3", "head_convs = 4");
        assert!(ModelConfig::from_toml(&bad).is_err());
        assert!(ModelConfig::from_toml("[model]\nname = 1").is_err());
    }

    #[test]
    fn scaling_rounds_like_yolov5() {
        let mut c = ModelConfig::from_toml(
            &std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo.toml"),
            )
            .unwrap(),
        )
        .unwrap();
        c.width = 0.25;
        c.depth = 0.33;
        assert_eq!(c.ch(64), 16);
        assert_eq!(c.ch(20), 8);
        assert_eq!(c.n(8), 3);
        assert_eq!(c.n(1), 1);
    }
}
