//! Weights on disk: SafeTensors (burn-store) with the model's config in the file's metadata,
//! so a checkpoint says what it is, loading builds the right network, and a file of another
//! architecture is refused with a clear message. Writes are atomic (temp file + rename): an
//! interrupted save never leaves a truncated checkpoint behind.
//!
//! Reading checks the file before burn-store sees it: the header is parsed and every tensor's
//! extent checked against the file's length (a truncated or garbled file is one line naming
//! it), the model config is validated like a config file's, and the loaded weights must be
//! finite. Weights with NaN or infinite values are refused on save as well.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::{ApplyError, ModuleSnapshot, SafetensorsStore};
use thiserror::Error;

use crate::config::ModelConfig;
use crate::detector::Detector;

const CONFIG_KEY: &str = "citrus.model_config";
/// Largest SafeTensors JSON header read (the safetensors crate's own limit).
const MAX_HEADER: u64 = 100 << 20;

/// Why a checkpoint could not be written or read. Every variant names the file.
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// The path is not a readable regular file, or an output would overwrite an input or a
    /// device node (the workspace's one file guard).
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// The file could not be opened, read or written.
    #[error("cannot {action} checkpoint {}", path.display())]
    Io {
        /// `read` or `write`.
        action: &'static str,
        /// The checkpoint.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not a SafeTensors file (too short, an absurd header length, a header that is not the
    /// format's JSON, tensors that do not tile the data section).
    #[error("{} is not a SafeTensors file: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, in a few words.
        reason: String,
    },
    /// The file ends before the data its header describes.
    #[error("{} is truncated: its header describes {expected} bytes, the file has {actual}", path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Bytes the header accounts for.
        expected: u64,
        /// Bytes in the file.
        actual: u64,
    },
    /// A SafeTensors file without citrus' model config in its metadata.
    #[error("{} was not written by citrus (no model config inside)", path.display())]
    NoConfig {
        /// The file.
        path: PathBuf,
    },
    /// The model config in the metadata does not parse or is out of bounds.
    #[error("{} holds an invalid model config: {reason}", path.display())]
    BadConfig {
        /// The file.
        path: PathBuf,
        /// The parse or bounds error.
        reason: String,
    },
    /// The checkpoint describes another network than the one it is loaded into.
    #[error("{} holds a different architecture: {found} but the model is {expected}", path.display())]
    Architecture {
        /// The file.
        path: PathBuf,
        /// The checkpoint's architecture, in short.
        found: String,
        /// The model's architecture, in short.
        expected: String,
    },
    /// A tensor the model needs is not in the file.
    #[error("{} has no tensor {tensor}", path.display())]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The missing tensor's own name.
        tensor: String,
    },
    /// A tensor of the file has another shape than the model's.
    #[error("{}: tensor {tensor} has shape {found:?} but the model expects {expected:?}", path.display())]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// Its shape in the file.
        found: Vec<usize>,
        /// The model's shape.
        expected: Vec<usize>,
    },
    /// Loaded weights hold NaN or infinite values.
    #[error("{}: tensor {tensor} holds NaN or infinite values", path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The first tensor (in the model's order) with a non-finite value.
        tensor: String,
    },
    /// Refused to save weights holding NaN or infinite values.
    #[error("refusing to write {}: tensor {tensor} holds NaN or infinite values", path.display())]
    NonFiniteSave {
        /// The file that was not written.
        path: PathBuf,
        /// The first tensor (in the model's order) with a non-finite value.
        tensor: String,
    },
    /// burn-store failed otherwise (its message, not its `Debug` dump).
    #[error("cannot {action} {}: {message}", path.display())]
    Store {
        /// `load` or `write`.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// burn-store's message.
        message: String,
    },
}

fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError {
    let path = path.to_path_buf();
    move |source| CheckpointError::Io {
        action,
        path,
        source,
    }
}

/// The name of the first float tensor of `model` (in visit order, as the checkpoint names
/// it) holding a NaN or an infinity; `None` when every value is finite.
pub fn first_non_finite<M: ModuleSnapshot>(model: &M) -> Option<String> {
    model
        .collect(None, None, false)
        .into_iter()
        .filter(|t| t.dtype.is_float())
        .find(|t| match burn::store::bridge::to_data(t) {
            Ok(d) => d.iter::<f32>().any(|v| !v.is_finite()),
            // Bytes that cannot be read back are not trusted either.
            Err(_) => true,
        })
        .map(|t| t.name)
}

