//! citrus-model: AC-YOLO (and YOLOv4) and CA-YOLOv7 (and YOLOv7) in Burn.
//!
//! - [`nn`]: the papers' blocks (CBAM, AcFusion, CoordAttention, Mp, Elan, CSP, SPP, ...).
//! - [`ac_yolo`], [`yolov7`]: the two families, split into backbone and neck.
//! - [`detector`]: a full network from a [`config::ModelConfig`], with the shared head.
//! - [`decode`], [`nms`]: raw head maps to detections.
//! - [`checkpoint`]: SafeTensors weights with the config inside; [`summary`]: size and FLOPs.
//! - [`alloc`]: a caching global allocator for binaries (no page faults on reused tensors).
//! - [`device`]: the backend chosen by name; [`flops`]: conv FLOPs counted during a forward;
//!   [`precision`]: fp32 or bf16 products.
//!
//! Every block documents its paper and its shapes as `[B, C, H, W] -> [B, C', H', W']`.
//! The most used types are re-exported at the root: [`ModelConfig`], [`Detector`],
//! [`HeadSpec`], [`Detection`].

#![warn(missing_docs)]
// Every unsafe block and impl says why it holds (issue 39): the kernels' soundness is argued
// where it is used.
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod ac_yolo;
pub mod alloc;
pub mod checkpoint;
pub mod config;
pub mod decode;
pub mod decode_dense;
pub mod detector;
pub mod device;
pub mod flops;
pub mod nms;
pub mod nn;
pub mod npy;
pub mod onnx;
pub mod precision;
pub mod summary;
pub mod weights;
pub mod yolov7;

pub use config::ModelConfig;
pub use decode::Detection;
pub use detector::{Detector, HeadSpec};
