//! Weights from elsewhere: tensors named by our module paths, applied to a [`Detector`] by
//! name and shape, with a report of what was loaded, skipped and left out.
//!
//! Every importer (PyTorch state_dicts in [`pytorch`], darknet `.weights` in [`darknet`]) and
//! fine-tuning from a `pretrained` file end here: they translate their source into
//! [`NamedTensor`]s carrying our paths (the names a citrus checkpoint uses), and [`apply`] is
//! the one place that checks shapes and writes them into the network.

pub mod darknet;
pub mod pytorch;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::store::ModuleSnapshot;
use burn::tensor::TensorData;
use thiserror::Error;

use crate::checkpoint::{self, CheckpointError};
use crate::detector::Detector;

/// One tensor under our module path (`net.AcYolo.backbone.stem.conv.weight`, ...), f32, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// Our module path, as [`ModuleSnapshot::collect`] names the parameter (enum variants
    /// included: `net.AcYolo.backbone.stem.conv.weight`).
    pub name: String,
    /// Shape, outermost first (PyTorch's layout: conv weights `[out, in, kh, kw]`).
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub values: Vec<f32>,
}

/// What to do with a tensor whose shape differs from the network's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnMismatch {
    /// Refuse the whole import ([`WeightsError::ShapeMismatch`] names the first one).
    Fail,
    /// Leave the network's own (freshly initialised) tensor and list it in
    /// [`ImportReport::skipped`]: fine-tuning onto another class count drops the head so.
    Skip,
}

/// A tensor that was not loaded, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    /// Our module path.
    pub name: String,
    /// The network's shape.
    pub expected: Vec<usize>,
    /// The source's shape.
    pub found: Vec<usize>,
}

/// What [`apply`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImportReport {
    /// Tensors written into the network.
    pub loaded: Vec<String>,
    /// Source tensors of another shape, left at the network's own values.
    pub skipped: Vec<Skipped>,
    /// Network tensors the source does not have (left at their initial values).
    pub missing: Vec<String>,
    /// Source tensors the network does not have.
    pub unknown: Vec<String>,
}

impl ImportReport {
    /// Values loaded, over all loaded tensors.
    pub fn loaded_values(&self, tensors: &[NamedTensor]) -> usize {
        let loaded: std::collections::HashSet<&str> =
            self.loaded.iter().map(String::as_str).collect();
        tensors
            .iter()
            .filter(|t| loaded.contains(t.name.as_str()))
            .map(|t| t.values.len())
            .sum()
    }

    /// Lines for a person: counts, then every skipped, missing and unknown tensor.
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!(
            "loaded {} tensors, skipped {}, missing {}, unknown {}",
            self.loaded.len(),
            self.skipped.len(),
            self.missing.len(),
            self.unknown.len()
        )];
        for s in &self.skipped {
            out.push(format!(
                "skipped {}: the network has {:?}, the source {:?}",
                s.name, s.expected, s.found
            ));
        }
        out.extend(self.missing.iter().map(|n| format!("missing {n}")));
        out.extend(self.unknown.iter().map(|n| format!("unknown {n}")));
        out
    }
}

/// Why weights could not be read or applied. Every variant names the file or the tensor.
#[derive(Debug, Error)]
pub enum WeightsError {
    /// The path is not a readable regular file, or an output would overwrite an input or a
    /// device node (the workspace's one file guard).
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// The file could not be opened or read.
    #[error("cannot read weights {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not in the format it was read as (truncated, garbled, unsupported).
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, in a few words (offsets and counts where they help).
        reason: String,
    },
    /// A tensor's shape differs from the network's (with [`OnMismatch::Fail`]).
    #[error("tensor {name}: the network has shape {expected:?}, the weights {found:?}")]
    ShapeMismatch {
        /// Our module path.
        name: String,
        /// The network's shape.
        expected: Vec<usize>,
        /// The source's shape.
        found: Vec<usize>,
    },
    /// A tensor's value count does not match its shape, or it holds a NaN or an infinity.
    #[error("tensor {name}: {reason}")]
    BadTensor {
        /// Our module path.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// The network could not take the tensors (burn-store's own error).
    #[error("cannot apply weights: {0}")]
    Apply(String),
    /// A citrus checkpoint given as pretrained weights could not be read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Pretrained weights of which no tensor fits the network.
    #[error("{}: no tensor matches the network by name and shape ({reason})", path.display())]
    NothingLoaded {
        /// The weights file.
        path: PathBuf,
        /// The file's architecture against the network's.
        reason: String,
    },
}

/// Shapes of every tensor of `model`, by our module path (the names [`NamedTensor`] uses).
pub fn shapes(model: &Detector) -> Vec<(String, Vec<usize>)> {
    model
        .collect(None, None, false)
        .into_iter()
        .map(|t| (t.name.clone(), t.shape.to_vec()))
        .collect()
}

