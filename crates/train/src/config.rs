//! The run configuration: one TOML file holds the `[model]` table (read by the model crate),
//! `[train]`, `[augment]` (the data crate's transforms) and `[loss]`.
//!
//! [`RunConfig::validate`] is the one validation pass of a run's settings, run at load and
//! again after command-line overrides: every float is finite and in range, every size-like
//! value bounded, the run name one path component. Its errors name the field
//! (`train.momentum`), the value and the allowed range.

use std::path::{Path, PathBuf};

use citrus_core::bounds::{self, BoundsError, MAX_IMGSZ};
use citrus_data::AugmentConfig;
use citrus_model::ModelConfig;
use citrus_model::config::toml_error_line;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::loss::LossConfig;

/// Largest batch size.
pub const MAX_BATCH: u64 = 1024;
/// Largest nominal batch (`nbs`).
pub const MAX_NBS: u64 = 65_536;
/// Largest epoch count.
pub const MAX_EPOCHS: u64 = 100_000;
/// Largest number of detections kept per image in validation (`max_det`).
pub const MAX_DET: u64 = 100_000;
/// Largest synthetic orchard (`[train.synth] images`).
pub const MAX_SYNTH_IMAGES: u64 = 1_000_000;

/// Optimizer of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    /// SGD with Nesterov momentum (YOLOv5/v7 default).
    Sgd,
    /// AdamW (decoupled weight decay); `momentum` is its beta1.
    #[serde(rename = "adamw", alias = "adam-w")]
    AdamW,
}

/// Learning-rate decay after warm-up.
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
    /// Images generated (all splits).
    pub images: usize,
    /// Generator seed.
    pub seed: u64,
    /// Fraction of the images in the val split.
    pub val_fraction: f64,
    /// Fraction of the images in the test split.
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
    /// Run name: outputs go to `runs/<name>/`. One path component.
    pub name: String,
    /// `"synthetic"` (the built-in orchard, generated on first use) or a `data.yaml` path.
    pub data: String,
    /// The synthetic orchard's settings (used when `data = "synthetic"`).
    pub synth: SynthData,
    /// Square training and validation input side, pixels; a multiple of the model's stride.
    pub imgsz: usize,
    /// Epochs to train.
    pub epochs: usize,
    /// Images per batch.
    pub batch: usize,
    /// Nominal batch: gradients are accumulated over `round(nbs / batch)` batches.
    pub nbs: usize,
    /// SGD or AdamW.
    pub optimizer: OptimizerKind,
    /// Initial (peak) learning rate.
    pub lr0: f64,
    /// Final learning rate as a fraction of lr0.
    pub lrf: f64,
    /// SGD momentum, or AdamW's beta1.
    pub momentum: f64,
    /// Weight decay of conv kernels (scaled to the nominal batch).
    pub weight_decay: f64,
    /// Warm-up length, epochs (fractions allowed).
    pub warmup_epochs: f64,
    /// Biases start warm-up at this learning rate and fall to the schedule's (YOLOv5).
    pub warmup_bias_lr: f64,
    /// Decay after warm-up.
    pub schedule: Schedule,
    /// EMA of the weights: `d = decay * (1 - exp(-updates / tau))`.
    pub ema_decay: f64,
    /// EMA ramp-up, updates.
    pub ema_tau: f64,
    /// Stop when val fitness has not improved for this many epochs (0: never).
    pub patience: usize,
    /// Seed of weight init, data order and augmentation.
    pub seed: u64,
    /// Turn mosaic off for the last N epochs (ultralytics' close_mosaic).
    pub close_mosaic: usize,
    /// Multi-scale training (ultralytics' multi_scale): each batch is resized to a side
    /// drawn from `imgsz x (1 +- multi_scale)`, in multiples of the model's stride
    /// (0: off, every batch at `imgsz`; 0.5: YOLOv5's `--multi-scale`).
    pub multi_scale: f64,
    /// Validation confidence threshold (ultralytics val: 0.001).
    pub val_conf: f32,
    /// Validation NMS IoU threshold (ultralytics val: 0.6).
    pub val_iou: f32,
    /// Detections kept per image in validation (ultralytics val: 300).
    pub max_det: usize,
    /// Use at most this many training images (0: all), e.g. for a quick smoke run.
    pub max_train_images: usize,
    /// Recompute anchors with k-means++ at start when their best possible recall is below this.
    pub autoanchor_bpr: f64,
    /// Keep decoded images in RAM between epochs.
    pub cache_images: bool,
    /// Fine-tune from these weights (a citrus checkpoint, e.g. one written by `train` or by
    /// `weights import`): tensors are loaded by name and shape; a head for another class
    /// count is left freshly initialised (and said). Relative paths are from the working
    /// directory. Ignored on resume (the checkpoint holds the weights).
    pub pretrained: Option<PathBuf>,
    /// Freeze the stem and the first `freeze` stages of the backbone (CSPDarknet's CSP
    /// stages, E-ELAN's MP + ELAN stages, MobileNet's blocks) for the first `freeze_epochs`
    /// epochs; 0: nothing frozen.
    pub freeze: usize,
    /// Epochs the `freeze` stages stay frozen (then the whole network trains).
    pub freeze_epochs: usize,
    /// The tiling a whole photo wants at inference (recorded in the checkpoints' metadata,
    /// read by `predict`/`eval --tile auto`): for models trained on tiles of larger photos.
    pub tiling: Option<citrus_model::checkpoint::TilingHint>,
    /// Arithmetic of the convolutions' products, training and validation alike: `"fp32"`, or
    /// `"bf16"` (operands rounded to bf16, f32 accumulation and master weights; emulated on
    /// the CPU backend only, see `citrus_model::precision`).
    pub precision: citrus_model::precision::Precision,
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
            multi_scale: 0.0,
            val_conf: 0.001,
            val_iou: 0.6,
            max_det: 300,
            max_train_images: 0,
            autoanchor_bpr: 0.98,
            cache_images: true,
            pretrained: None,
            freeze: 0,
            freeze_epochs: 0,
            tiling: None,
            precision: Default::default(),
        }
    }
}

