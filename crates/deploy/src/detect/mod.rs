//! Detection with the trained model: [`predictor`] (letterbox, forward, decode, NMS, boxes in
//! original pixels), [`tiling`] and [`merge`] (the AC-YOLO paper's panorama mode with SAHI's
//! postprocesses), [`draw`] (boxes on the image), [`sources`] (what `predict` reads) and
//! [`robot`] (the model as the simulated trial's detector).

pub mod cli;
pub mod draw;
pub mod merge;
pub mod predictor;
pub mod robot;
pub mod sources;
pub mod tiling;

pub use merge::{MatchMetric, MergeConfig, Postprocess, merge};
pub use predictor::{PredictConfig, Predictor, Timings};
pub use tiling::{ImageDetector, TileConfig, TiledResult, detect_tiled};

use anyhow::Result;
use citrus_model::Detection;
use image::RgbImage;

/// Detects `img` whole, or in tiles when `tile` is given.
pub fn detect_image(
    det: &mut dyn ImageDetector,
    img: &RgbImage,
    tile: Option<&TileConfig>,
) -> Result<Vec<Detection>> {
    match tile {
        Some(t) => Ok(detect_tiled(det, img, t)?.detections),
        None => det.detect(img),
    }
}
