//! ONNX export of a [`Detector`]: opset 17, BatchNorm folded into the convs, RepConv fused
//! into one 3x3 conv, IDetect's implicit knowledge folded into the output convs, and the dense
//! decode in the graph. One input `images` `[B, 3, H, W]` (RGB in 0..1), one output `decoded`
//! `[B, N, 5 + nc]` laid out as [`crate::decode_dense`] describes (YOLOv7's IDetect in eval
//! mode), so a runtime's output compares value for value with the `forward` binary's
//! `decoded.npy`.
//!
//! - [`proto`]: the hand-written protobuf encoder of the ONNX messages used.
//! - [`graph`]: a small graph builder (scoped node names, initializers).
//! - [`blocks`]: one exporter per [`crate::nn`] block; [`nets`]: the bodies, head and decode.
//! - [`random`]: non-trivial BN statistics for checking exports of untrained nets.

pub mod blocks;
pub mod graph;
pub mod nets;
pub mod proto;
pub mod random;

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::detector::Detector;
use proto::{Dim, ModelProto, ValueInfo};

/// The opset written (HardSigmoid, Resize-13, Split-13 with its sizes as an input,
/// ReduceMean/ReduceMax with `axes` as an attribute).
pub const OPSET: i64 = 17;
/// Name of the graph's input.
pub const INPUT: &str = "images";
/// Name of the graph's output.
pub const OUTPUT: &str = "decoded";

/// Why a model could not be exported.
#[derive(Debug, Error)]
pub enum ExportError {
    /// The path is not a readable regular file, or an output would overwrite an input or a
    /// device node (the workspace's one file guard).
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// The input size is not a positive multiple of the model's largest stride.
    #[error(
        "image size {height}x{width} must be a positive multiple of the model's stride {stride}"
    )]
    ImageSize {
        /// Requested height.
        height: usize,
        /// Requested width.
        width: usize,
        /// The model's largest stride.
        stride: usize,
    },
    /// A module setting the exporter does not map to ONNX.
    #[error("cannot export {0}")]
    Unsupported(String),
    /// The file could not be written.
    #[error("cannot write {}", path.display())]
    Io {
        /// The output file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// What to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// Input height in pixels.
    pub height: usize,
    /// Input width in pixels.
    pub width: usize,
    /// A fixed batch size, or `None` for a symbolic `batch` dimension.
    pub batch: Option<usize>,
}

impl ExportOptions {
    /// A square `imgsz` input, batch 1 or dynamic.
    pub fn square(imgsz: usize, dynamic_batch: bool) -> Self {
        Self {
            height: imgsz,
            width: imgsz,
            batch: (!dynamic_batch).then_some(1),
        }
    }
}

/// Facts about a written export.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// Nodes in the graph.
    pub nodes: usize,
    /// Constant tensors.
    pub initializers: usize,
    /// Rows of `decoded` per image.
    pub rows: usize,
    /// Values per row (`5 + nc`).
    pub outputs_per_row: usize,
    /// File size in bytes.
    pub bytes: usize,
}

/// The ONNX model of `model` (BN folded, RepConv fused) and its summary (`bytes` set).
pub fn to_onnx(
    model: &Detector,
    opts: &ExportOptions,
) -> Result<(Vec<u8>, ExportSummary), ExportError> {
    let stride = model.max_stride();
    let (h, w) = (opts.height, opts.width);
    if h == 0 || w == 0 || h % stride != 0 || w % stride != 0 || opts.batch == Some(0) {
        return Err(ExportError::ImageSize {
            height: h,
            width: w,
            stride,
        });
    }
    let mut g = graph::Graph::new();
    let out = nets::detector(&mut g, model, INPUT, [h, w])?;
    // Name the final node's output `decoded` (the last node produced it).
    if let Some(n) = g.nodes.iter_mut().rev().find(|n| n.outputs.contains(&out)) {
        n.outputs = vec![OUTPUT.to_string()];
    }
    let spec = model.spec();
    let rows: usize = spec
        .strides
        .iter()
        .map(|s| spec.anchors_per_level() * (h / s) * (w / s))
        .sum();
    let no = spec.outputs_per_anchor();
    let batch = match opts.batch {
        Some(b) => Dim::Fixed(b),
        None => Dim::Param("batch".into()),
    };
    let cfg = serde_json::to_string(&model.config).unwrap_or_default();
    let m = ModelProto {
        graph_name: model.config.name.clone(),
        inputs: vec![ValueInfo {
            name: INPUT.into(),
            dims: vec![batch.clone(), Dim::Fixed(3), Dim::Fixed(h), Dim::Fixed(w)],
        }],
        outputs: vec![ValueInfo {
            name: OUTPUT.into(),
            dims: vec![batch, Dim::Fixed(rows), Dim::Fixed(no)],
        }],
        opset: OPSET,
        metadata: vec![
            ("citrus.model_config".into(), cfg),
            ("stride".into(), format!("{:?}", spec.strides)),
            ("imgsz".into(), format!("[{h}, {w}]")),
        ],
        doc: format!(
            "{}: images [B, 3, {h}, {w}] RGB 0..1 -> decoded [B, {rows}, {no}] \
             (cx, cy, w, h in pixels, objectness, class scores)",
            model.config.name
        ),
        nodes: std::mem::take(&mut g.nodes),
        initializers: std::mem::take(&mut g.initializers),
    };
    let bytes = m.encode();
    let summary = ExportSummary {
        nodes: m.nodes.len(),
        initializers: m.initializers.len(),
        rows,
        outputs_per_row: no,
        bytes: bytes.len(),
    };
    Ok((bytes, summary))
}

/// Exports `model` to `path` atomically and durably (`citrus_core::fs::write_atomic`).
pub fn export(
    model: &Detector,
    opts: &ExportOptions,
    path: &Path,
) -> Result<ExportSummary, ExportError> {
    let (bytes, summary) = to_onnx(model, opts)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ExportError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    citrus_core::fs::write_atomic(path, &bytes)?;
    Ok(summary)
}