/// A whole config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The network (`[model]`).
    pub model: ModelConfig,
    /// Training settings (`[train]`).
    #[serde(default)]
    pub train: TrainConfig,
    /// Augmentation (`[augment]`).
    #[serde(default)]
    pub augment: AugmentConfig,
    /// Loss hyper-parameters (`[loss]`).
    #[serde(default)]
    pub loss: LossConfig,
    /// How `fewshot` cuts the photos and what it trains beside them (`[fewshot]`); training
    /// itself ignores it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fewshot: Option<crate::fewshot::FewShotConfig>,
}

/// Why a run's settings are refused. Every one of these is the user's input being wrong.
#[derive(Debug, Error)]
pub enum RunConfigError {
    /// The file could not be read.
    #[error("cannot read config {}", path.display())]
    Read {
        /// The config file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not parse or does not match the schema (`line L, column C: message`).
    #[error("{0}")]
    Parse(String),
    /// A value is out of bounds (the error names field, value and range).
    #[error(transparent)]
    Value(#[from] BoundsError),
    /// The `[augment]` table is out of bounds (the data crate's message, naming the field).
    #[error("{0}")]
    Augment(String),
    /// The config's class count is not the dataset's.
    #[error(
        "model.num_classes = {config} but {} names {data} classes: set num_classes = {data} \
         or train on a dataset with {config}",
        yaml.display()
    )]
    ClassCount {
        /// `[model] num_classes`.
        config: usize,
        /// Classes the dataset's yaml names.
        data: usize,
        /// The dataset.
        yaml: PathBuf,
    },
    /// Not a readable config: not a regular file (a FIFO, a folder), too large, not UTF-8.
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// A `--set KEY=VALUE` override that cannot be applied.
    #[error("--set {0}")]
    Set(String),
    /// A training step of this batch and image size would not fit the memory budget.
    #[error("train.batch = {batch} with train.imgsz = {imgsz} is too large: {source}")]
    Memory {
        /// `train.batch`.
        batch: usize,
        /// `train.imgsz`.
        imgsz: usize,
        /// The budget's refusal (names the bytes, the budget and its env var).
        #[source]
        source: citrus_core::memory::MemoryError,
    },
    /// One of the above, in this file.
    #[error("invalid config {}", path.display())]
    InFile {
        /// The config file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: Box<RunConfigError>,
    },
}

/// `name` must be one normal path component: no separator, not `.` or `..`, not empty.
pub fn check_run_name(field: &str, name: &str) -> Result<(), BoundsError> {
    let mut parts = Path::new(name).components();
    let one_normal = matches!(
        (parts.next(), parts.next()),
        (Some(std::path::Component::Normal(_)), None)
    );
    bounds::rule(
        field,
        one_normal && !name.contains(['/', '\\', '\0']) && name.len() <= 255,
        format!("{name:?} must be one folder name (no `/`, `\\`, `..`; at most 255 bytes)"),
    )
}

