//! YOLOv7 and CA-YOLOv7 (MP-2-CA in the neck, E-ELAN or MobileNet backbone).

pub mod backbone;
pub mod neck;

use burn::prelude::*;

use crate::config::ModelConfig;
use backbone::Yolov7Backbone;
use neck::Yolov7Neck;

/// YOLOv7's (or CA-YOLOv7's) body without the head.
///
/// Shapes: `[B, 3, H, W]` -> `[B, 256w, H/8, W/8]`, `[B, 512w, H/16, W/16]`,
/// `[B, 1024w, H/32, W/32]` (w the width multiplier).
#[derive(Module, Debug)]
pub struct Yolov7 {
    /// E-ELAN or MobileNetV2.
    pub backbone: Yolov7Backbone,
    /// SPPCSPC + ELAN-H PAN with MP-2 (or MP-2-CA) downsampling.
    pub neck: Yolov7Neck,
}

impl Yolov7 {
    /// The body for `cfg`.
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        Self {
            backbone: Yolov7Backbone::new(cfg, device),
            neck: Yolov7Neck::new(cfg, Yolov7Backbone::channels(cfg), device),
        }
    }

    /// The three neck maps, stride 8 first, ready for the head.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        self.neck.forward(self.backbone.forward(x))
    }
}
