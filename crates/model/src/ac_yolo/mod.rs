//! AC-YOLO and its baseline YOLOv4: CSPDarknet backbone, SPP + PANet neck with the AC network
//! and CBAM as switches.

pub mod cspdarknet;
pub mod panet;

use burn::prelude::*;

use crate::config::ModelConfig;
use cspdarknet::CspDarknet;
use panet::Panet;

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
    /// The body for `cfg`.
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        Self {
            backbone: CspDarknet::new(cfg, device),
            neck: Panet::new(cfg, device),
        }
    }

    /// One map per detection level, lowest first, ready for the head.
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        self.neck.forward(self.backbone.forward(x))
    }
}
