//! The trained model as the simulated field trial's detector: it sees only the rendered RGB
//! frame, like the robot's camera, not the renderer's true boxes.

use image::RgbImage;

use citrus_infer::{Predictor, TileConfig, detect_image};

use citrus_robot::perception::{DetectError, Frame, FruitBox, FruitDetector};

/// A [`Predictor`] (optionally tiled) behind the trial's [`FruitDetector`] trait. All classes
/// are fruit.
pub struct ModelDetector {
    /// The loaded model and its thresholds.
    pub predictor: Predictor,
    /// Panorama mode, when the frames are larger than the model's input.
    pub tile: Option<TileConfig>,
    /// Label shown in the trial report (the weights file).
    pub label: String,
}

impl FruitDetector for ModelDetector {
    fn name(&self) -> String {
        format!(
            "{} ({}, imgsz {}, conf {}{})",
            self.label,
            self.predictor.model().config.name,
            self.predictor.config().imgsz,
            self.predictor.config().conf,
            self.tile.map_or(String::new(), |t| format!(
                ", tiles {} overlap {}",
                t.tile, t.overlap
            ))
        )
    }

    fn detect(&mut self, frame: &Frame) -> Result<Vec<FruitBox>, DetectError> {
        if frame.rgb.len() != frame.width as usize * frame.height as usize * 3 {
            return Err(DetectError::NoImage {
                width: frame.width,
                height: frame.height,
                bytes: frame.rgb.len(),
            });
        }
        let img = RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
            .expect("length checked above");
        // citrus-infer's `InferError`, kept whole (message and causes) in the box.
        let dets = detect_image(&mut self.predictor, &img, self.tile.as_ref())
            .map_err(DetectError::other)?;
        Ok(dets
            .into_iter()
            .map(|d| FruitBox {
                bbox: d.bbox.map(f64::from),
                score: f64::from(d.score),
            })
            .collect())
    }
}