impl TrainConfig {
    /// Bounds of every `[train]` field (the model's stride is checked by [`RunConfig`]).
    pub fn validate(&self) -> Result<(), BoundsError> {
        check_run_name("train.name", &self.name)?;
        bounds::rule(
            "train.data",
            !self.data.is_empty(),
            "must name a data.yaml or \"synthetic\"",
        )?;
        let s = &self.synth;
        bounds::in_range("train.synth.images", s.images as u64, 1, MAX_SYNTH_IMAGES)?;
        bounds::float_in("train.synth.val_fraction", s.val_fraction, 0.0, 1.0)?;
        bounds::float_in("train.synth.test_fraction", s.test_fraction, 0.0, 1.0)?;
        bounds::rule(
            "train.synth",
            s.val_fraction + s.test_fraction < 1.0,
            format!(
                "val_fraction + test_fraction = {} leaves no training images",
                s.val_fraction + s.test_fraction
            ),
        )?;
        bounds::in_range("train.imgsz", self.imgsz as u64, 32, MAX_IMGSZ)?;
        bounds::in_range("train.epochs", self.epochs as u64, 1, MAX_EPOCHS)?;
        bounds::in_range("train.batch", self.batch as u64, 1, MAX_BATCH)?;
        bounds::in_range("train.nbs", self.nbs as u64, 1, MAX_NBS)?;
        // Positive rates: a zero one trains nothing.
        positive("train.lr0", self.lr0, 1.0)?;
        positive("train.lrf", self.lrf, 1.0)?;
        below_one("train.momentum", self.momentum)?;
        bounds::float_in("train.weight_decay", self.weight_decay, 0.0, 1.0)?;
        bounds::float_in(
            "train.warmup_epochs",
            self.warmup_epochs,
            0.0,
            MAX_EPOCHS as f64,
        )?;
        bounds::float_in("train.warmup_bias_lr", self.warmup_bias_lr, 0.0, 1.0)?;
        // Decay 1 would freeze the EMA at the initial weights: the saved model learns nothing.
        below_one("train.ema_decay", self.ema_decay)?;
        positive("train.ema_tau", self.ema_tau, 1e9)?;
        // Below 1: a side of imgsz x (1 - multi_scale) must stay above zero.
        bounds::float_in("train.multi_scale", self.multi_scale, 0.0, 0.9)?;
        bounds::float_in("train.val_conf", self.val_conf as f64, 0.0, 1.0)?;
        bounds::float_in("train.val_iou", self.val_iou as f64, 0.0, 1.0)?;
        bounds::in_range("train.max_det", self.max_det as u64, 1, MAX_DET)?;
        bounds::float_in("train.autoanchor_bpr", self.autoanchor_bpr, 0.0, 1.0)?;
        bounds::in_range("train.freeze", self.freeze as u64, 0, 64)?;
        bounds::in_range(
            "train.freeze_epochs",
            self.freeze_epochs as u64,
            0,
            MAX_EPOCHS,
        )?;
        bounds::rule(
            "train.freeze_epochs",
            self.freeze == 0 || self.freeze_epochs > 0,
            "freeze > 0 needs freeze_epochs > 0 (how long the stages stay frozen)",
        )?;
        if let Some(p) = &self.pretrained {
            bounds::rule(
                "train.pretrained",
                p.is_file(),
                format!("{} is not a file", p.display()),
            )?;
        }
        if let Some(h) = &self.tiling {
            h.validate()?;
        }
        Ok(())
    }
}

/// `value` in `(0, hi]`.
fn positive(name: &str, value: f64, hi: f64) -> Result<(), BoundsError> {
    bounds::float_in(name, value, 0.0, hi)?;
    bounds::rule(name, value > 0.0, format!("{value} must be above 0"))
}

/// `value` in `[0, 1)`.
fn below_one(name: &str, value: f64) -> Result<(), BoundsError> {
    bounds::float_in(name, value, 0.0, 1.0)?;
    bounds::rule(name, value < 1.0, format!("{value} must be below 1"))
}

