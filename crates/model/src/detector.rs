//! The full detector: a family's network, then the shared detection head. Built from a
//! [`ModelConfig`]; `forward` gives the raw head maps that the loss and [`crate::decode`] read.

use burn::prelude::*;

use crate::ac_yolo::{AcYolo, AcYoloConfig};
use crate::config::{Family, ModelConfig};
use crate::nn::head::{ANCHORS_PER_LEVEL, DetectHead, DetectHeadConfig};
use crate::yolov7::{Yolov7, Yolov7Config};

/// The family's body (backbone + neck).
#[derive(Module, Debug)]
pub enum Net {
    /// AC-YOLO or YOLOv4.
    AcYolo(AcYolo),
    /// CA-YOLOv7 or YOLOv7.
    Yolov7(Yolov7),
}

/// What decoding and the loss need to know about the head's output layout.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadSpec {
    /// Stride of each output level, lowest first.
    pub strides: Vec<usize>,
    /// Anchors `[w, h]` in input pixels, three per level.
    pub anchors: Vec<[[f32; 2]; 3]>,
    /// Classes the head predicts.
    pub num_classes: usize,
}

impl HeadSpec {
    /// The layout a [`Detector`] built from `cfg` produces.
    pub fn from_config(cfg: &ModelConfig) -> Self {
        Self {
            strides: cfg.strides(),
            anchors: cfg.anchors.clone(),
            num_classes: cfg.num_classes,
        }
    }

    /// Values per anchor: x, y, w, h, objectness, then one per class.
    pub fn outputs_per_anchor(&self) -> usize {
        5 + self.num_classes
    }

    /// Anchors at each level (always [`ANCHORS_PER_LEVEL`]).
    pub fn anchors_per_level(&self) -> usize {
        ANCHORS_PER_LEVEL
    }
}

/// A whole detector: the family's body and the detection head.
///
/// Shapes: `[B, 3, H, W]` (RGB in 0..1, H and W multiples of the largest stride) -> one map per
/// level `[B, 3 * (5 + nc), H / s, W / s]`.
#[derive(Module, Debug)]
pub struct Detector {
    /// Backbone and neck of the configured family.
    pub net: Net,
    /// The anchor-based output convs.
    pub head: DetectHead,
    /// The config it was built from (saved inside checkpoints, not a parameter).
    #[module(skip)]
    pub config: ModelConfig,
}

impl Detector {
    /// A freshly initialised detector for `cfg`: the family's body, then the head.
    ///
    /// The one constructor that takes a [`ModelConfig`] rather than a block's own config:
    /// the model config is the detector's config (it is saved inside checkpoints).
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let strides = cfg.strides();
        let (net, head_in, implicit) = match cfg.family {
            Family::AcYolo => {
                let c = AcYoloConfig::from_model(cfg);
                (Net::AcYolo(c.init(device)), c.neck.out_channels(), false)
            }
            Family::Yolov7 => {
                let c = Yolov7Config::from_model(cfg);
                (
                    Net::Yolov7(c.init(device)),
                    c.neck.out_channels(),
                    cfg.implicit,
                )
            }
        };
        Self {
            net,
            head: DetectHeadConfig::new(head_in, strides)
                .with_num_classes(cfg.num_classes)
                .with_implicit(implicit)
                .init(device),
            config: cfg.clone(),
        }
    }

    /// Raw head maps, lowest level first (not sigmoid-ed: the loss and decoding do that).
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        static ON_POOL: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let on_pool = crate::nn::env_switch(&ON_POOL, "CITRUS_POOL_FORWARD");
        // At inference the whole pass runs on a worker of the compute pool, so each op's
        // parallel jobs are forked from inside the pool instead of waking it from outside
        // and sleeping (measured: 0.86-0.91 of the time at batch 1, 320 px). Not while FLOPs
        // are counted: the counter is the calling thread's.
        if on_pool
            && rayon::current_thread_index().is_none()
            && !crate::flops::counting()
            && crate::nn::fused::applies(&x)
        {
            return rayon::scope(|_| self.forward_here(x));
        }
        self.forward_here(x)
    }

    /// [`Self::forward`] on the calling thread.
    fn forward_here(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let feats = match &self.net {
            Net::AcYolo(n) => n.forward(x),
            Net::Yolov7(n) => n.forward(x),
        };
        self.head.forward(feats)
    }

    /// The layout of [`Self::forward`]'s output.
    pub fn spec(&self) -> HeadSpec {
        HeadSpec::from_config(&self.config)
    }

    /// Input sides must be multiples of this.
    pub fn max_stride(&self) -> usize {
        self.config.max_stride()
    }
}
