//! AC-YOLO and its baseline YOLOv4: CSPDarknet backbone, SPP + PANet neck with the AC network
//! and CBAM as switches.

pub mod cspdarknet;
pub mod panet;

use burn::prelude::*;

use crate::config::ModelConfig;
use cspdarknet::CspDarknet;
use panet::Panet;

/// Shapes: `[B, 3, H, W]` -> per detection level `[B, Panet::out_channels(l), H/s, W/s]`.
#[derive(Module, Debug)]
pub struct AcYolo {
    pub backbone: CspDarknet,
    pub neck: Panet,
}

impl AcYolo {
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        Self {
            backbone: CspDarknet::new(cfg, device),
            neck: Panet::new(cfg, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        self.neck.forward(self.backbone.forward(x))
    }
}
