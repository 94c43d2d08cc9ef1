//! citrus-data: datasets, augmentation, anchors and the synthetic orchard.
//! Independent of the model crate (no burn): batches are plain `Vec<f32>`.
//!
//! - [`config`]: `data.yaml` ([`DataConfig`]); [`dataset`]: checked splits ([`Dataset`]);
//!   [`label`]: YOLO label files; [`imageio`]: image checks and decoding; [`report`]: what
//!   the check found; [`cache`]: the label cache.

pub mod anchors;
pub mod augment;
pub mod cache;
pub mod camera;
pub mod coco;
pub mod config;
pub mod convert;
pub mod dataset;
pub mod imageio;
pub mod imgops;
pub mod label;
pub mod letterbox;
pub mod loader;
pub mod report;
pub mod rng;
pub mod synth;
pub mod voc;

pub use anchors::{AnchorResult, KMeansOptions, kmeans_anchors};
pub use augment::{AugmentConfig, Augmenter};
pub use config::DataConfig;
pub use dataset::{CacheMode, Dataset, LoadOptions, Sample};
pub use label::Label;
pub use letterbox::{Letterbox, letterbox};
pub use loader::{Batch, Loader, Target};
pub use report::{Action, CheckReport, Issue};
pub use synth::{FruitSpec, FruitTruth, Scene, SceneConfig, render_scene};