impl RunConfig {
    /// Reads and validates a config file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, RunConfigError> {
        Self::from_file_with(path, &[])
    }

    /// Reads a config file with `KEY=VALUE` overrides applied (the `--set` of `train` and
    /// `ablate`), then validates it. `KEY` is a field's dotted path (`loss.assigner`,
    /// `train.lr0`); `VALUE` is TOML (`0.01`, `true`, `[3, 4, 5]`, `"x"`), a bare word read as
    /// a string (`yolov5`). An unknown key is refused by the schema, as in the file.
    pub fn from_file_with(path: impl AsRef<Path>, sets: &[String]) -> Result<Self, RunConfigError> {
        let path = path.as_ref();
        let in_file = |e: RunConfigError| RunConfigError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        };
        // The core's input guard: a FIFO or a huge file is refused before it is read.
        let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
            .map_err(|e| {
                e.or_io(|source| RunConfigError::Read {
                    path: path.to_path_buf(),
                    source,
                })
            })?;
        let cfg: RunConfig = if sets.is_empty() {
            toml::from_str(&text)
                .map_err(|e| in_file(RunConfigError::Parse(toml_error_line(&text, &e))))?
        } else {
            let mut doc: toml::Table = toml::from_str(&text)
                .map_err(|e| in_file(RunConfigError::Parse(toml_error_line(&text, &e))))?;
            for s in sets {
                apply_set(&mut doc, s)?;
            }
            toml::Value::Table(doc)
                .try_into()
                .map_err(|e: toml::de::Error| {
                    let with = set_flags(sets);
                    in_file(RunConfigError::Parse(format!(
                        "{} (with {with})",
                        e.message()
                    )))
                })?
        };
        cfg.validate().map_err(in_file)?;
        Ok(cfg)
    }

    /// The one validation pass: the model, `[train]`, `[loss]` (one objectness weight per
    /// detection level) and `[augment]`, and the input size against the model's stride.
    pub fn validate(&self) -> Result<(), RunConfigError> {
        self.model.validate()?;
        self.train.validate()?;
        self.loss.validate(self.model.levels.len())?;
        self.augment
            .validate()
            .map_err(|e| RunConfigError::Augment(format!("{e:#}")))?;
        // The loss trains YOLOv5's box parameterization; darknet's (exp sizes, scale_x_y)
        // is for running imported darknet weights, not for training them further.
        bounds::rule(
            "model.decode",
            self.model.decode == citrus_model::config::DecodeKind::Yolov5,
            "training needs decode = \"yolov5\" (the loss trains that box parameterization; \
             \"darknet\" is for running imported darknet weights)",
        )?;
        if let Some(px) = self.fewshot.as_ref().and_then(|f| f.fruit_px) {
            bounds::float_in("fewshot.fruit_px", f64::from(px), 2.0, 1024.0)?;
        }
        let stride = self.model.max_stride();
        bounds::rule(
            "train.imgsz",
            self.train.imgsz.is_multiple_of(stride),
            format!(
                "{} is not a multiple of the model's stride {stride}",
                self.train.imgsz
            ),
        )?;
        Ok(())
    }

    /// Gradient-accumulation steps to reach the nominal batch.
    pub fn accumulate(&self) -> usize {
        ((self.train.nbs as f64 / self.train.batch as f64).round() as usize).max(1)
    }
}

/// Overrides as they are written on a command line: `--set a=1 --set b=2`.
pub fn set_flags(sets: &[String]) -> String {
    let flags: Vec<String> = sets.iter().map(|s| format!("--set {s}")).collect();
    flags.join(" ")
}

