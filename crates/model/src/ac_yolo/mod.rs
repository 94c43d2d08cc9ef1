//! AC-YOLO and its baseline YOLOv4: CSPDarknet backbone, SPP + PANet neck with the AC network
//! and CBAM as switches.

pub mod cspdarknet;
pub mod panet;

use burn::prelude::*;

use crate::config::ModelConfig;
use cspdarknet::{CspDarknet, CspDarknetConfig};
use panet::{Panet, PanetConfig};

/// Configuration of an [`AcYolo`] body.
#[derive(Config, Debug)]
pub struct AcYoloConfig {
    /// The CSPDarknet backbone.
    pub backbone: CspDarknetConfig,
    /// The SPP + PANet neck over the backbone's maps.
    pub neck: PanetConfig,
}

impl AcYoloConfig {
    /// The body for `cfg`.
    pub fn from_model(cfg: &ModelConfig) -> Self {
        Self::new(
            CspDarknetConfig::from_model(cfg),
            PanetConfig::from_model(cfg),
        )
    }

    /// Builds the body with Burn's default initialisation, backbone first.
    pub fn init(&self, device: &Device) -> AcYolo {
        AcYolo {
            backbone: self.backbone.init(device),
            neck: self.neck.init(device),
        }
    }
}

/// AC-YOLO's (or YOLOv4's, with AC and CBAM off) body without the head.
///
/// Shapes: `[B, 3, H, W]` -> per detection level `[B, Panet::out_channels(l), H/s, W/s]`.
#[derive(Module, Debug)]
pub struct AcYolo {
    /// CSPDarknet53, cut at the deepest detection level.
    pub backbone: CspDarknet,
    /// SPP + PANet with the optional AC network and CBAM.
    pub neck: Panet,
}

impl AcYolo {
    /// One map per detection level, lowest first, ready for the head.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        self.neck.forward(self.backbone.forward(x))
    }
}
