//! citrus-data: datasets, augmentation, batching, anchors and the synthetic orchard.
//! Independent of the model crate (no burn): batches are plain `Vec<f32>`.
//!
//! Reading a dataset:
//! - [`config`]: `data.yaml` ([`DataConfig`]); [`dataset`]: loading and checking a YOLO
//!   split; [`sample`]: the in-memory [`Dataset`] and [`Sample`]; [`check`]: the per-sample
//!   check and its options ([`LoadOptions`], [`CacheMode`]); [`cache`]: the label cache;
//!   [`label`]: YOLO label files; [`coco`], [`voc`]: the other formats; [`convert`](mod@convert): between
//!   them; [`report`]: what a check found ([`CheckReport`], [`Issue`]).
//!   [`labelme`], [`cvat`]: annotation tools' formats, read too; [`prelabels`]: a detector's
//!   boxes written in all five formats for correction in such a tool ([`write_prelabels`]).
//! - [`imageio`]: the one guarded image decode of the workspace ([`open_rgb`]: regular files
//!   only, byte and pixel limits before any pixel is allocated, truncation refused);
//!   [`textfile`]: the same rule for the text files.
//! - [`error`]: [`DatasetError`], for failures of a dataset as a whole (per-sample problems
//!   are [`Issue`]s of the report, not errors); the loader, the augmentation settings, the
//!   image writer and the synthetic writers have their own ([`LoaderError`],
//!   [`AugmentError`], [`imageio::SaveError`], [`synth::SynthError`]). No module returns
//!   `anyhow`: the binaries (feature `cli`) print these through `citrus_core::cli`.
//!
//! Training input: [`augment`] (composable transforms carrying image and boxes, and the
//! [`Augmenter`] pipeline), [`letterbox`](mod@letterbox), [`imgops`], [`loader`] ([`Loader`] makes
//! deterministic [`Batch`]es), [`rng`] (per-sample seeds), [`anchors`] (k-means++).
//!
//! Synthetic data: [`synth`] (the orchard renderer and dataset writer) (its camera is
//! `citrus_core::camera`, which the robot shares).

#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod anchors;
pub mod augment;
pub mod cache;
pub mod check;
pub mod coco;
pub mod config;
pub mod convert;
mod corners;
pub mod cvat;
pub mod dataset;
pub mod error;
pub mod imageio;
pub mod imgops;
pub mod label;
pub mod labelme;
pub mod letterbox;
pub mod loader;
pub mod prelabels;
pub mod report;
pub mod rng;
pub mod sample;
pub mod synth;
#[cfg(test)]
mod testutil;
pub mod textfile;
pub mod tile_cut;
pub mod turn;
pub mod voc;

pub use anchors::{AnchorResult, KMeansOptions, kmeans_anchors};
pub use augment::{AugmentConfig, AugmentError, Augmenter};
pub use check::{CacheMode, LoadOptions};
pub use config::DataConfig;
pub use convert::{ConvertOptions, Converted, Format, convert};
pub use error::DatasetError;
pub use imageio::{DecodeError, ImageLimits, open_rgb};
pub use label::Label;
pub use letterbox::{Letterbox, letterbox};
pub use loader::{Batch, Loader, LoaderError, Target};
pub use prelabels::{
    LabelFormat, PreLabel, check_prelabels_dir, write_prelabels, write_prelabels_with_inputs,
};
pub use report::{Action, CheckReport, Issue};
pub use sample::{Dataset, Sample};
pub use synth::{FruitSpec, FruitTruth, Scene, SceneConfig, render_scene};