/// Saves the weights (and BatchNorm running statistics) of `model` to `path` atomically,
/// with `extra` metadata entries beside the config. Weights with a NaN or an infinity are
/// refused ([`CheckpointError::NonFiniteSave`]) and nothing is written.
pub fn save(
    model: &Detector,
    path: &Path,
    extra: &[(&str, String)],
) -> Result<(), CheckpointError> {
    if let Some(tensor) = first_non_finite(model) {
        return Err(CheckpointError::NonFiniteSave {
            path: path.to_path_buf(),
            tensor,
        });
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io("write", dir))?;
    }
    // A config always serializes (plain fields); the fallback keeps this free of panics.
    let config = serde_json::to_string(&model.config).unwrap_or_default();
    // Serialized in memory, then written by the workspace's one durable write.
    let mut store = SafetensorsStore::from_bytes(None).metadata(CONFIG_KEY, config);
    for (k, v) in extra {
        store = store.metadata(*k, v.clone());
    }
    model
        .save_into(&mut store)
        .map_err(|e| CheckpointError::Store {
            action: "write",
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    let bytes = store.get_bytes().map_err(|e| CheckpointError::Store {
        action: "write",
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    citrus_core::fs::write_atomic(path, &bytes)?;
    Ok(())
}

/// Bytes per element of a SafeTensors dtype.
fn dtype_size(dtype: &str) -> Option<u64> {
    Some(match dtype {
        "F64" | "I64" | "U64" => 8,
        "F32" | "I32" | "U32" => 4,
        "F16" | "BF16" | "I16" | "U16" => 2,
        "I8" | "U8" | "BOOL" | "F8_E4M3" | "F8_E5M2" => 1,
        _ => return None,
    })
}

/// Reads and checks the JSON header: every tensor's dtype, shape and offsets agree, the
/// tensors tile the data section, and the file holds all of it.
fn read_header(path: &Path) -> Result<serde_json::Map<String, serde_json::Value>, CheckpointError> {
    let format = |reason: String| CheckpointError::Format {
        path: path.to_path_buf(),
        reason,
    };
    // Regular files only, checked before opening: opening a FIFO blocks.
    let mut f =
        citrus_core::fs::open_input(path, u64::MAX).map_err(|e| e.or_io(io("read", path)))?;
    let file_len = f.metadata().map_err(io("read", path))?.len();
    let mut len = [0u8; 8];
    if file_len < 8 {
        return Err(format(format!(
            "{file_len} bytes, shorter than the 8-byte header length"
        )));
    }
    f.read_exact(&mut len).map_err(io("read", path))?;
    let len = u64::from_le_bytes(len);
    if len > MAX_HEADER {
        return Err(format(format!("header length {len} is over {MAX_HEADER}")));
    }
    if 8 + len > file_len {
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected: 8 + len,
            actual: file_len,
        });
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header).map_err(io("read", path))?;
    let v: serde_json::Value = serde_json::from_slice(&header)
        .map_err(|e| format(format!("the header is not JSON ({e})")))?;
    let serde_json::Value::Object(map) = v else {
        return Err(format("the header is not a JSON object".into()));
    };
    let mut extents = Vec::new();
    for (name, t) in map.iter().filter(|(k, _)| *k != "__metadata__") {
        let bad = |what: &str| format(format!("tensor {name}: {what}"));
        let dtype = t
            .get("dtype")
            .and_then(|d| d.as_str())
            .ok_or_else(|| bad("no dtype"))?;
        let size = dtype_size(dtype).ok_or_else(|| bad(&format!("unknown dtype {dtype}")))?;
        // Every tensor of a citrus checkpoint is F32 (the model's kernels read f32 slices); a
        // half-precision or f64 file is refused here rather than loaded into tensors that
        // the kernels cannot read.
        if dtype != "F32" {
            return Err(bad(&format!(
                "dtype {dtype}, but citrus weights are F32 (as `train`, `weights import` and \
                 `export --save-weights` write them)"
            )));
        }
        let shape = t
            .get("shape")
            .and_then(|s| s.as_array())
            .ok_or_else(|| bad("no shape"))?;
        let numel = shape
            .iter()
            .try_fold(1u64, |n, d| n.checked_mul(d.as_u64()?));
        let offsets = t
            .get("data_offsets")
            .and_then(|o| o.as_array())
            .filter(|o| o.len() == 2)
            .and_then(|o| Some((o[0].as_u64()?, o[1].as_u64()?)))
            .ok_or_else(|| bad("no data_offsets [start, end]"))?;
        let bytes = numel.and_then(|n| n.checked_mul(size));
        if offsets.1 < offsets.0 || bytes != Some(offsets.1 - offsets.0) {
            return Err(bad("its offsets disagree with its shape and dtype"));
        }
        extents.push(offsets);
    }
    extents.sort_unstable();
    let mut end = 0u64;
    for (start, stop) in extents {
        if start != end {
            return Err(format("the tensors do not tile the data section".into()));
        }
        end = stop;
    }
    let expected = 8 + len + end;
    if expected > file_len {
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected,
            actual: file_len,
        });
    }
    if expected < file_len {
        return Err(format(format!(
            "{} bytes after the last tensor",
            file_len - expected
        )));
    }
    Ok(map)
}