/// Every float tensor of `model` under our module path (BatchNorm running statistics
/// included), read back from the device.
pub fn tensors_of(model: &Detector) -> Result<Vec<NamedTensor>, WeightsError> {
    model
        .collect(None, None, false)
        .into_iter()
        .filter(|t| t.dtype.is_float())
        .map(|t| {
            let data = burn::store::bridge::to_data(&t)
                .map_err(|e| e.to_string())
                .and_then(|d| {
                    d.convert::<f32>()
                        .try_into_vec::<f32>()
                        .map_err(|e| format!("{e:?}"))
                })
                .map_err(|e| WeightsError::BadTensor {
                    name: t.name.clone(),
                    reason: format!("cannot read it back: {e}"),
                })?;
            Ok(NamedTensor {
                shape: t.shape.to_vec(),
                name: t.name,
                values: data,
            })
        })
        .collect()
}

/// Fine-tuning's start: the tensors of the citrus checkpoint `path` (one written by `train`
/// or by `weights import`) that fit `model` by name and shape. A head for another class count
/// (or anything else of another shape) is left at its fresh initialisation and reported in
/// [`ImportReport::skipped`]; a file of which nothing fits is an error.
pub fn load_pretrained(model: &mut Detector, path: &Path) -> Result<ImportReport, WeightsError> {
    let cfg = checkpoint::read_config(path)?;
    let device = crate::device::device(None).map_err(|e| WeightsError::Apply(e.to_string()))?;
    let source = checkpoint::load(path, &device)?;
    let tensors = tensors_of(&source)?;
    let report = apply(model, tensors, OnMismatch::Skip)?;
    if report.loaded.is_empty() {
        return Err(WeightsError::NothingLoaded {
            path: path.to_path_buf(),
            reason: format!(
                "the file holds {}, the network is {}",
                cfg.name, model.config.name
            ),
        });
    }
    Ok(report)
}

/// Writes `tensors` into `model` by name. Every tensor is checked first (value count, finite
/// values, shape against the network's) so that a refused import changes nothing; with
/// [`OnMismatch::Skip`] a tensor of another shape is left out and reported instead.
pub fn apply(
    model: &mut Detector,
    tensors: Vec<NamedTensor>,
    on_mismatch: OnMismatch,
) -> Result<ImportReport, WeightsError> {
    let own: HashMap<String, Vec<usize>> = shapes(model).into_iter().collect();
    let mut report = ImportReport::default();
    let mut accepted = Vec::with_capacity(tensors.len());
    let mut seen = std::collections::HashSet::new();
    for t in tensors {
        let n: usize = t.shape.iter().product();
        if n != t.values.len() {
            return Err(WeightsError::BadTensor {
                reason: format!(
                    "shape {:?} needs {n} values, it has {}",
                    t.shape,
                    t.values.len()
                ),
                name: t.name,
            });
        }
        if let Some(i) = t.values.iter().position(|v| !v.is_finite()) {
            return Err(WeightsError::BadTensor {
                reason: format!("value {i} is {}", t.values[i]),
                name: t.name,
            });
        }
        if !seen.insert(t.name.clone()) {
            return Err(WeightsError::BadTensor {
                reason: "given twice".into(),
                name: t.name,
            });
        }
        match own.get(&t.name) {
            None => report.unknown.push(t.name),
            Some(expected) if *expected != t.shape => match on_mismatch {
                OnMismatch::Fail => {
                    return Err(WeightsError::ShapeMismatch {
                        name: t.name,
                        expected: expected.clone(),
                        found: t.shape,
                    });
                }
                OnMismatch::Skip => report.skipped.push(Skipped {
                    name: t.name,
                    expected: expected.clone(),
                    found: t.shape,
                }),
            },
            Some(_) => accepted.push(t),
        }
    }
    let given: std::collections::HashSet<&str> = accepted
        .iter()
        .map(|t| t.name.as_str())
        .chain(report.skipped.iter().map(|s| s.name.as_str()))
        .collect();
    let mut missing: Vec<String> = own
        .keys()
        .filter(|k| !given.contains(k.as_str()))
        .cloned()
        .collect();
    missing.sort();
    report.missing = missing;

    let snapshots: Vec<_> = accepted
        .into_iter()
        .map(|t| {
            let data = TensorData::new(t.values, t.shape);
            burn::store::bridge::from_data(data, t.name, None)
        })
        .collect();
    let res = model.apply(snapshots, None, None, false);
    if let Some(e) = res.errors.first() {
        return Err(WeightsError::Apply(e.to_string()));
    }
    report.loaded = res.applied;
    report.loaded.sort();
    Ok(report)
}

/// Largest weights file read whole (YOLOv7-E6E's training checkpoint is under 1 GB).
pub const MAX_WEIGHTS_BYTES: u64 = 4 << 30;

/// Reads `path` as what its extension says (`.safetensors`: our names or PyTorch's;
/// `.pt`/`.pth`: a PyTorch pickle; `.weights`: darknet) is the importers' business; this is the
/// shared helper that maps an I/O error onto [`WeightsError::Io`] naming the file.
pub fn read_file(path: &Path) -> Result<Vec<u8>, WeightsError> {
    citrus_core::fs::read_input(path, MAX_WEIGHTS_BYTES).map_err(|e| {
        e.or_io(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })
    })
}
