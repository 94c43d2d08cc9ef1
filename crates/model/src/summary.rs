//! Model summary: output shapes, parameter count, GFLOPs counted from the layers during one
//! forward pass (multiply-add = 2 FLOPs), and the weight size.

use burn::prelude::*;
use serde::Serialize;

use crate::detector::Detector;
use crate::flops;

/// One head level's output map.
#[derive(Debug, Clone, Serialize)]
pub struct OutputShape {
    /// Input pixels per cell.
    pub stride: usize,
    /// `anchors * (5 + classes)`.
    pub channels: usize,
    /// Rows of cells.
    pub height: usize,
    /// Columns of cells.
    pub width: usize,
}

/// What `summary` prints: size and cost of a network at one input size.
#[derive(Debug, Clone, Serialize)]
pub struct ModelSummary {
    /// The config's name.
    pub name: String,
    /// Square input side, pixels.
    pub imgsz: usize,
    /// Parameters, BatchNorm running statistics included (burn's count).
    pub params: usize,
    /// Forward FLOPs at `imgsz` (multiply-add = 2), billions.
    pub gflops: f64,
    /// f32 parameters, in MB (10^6 bytes).
    pub weights_mb: f64,
    /// One entry per head level, lowest stride first.
    pub outputs: Vec<OutputShape>,
}

/// A size the network cannot be summarised at.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SummaryError {
    /// Not a positive multiple of the model's stride.
    #[error("imgsz {imgsz} must be a positive multiple of the model's stride {stride}")]
    ImageSize {
        /// The size asked for.
        imgsz: usize,
        /// The model's largest stride.
        stride: usize,
    },
}

/// Runs one forward pass at `imgsz x imgsz` (batch 1) to measure shapes and FLOPs.
pub fn summarize(
    model: &Detector,
    imgsz: usize,
    device: &Device,
) -> Result<ModelSummary, SummaryError> {
    let stride = model.max_stride();
    if imgsz == 0 || !imgsz.is_multiple_of(stride) {
        return Err(SummaryError::ImageSize { imgsz, stride });
    }
    let x = Tensor::<4>::zeros([1, 3, imgsz, imgsz], device);
    let (maps, f) = flops::count(|| model.forward(x));
    let params = model.num_params();
    let outputs = maps
        .iter()
        .zip(model.spec().strides)
        .map(|(m, stride)| {
            let [_, c, h, w] = m.dims();
            OutputShape {
                stride,
                channels: c,
                height: h,
                width: w,
            }
        })
        .collect();
    Ok(ModelSummary {
        name: model.config.name.clone(),
        imgsz,
        params,
        gflops: f / 1e9,
        weights_mb: params as f64 * 4.0 / 1e6,
        outputs,
    })
}

impl std::fmt::Display for ModelSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{} at {}x{}", self.name, self.imgsz, self.imgsz)?;
        writeln!(f, "  {:>6}  {:>8}  {:>10}", "stride", "channels", "map")?;
        for o in &self.outputs {
            writeln!(
                f,
                "  {:>6}  {:>8}  {:>10}",
                o.stride,
                o.channels,
                format!("{}x{}", o.height, o.width)
            )?;
        }
        writeln!(f, "  parameters: {}", self.params)?;
        writeln!(f, "  GFLOPs:     {:.2}", self.gflops)?;
        write!(f, "  weights:    {:.2} MB (f32)", self.weights_mb)
    }
}