/// The `__metadata__` table of a SafeTensors file, after checking that the header describes
/// the whole file (a truncated or garbled file is an error here, not in burn-store).
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>, CheckpointError> {
    let map = read_header(path)?;
    let mut out = HashMap::new();
    if let Some(m) = map.get("__metadata__").and_then(|m| m.as_object()) {
        for (k, v) in m {
            if let Some(s) = v.as_str() {
                out.insert(k.clone(), s.to_string());
            }
        }
    }
    Ok(out)
}

/// Metadata key of the input size a checkpoint was trained at (written by the trainer).
pub const IMGSZ_KEY: &str = "citrus.imgsz";
/// Metadata key of the class names (a JSON list), written by the trainer.
pub const NAMES_KEY: &str = "citrus.class_names";

/// Metadata key of the tiling a checkpoint wants on whole images (a JSON [`TilingHint`]).
pub const TILING_KEY: &str = "citrus.tiling";

/// How a checkpoint trained on tiles wants a whole photo cut: tiles of `tile` pixels of the
/// photo (each letterboxed to the checkpoint's `citrus.imgsz`), neighbours overlapping by
/// `overlap` of the side, and optionally a pass over the whole image for fruit larger than a
/// tile. Recorded by the trainer from `[train] tiling`, read by `--tile auto`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TilingHint {
    /// Tile side in the photo's pixels.
    pub tile: u32,
    /// Overlap of neighbouring tiles, a fraction of the side in `[0, 0.9]`.
    pub overlap: f32,
    /// Also detect on the whole image at the model size.
    #[serde(default)]
    pub full_pass: bool,
    /// Tile sides `tile`, `tile / 2`, ... (this many; 1 when absent).
    #[serde(default = "one_scale")]
    pub scales: u32,
}

fn one_scale() -> u32 {
    1
}

impl TilingHint {
    /// Bounds: a tile of 32 px to [`citrus_core::bounds::MAX_IMGSZ`], overlap in `[0, 0.9]`.
    pub fn validate(&self) -> Result<(), citrus_core::bounds::BoundsError> {
        use citrus_core::bounds;
        bounds::in_range("tiling.tile", self.tile as u64, 32, bounds::MAX_IMGSZ)?;
        bounds::float_in("tiling.overlap", self.overlap as f64, 0.0, 0.9)?;
        bounds::in_range(
            "tiling.scales",
            self.scales as u64,
            1,
            bounds::MAX_TILE_SCALES,
        )?;
        Ok(())
    }
}

/// The tiling recorded in a checkpoint's metadata: `Ok(None)` when it records none, an error
/// naming the file when the entry is not a valid [`TilingHint`].
pub fn tiling_hint(path: &Path) -> Result<Option<TilingHint>, CheckpointError> {
    let meta = read_metadata(path)?;
    let Some(json) = meta.get(TILING_KEY) else {
        return Ok(None);
    };
    let bad = |reason: String| CheckpointError::BadConfig {
        path: path.to_path_buf(),
        reason: format!("metadata {TILING_KEY}: {reason}"),
    };
    let hint: TilingHint = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
    hint.validate().map_err(|e| bad(e.to_string()))?;
    Ok(Some(hint))
}

/// The input size the checkpoint was trained at, when its metadata records one: the natural
/// default for inference (a model trained at 256 sees fruit 2.5x smaller at 640).
pub fn trained_imgsz(path: &Path) -> Option<u32> {
    read_metadata(path).ok()?.get(IMGSZ_KEY)?.parse().ok()
}

/// The model config stored in a checkpoint, validated like a config file's
/// ([`ModelConfig::validate`]), so a tampered one cannot build a network that panics or
/// exhausts memory.
pub fn read_config(path: &Path) -> Result<ModelConfig, CheckpointError> {
    let meta = read_metadata(path)?;
    let json = meta
        .get(CONFIG_KEY)
        .ok_or_else(|| CheckpointError::NoConfig {
            path: path.to_path_buf(),
        })?;
    let bad = |reason: String| CheckpointError::BadConfig {
        path: path.to_path_buf(),
        reason,
    };
    let cfg: ModelConfig = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
    cfg.validate().map_err(|e| bad(e.to_string()))?;
    Ok(cfg)
}

/// Builds the network a checkpoint describes and loads its weights.
pub fn load(path: &Path, device: &Device) -> Result<Detector, CheckpointError> {
    let cfg = read_config(path)?;
    let mut model = Detector::new(&cfg, device);
    load_into(&mut model, path)?;
    Ok(model)
}

fn describe(c: &ModelConfig) -> String {
    format!(
        "{} ({:?}, width {}, depth {}, levels {:?}, {} classes)",
        c.name, c.family, c.width, c.depth, c.levels, c.num_classes
    )
}

