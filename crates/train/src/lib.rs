//! citrus-train: training and evaluation of the detectors.
//!
//! - [`config`]: the run configuration file (`[model]`, `[train]`, `[augment]`, `[loss]`).
//! - [`loss`]: CIoU box loss, objectness and class BCE with YOLOv5's or YOLOv7's OTA target
//!   assignment.
//! - [`optim`]: SGD and AdamW with YOLO's parameter groups, warm-up and schedules, the EMA.
//! - [`trainer`]: the [`Trainer`] (setup, epoch, validate, save) and its [`RunDir`] (the run
//!   folder: results.csv, state, atomic checkpoints, resume).
//! - [`fewshot`]: leave-one-photo-out fine-tuning on a few real photos (tiles, pooled eval).
//! - [`validator`]: a model over a validation loader through the inference layer
//!   (`citrus_infer`), into `citrus_metrics` (its own crate, without Burn: COCOeval-exact
//!   AP, P/R/F1, confusion matrix, reports and plots).
//! - [`ablation`]: the papers' ablation tables, every row trained and tested at one budget.
//! - [`error`]: the trainer's [`Error`] (the few-shot protocol and the ablation tables have
//!   theirs, [`FewShotError`] and [`AblationError`]); the binaries print them.

#![warn(missing_docs)]

pub mod ablation;
pub mod config;
pub mod error;
pub mod fewshot;
pub mod loss;
pub mod optim;
pub mod trainer;
pub mod validator;

pub use ablation::AblationError;
pub use config::{RunConfig, RunConfigError};
pub use error::Error;
pub use fewshot::FewShotError;
pub use trainer::{RunDir, TrainOptions, TrainOutcome, Trainer, train};
pub use validator::validate;