/// Sets `doc[a][b]... = value` for one `a.b...=value` override, making missing tables.
fn apply_set(doc: &mut toml::Table, set: &str) -> Result<(), RunConfigError> {
    let bad = |why: String| RunConfigError::Set(format!("{set:?}: {why}"));
    let (key, value) = set
        .split_once('=')
        .ok_or_else(|| bad("expected KEY=VALUE (e.g. loss.assigner=yolov5)".into()))?;
    let parts: Vec<&str> = key.trim().split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(bad(format!("{key:?} is not a dotted field name")));
    }
    let value = value.trim();
    // TOML first (numbers, booleans, arrays, quoted strings), else the word as a string.
    let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let (last, tables) = parts.split_last().expect("split gives one part at least");
    let mut t = doc;
    for (i, p) in tables.iter().enumerate() {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| bad(format!("{} is a value, not a table", parts[..=i].join("."))))?;
    }
    t.insert(last.to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_overrides_fields_and_refuses_unknown_ones() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let p = dir.join("applebbch81.toml");
        let set = |s: &[&str]| {
            RunConfig::from_file_with(&p, &s.iter().map(|x| x.to_string()).collect::<Vec<_>>())
        };
        let base = RunConfig::from_file(&p).unwrap();
        let c = set(&["loss.assigner=yolov5", "train.lr0=0.01", "model.cbam=false"]).unwrap();
        assert_eq!(c.train.lr0, 0.01);
        assert!(!c.model.cbam);
        assert_eq!(c.loss.assigner, Some(crate::loss::config::Assigner::Yolov5));
        assert_ne!(c, base);
        // Overrides are validated like the file's own values, under their field's name.
        // The whole chain, as the binaries print it.
        let err = |s: &[&str]| crate::error::chain_text(&set(s).unwrap_err());
        let e = err(&["train.lr0=-1"]);
        assert!(e.contains("train.lr0"), "{e}");
        let e = err(&["loss.assigne=yolov5"]);
        assert!(e.contains("assigne") && e.contains("--set"), "{e}");
        let e = err(&["train.lr0"]);
        assert!(e.contains("KEY=VALUE"), "{e}");
        let e = err(&["train..lr0=1"]);
        assert!(e.contains("dotted"), "{e}");
        let e = err(&["train.lr0.x=1"]);
        assert!(e.contains("train.lr0 is a value"), "{e}");
        // An enum takes its names only (the precision: fp32 or bf16).
        let c = set(&["train.precision=bf16"]).unwrap();
        assert_eq!(c.train.precision, citrus_model::precision::Precision::Bf16);
        let e = err(&["train.precision=fp16"]);
        assert!(e.contains("fp16") && e.contains("bf16"), "{e}");
    }

    fn default_text() -> String {
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.toml"),
        )
        .unwrap()
    }

    fn err_with(from: &str, to: &str) -> String {
        let text = default_text();
        assert!(text.contains(from), "{from}");
        let cfg: Result<RunConfig, _> = toml::from_str(&text.replacen(from, to, 1));
        match cfg {
            Ok(c) => c.validate().unwrap_err().to_string(),
            Err(e) => toml_error_line(&text, &e),
        }
    }

    #[test]
    fn shipped_run_configs_validate() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for name in ["default.toml", "applebbch81.toml"] {
            RunConfig::from_file(dir.join(name)).unwrap();
        }
    }

    #[test]
    fn out_of_range_hyper_parameters_name_field_and_range() {
        let e = err_with("lr0 = 0.004", "lr0 = 1e30\nmomentum = 0.9");
        assert!(
            e == "train.lr0 = 1000000000000000000000000000000 is outside 0..=1",
            "{e}"
        );
        let e = err_with("lr0 = 0.004", "lr0 = 0.0");
        assert_eq!(e, "train.lr0: 0 must be above 0");
        let e = err_with("lr0 = 0.004", "lr0 = 0.004\nmomentum = nan");
        assert_eq!(e, "train.momentum = NaN is not a finite number");
        let e = err_with("lr0 = 0.004", "lr0 = 0.004\nema_decay = 2");
        assert_eq!(e, "train.ema_decay = 2 is outside 0..=1");
        let e = err_with("lr0 = 0.004", "lr0 = 0.004\nmulti_scale = 1");
        assert_eq!(e, "train.multi_scale = 1 is outside 0..=0.9");
        let e = err_with("lr0 = 0.004", "lr0 = 0.004\nval_iou = 5");
        assert_eq!(e, "train.val_iou = 5 is outside 0..=1");
        let e = err_with("lr0 = 0.004", "lr0 = 0.004\nmax_det = 0");
        assert_eq!(e, "train.max_det = 0 is outside 1..=100000");
        let e = err_with("name = \"default\"", "name = \"../../x\"");
        assert!(
            e.starts_with("train.name: \"../../x\" must be one folder name"),
            "{e}"
        );
        let e = err_with("[augment]", "[loss]\nbox_gain = nan\n[augment]");
        assert_eq!(e, "loss.box_gain = NaN is not a finite number");
        let e = err_with("[augment]", "[loss]\nbalance = [4.0, 1.0]\n[augment]");
        assert!(e.contains("loss.balance") && e.contains("3 levels"), "{e}");
        let e = err_with("scale = 0.3", "scale = nan");
        assert!(e.contains("augment.scale"), "{e}");
        let e = err_with("imgsz = 256", "imgsz = 250");
        assert!(e.contains("multiple of the model's stride 16"), "{e}");
        let e = err_with("imgsz = 256", "imgsz = 4294967280");
        assert!(e.contains("train.imgsz") && e.contains("32..=8192"), "{e}");
    }

    #[test]
    fn file_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("citrus-runcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(
            &p,
            default_text().replace("epochs = 7", "epochs = 7\nepoch = 3"),
        )
        .unwrap();
        let e = RunConfig::from_file(&p).unwrap_err();
        assert!(e.to_string().contains("bad.toml"), "{e}");
        let RunConfigError::InFile { source, .. } = &e else {
            panic!("{e:?}")
        };
        assert!(
            source.to_string().contains("unknown field `epoch`"),
            "{source}"
        );
        assert!(source.to_string().starts_with("line "), "{source}");
        let e = RunConfig::from_file(dir.join("missing.toml")).unwrap_err();
        assert!(matches!(e, RunConfigError::Read { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