/// Loads a checkpoint into an existing model, refusing one of a different architecture,
/// one that lacks a tensor or holds one of another shape, and weights that are not finite.
/// On an error the model may hold part of the file's weights: discard it.
pub fn load_into(model: &mut Detector, path: &Path) -> Result<(), CheckpointError> {
    let cfg = read_config(path)?;
    if cfg != model.config {
        return Err(CheckpointError::Architecture {
            path: path.to_path_buf(),
            found: describe(&cfg),
            expected: describe(&model.config),
        });
    }
    // Partial and unvalidated, so burn-store hands back the structured result instead of
    // an error whose text is a multi-kilobyte dump; the checks below are the validation.
    let mut store = SafetensorsStore::from_file(path)
        .allow_partial(true)
        .validate(false);
    let res = model
        .load_from(&mut store)
        .map_err(|e| CheckpointError::Store {
            action: "load",
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    if let Some(e) = res.errors.first() {
        return Err(match e {
            ApplyError::ShapeMismatch {
                path: tensor,
                expected,
                found,
            } => CheckpointError::ShapeMismatch {
                path: path.to_path_buf(),
                tensor: tensor.clone(),
                found: found.to_vec(),
                expected: expected.to_vec(),
            },
            other => CheckpointError::Store {
                action: "load",
                path: path.to_path_buf(),
                message: other.to_string(),
            },
        });
    }
    if let Some((tensor, _)) = res.missing.first() {
        return Err(CheckpointError::MissingTensor {
            path: path.to_path_buf(),
            tensor: tensor.clone(),
        });
    }
    if let Some(tensor) = first_non_finite(&*model) {
        return Err(CheckpointError::NonFinite {
            path: path.to_path_buf(),
            tensor,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Detector {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
        )
        .unwrap();
        let mut cfg = ModelConfig::from_toml(&text).unwrap();
        cfg.width = 0.0625;
        Detector::new(&cfg, &Device::flex())
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-ckpt-unit-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn truncated_and_garbled_files_are_one_line_errors() {
        let path = tmp("good.safetensors");
        save(&tiny(), &path, &[]).unwrap();
        read_metadata(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();

        let cut = tmp("cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
        let e = load(&cut, &Device::flex()).unwrap_err();
        assert!(matches!(e, CheckpointError::Truncated { .. }), "{e}");
        assert!(
            e.to_string().contains("cut.safetensors is truncated"),
            "{e}"
        );

        let header_cut = tmp("header-cut.safetensors");
        std::fs::write(&header_cut, &bytes[..20]).unwrap();
        let e = read_config(&header_cut).unwrap_err();
        assert!(matches!(e, CheckpointError::Truncated { .. }), "{e}");

        let junk = tmp("junk.safetensors");
        std::fs::write(&junk, b"\xff\xff\xff\xff\xff\xff\xff\xffhello").unwrap();
        let e = read_config(&junk).unwrap_err().to_string();
        assert!(
            e.contains("not a SafeTensors file") && !e.contains('\n'),
            "{e}"
        );

        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    /// A file whose tensors are all F16, BF16 or F64 (offsets consistent, as a half-precision
    /// export writes them) is a one-line error naming the dtype, not tensors the kernels
    /// cannot read.
    #[test]
    fn tensors_other_than_f32_are_refused() {
        // Its own folder: the other test removes the shared one when it ends.
        let dir = std::env::temp_dir().join(format!("citrus-ckpt-dtype-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f32.safetensors");
        save(&tiny(), &path, &[]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        for (dtype, size) in [("F16", 2), ("BF16", 2), ("F64", 8)] {
            let mut header: serde_json::Map<String, serde_json::Value> =
                serde_json::from_slice(&bytes[8..8 + n]).unwrap();
            // The F32 layout's offsets, rescaled to the element size.
            let mut end = 0u64;
            for (_, t) in header.iter_mut().filter(|(k, _)| *k != "__metadata__") {
                let o = t["data_offsets"].as_array().unwrap();
                let (a, b) = (o[0].as_u64().unwrap() / 4, o[1].as_u64().unwrap() / 4);
                t["dtype"] = dtype.into();
                t["data_offsets"] = serde_json::json!([a * size, b * size]);
                end = end.max(b * size);
            }
            let text = serde_json::to_vec(&header).unwrap();
            let mut file = (text.len() as u64).to_le_bytes().to_vec();
            file.extend_from_slice(&text);
            file.resize(file.len() + end as usize, 0);
            let other = dir.join(format!("{dtype}.safetensors"));
            std::fs::write(&other, &file).unwrap();
            let e = load(&other, &Device::flex()).unwrap_err().to_string();
            assert!(
                e.contains(&format!("dtype {dtype}, but citrus weights are F32"))
                    && !e.contains('\n'),
                "{e}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
