//! The run configuration: one TOML file holds the `[model]` table (read by the model crate),
//! `[train]`, `[augment]` (the data crate's transforms) and `[loss]`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use citrus_data::AugmentConfig;
use citrus_model::ModelConfig;
use serde::{Deserialize, Serialize};

use crate::loss::LossConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    /// SGD with Nesterov momentum (YOLOv5/v7 default).
    Sgd,
    #[serde(rename = "adamw", alias = "adam-w")]
    AdamW,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// `lr0 * ((1 - cos(pi * t)) / 2 * (lrf - 1) + 1)`, t the fraction of training done.
    Cosine,
    /// `lr0 * ((1 - t) * (1 - lrf) + lrf)`.
    Linear,
}

/// The built-in synthetic orchard used when `data = "synthetic"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthData {
    /// Where the generated dataset is written (relative to the working directory).
    pub dir: PathBuf,
    pub images: usize,
    pub seed: u64,
    pub val_fraction: f64,
    pub test_fraction: f64,
}

impl Default for SynthData {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("datasets/synth-orchard"),
            images: 600,
            seed: 0,
            val_fraction: 0.2,
            test_fraction: 0.1,
        }
    }
}

/// `[train]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Run name: outputs go to `runs/<name>/`.
    pub name: String,
    /// `"synthetic"` (the built-in orchard, generated on first use) or a `data.yaml` path.
    pub data: String,
    pub synth: SynthData,
    pub imgsz: usize,
    pub epochs: usize,
    pub batch: usize,
    /// Nominal batch: gradients are accumulated over `round(nbs / batch)` batches.
    pub nbs: usize,
    pub optimizer: OptimizerKind,
    pub lr0: f64,
    /// Final learning rate as a fraction of lr0.
    pub lrf: f64,
    pub momentum: f64,
    pub weight_decay: f64,
    pub warmup_epochs: f64,
    /// Biases start warm-up at this learning rate and fall to the schedule's (YOLOv5).
    pub warmup_bias_lr: f64,
    pub schedule: Schedule,
    /// EMA of the weights: `d = decay * (1 - exp(-updates / tau))`.
    pub ema_decay: f64,
    pub ema_tau: f64,
    /// Stop when val fitness has not improved for this many epochs (0: never).
    pub patience: usize,
    pub seed: u64,
    /// Turn mosaic off for the last N epochs (ultralytics' close_mosaic).
    pub close_mosaic: usize,
    /// Validation thresholds (ultralytics val: conf 0.001, iou 0.6, 300 dets).
    pub val_conf: f32,
    pub val_iou: f32,
    pub max_det: usize,
    /// Use at most this many training images (0: all), e.g. for a quick smoke run.
    pub max_train_images: usize,
    /// Recompute anchors with k-means++ at start when their best possible recall is below this.
    pub autoanchor_bpr: f64,
    /// Keep decoded images in RAM between epochs.
    pub cache_images: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            name: "exp".into(),
            data: "synthetic".into(),
            synth: SynthData::default(),
            imgsz: 640,
            epochs: 100,
            batch: 16,
            nbs: 64,
            optimizer: OptimizerKind::Sgd,
            lr0: 0.01,
            lrf: 0.01,
            momentum: 0.937,
            weight_decay: 5e-4,
            warmup_epochs: 3.0,
            warmup_bias_lr: 0.1,
            schedule: Schedule::Cosine,
            ema_decay: 0.9999,
            ema_tau: 2000.0,
            patience: 50,
            seed: 0,
            close_mosaic: 10,
            val_conf: 0.001,
            val_iou: 0.6,
            max_det: 300,
            max_train_images: 0,
            autoanchor_bpr: 0.98,
            cache_images: true,
        }
    }
}

/// A whole config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub model: ModelConfig,
    #[serde(default)]
    pub train: TrainConfig,
    #[serde(default)]
    pub augment: AugmentConfig,
    #[serde(default)]
    pub loss: LossConfig,
}

impl RunConfig {
    pub fn from_file(path: impl AsRef<Path>) -> anyhow::Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        let cfg: RunConfig =
            toml::from_str(&text).with_context(|| format!("invalid config {}", path.display()))?;
        cfg.validate()
            .with_context(|| format!("invalid config {}", path.display()))?;
        Ok(cfg)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.model.validate()?;
        let t = &self.train;
        if t.imgsz % self.model.max_stride() != 0 {
            bail!(
                "imgsz {} is not a multiple of the model's stride {}",
                t.imgsz,
                self.model.max_stride()
            );
        }
        if t.batch == 0 || t.epochs == 0 || t.nbs == 0 {
            bail!("batch, epochs and nbs must be positive");
        }
        if !(t.lr0 > 0.0 && t.lrf > 0.0) {
            bail!("lr0 and lrf must be positive");
        }
        Ok(())
    }

    /// Gradient-accumulation steps to reach the nominal batch.
    pub fn accumulate(&self) -> usize {
        ((self.train.nbs as f64 / self.train.batch as f64).round() as usize).max(1)
    }
}
