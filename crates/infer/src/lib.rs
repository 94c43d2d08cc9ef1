//! citrus-infer: the trained detector on images, the one inference layer under both
//! training (validation, `eval --tile`) and deployment (`predict`, the robot's detector).
//!
//! - [`predictor`]: [`PredictConfig`] (the one set of thresholds), [`Predictor`] (letterbox,
//!   forward, decode, class-aware NMS, boxes back in original pixels), [`predict_tensor`] (the
//!   same on an already letterboxed batch, as validation has it) and the one [`Timings`].
//! - [`tiling`] and [`merge`](mod@merge): the AC-YOLO paper's panorama mode (tiles with overlap, boxes
//!   matched across tiles and merged, with SAHI's postprocesses).
//! - [`draw`]: boxes and labels on the image; [`sources`]: what `predict` reads.
//! - [`track`]: an image sequence tracked (`predict --track`): frames detected in order,
//!   their boxes given to a `citrus_track::Tracker`, MOT rows, summaries and the count.
//! - [`error`]: [`InferError`], the one error type of all of these.
//! - `cli` (feature `cli`, default): the panorama-mode flags shared by the binaries, which
//!   are here too (`predict`, `bench_predict`).
//!
//! Box geometry (IoU, IoS) is `citrus_core::geometry`; decoding and NMS are the model
//! crate's.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(feature = "cli")]
pub mod cli;
pub mod draw;
pub mod error;
pub mod merge;
pub mod predictor;
pub mod sources;
pub mod tiling;
pub mod track;

pub use citrus_core::Detection;
pub use error::InferError;
pub use merge::{MatchMetric, MergeConfig, Postprocess, merge};
pub use predictor::{PredictConfig, Predictor, Timings, predict_tensor};
pub use tiling::{ImageDetector, TileConfig, TiledResult, detect_image, detect_tiled};
