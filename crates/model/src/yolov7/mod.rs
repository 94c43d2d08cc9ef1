//! YOLOv7 and CA-YOLOv7 (MP-2-CA in the neck, E-ELAN or MobileNet backbone).

pub mod backbone;
pub mod neck;

use burn::prelude::*;

use crate::config::ModelConfig;
use backbone::{Yolov7Backbone, Yolov7BackboneConfig};
use neck::{Yolov7Neck, Yolov7NeckConfig};

/// Configuration of a [`Yolov7`] body.
#[derive(Config, Debug)]
pub struct Yolov7Config {
    /// The E-ELAN or MobileNetV2 backbone.
    pub backbone: Yolov7BackboneConfig,
    /// The neck over the backbone's three maps.
    pub neck: Yolov7NeckConfig,
}

impl Yolov7Config {
    /// The body for `cfg`.
    pub fn from_model(cfg: &ModelConfig) -> Self {
        let backbone = Yolov7BackboneConfig::from_model(cfg);
        let neck = Yolov7NeckConfig::from_model(cfg, backbone.out_channels());
        Self::new(backbone, neck)
    }

    /// Builds the body with Burn's default initialisation, backbone first.
    pub fn init(&self, device: &Device) -> Yolov7 {
        Yolov7 {
            backbone: self.backbone.init(device),
            neck: self.neck.init(device),
        }
    }
}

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
    /// The three neck maps, stride 8 first, ready for the head.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        self.neck.forward(self.backbone.forward(x))
    }
}
