//! PyTorch weights mapped onto our module paths: state_dicts as `torch.save` writes them
//! (zip + pickle, and the older pickle containers), released checkpoints (a pickled dict
//! whose `model` is a pickled module, read by burn-store's pickle reader as the module's
//! state_dict), and `.safetensors` files with PyTorch key names.
//!
//! Only the YOLOv7 family with the E-ELAN backbone has an official naming
//! (`yolov7_keys`); docs/weights.md has the table. Every tensor is widened to f32
//! (fp16, bf16, f64; integers too, for the report).

mod yolov7_keys;

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use burn::store::pytorch_reader::{DType, PytorchError, PytorchReader};
use burn::tensor::f16;

use super::{NamedTensor, WeightsError};
use crate::config::ModelConfig;

/// Largest tensor read, in values (256 MiB as f32): YOLOv7-E6E's largest conv has 15 M. A
/// view can declare far more elements than its storage holds, so this is checked before
/// anything is materialised.
pub const MAX_TENSOR_VALUES: usize = 1 << 26;
/// Largest SafeTensors JSON header read (the safetensors crate's own limit).
const MAX_HEADER: u64 = 100 << 20;

/// How to turn a released checkpoint the reader cannot walk into a plain state_dict (needs
/// the official yolov7 repository on the Python path: the pickle names its classes).
const CONVERSION: &str = "convert it to a plain state_dict in a checkout of the official \
    yolov7 repository (WongKinYiu/yolov7): python -c 'import torch; \
    ckpt = torch.load(\"IN.pt\", map_location=\"cpu\", weights_only=False); \
    torch.save((ckpt[\"model\"] if isinstance(ckpt, dict) else ckpt).float().state_dict(), \"OUT.pt\")'";

/// One tensor of a PyTorch file, widened to f32, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceTensor {
    /// Extents, outermost first (empty for a scalar).
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub values: Vec<f32>,
}

/// Reads the official YOLOv7 weights in `path` (training or deploy graph, see the module
/// doc) as our tensors for the network `cfg` describes. Keys the network has no place for
/// come back under their own names (so [`super::apply`] lists them as unknown); tensors the
/// file lacks are simply absent (listed as missing there).
pub fn read(path: &Path, cfg: &ModelConfig) -> Result<Vec<NamedTensor>, WeightsError> {
    let format = |reason: String| WeightsError::Format {
        path: path.to_path_buf(),
        reason,
    };
    // Refuse an unmappable config before reading a large file.
    yolov7_keys::layout(cfg).map_err(format)?;
    let dict = read_state_dict(path)?;
    let Some(prefix) = weights_prefix(&dict) else {
        let mut some: Vec<&str> = dict.keys().map(String::as_str).take(5).collect();
        if some.is_empty() {
            some.push("none");
        }
        return Err(format(format!(
            "no YOLOv7 weights in it (no key model.0.*; its first keys: {}); if it is a \
             checkpoint the reader could not walk, {CONVERSION}",
            some.join(", ")
        )));
    };
    let map: BTreeMap<String, SourceTensor> = dict
        .into_iter()
        .filter_map(|(k, v)| k.strip_prefix(prefix).map(|k| (k.to_string(), v)))
        .collect();
    yolov7_keys::translate(map, cfg).map_err(format)
}

/// Our tensor name -> the official training-graph key it is read from, for the network `cfg`
/// describes; `Err` says why the config has no official naming.
pub fn official_names(cfg: &ModelConfig) -> Result<HashMap<String, String>, String> {
    Ok(yolov7_keys::official_names(cfg)?.into_iter().collect())
}

/// Where the model's keys start: a plain state_dict (`model.0.conv.weight`), or a checkpoint
/// dict holding it or the pickled module under `model` (released files), `ema`,
/// `state_dict` or `model_state_dict`.
fn weights_prefix(dict: &BTreeMap<String, SourceTensor>) -> Option<&'static str> {
    ["", "model.", "ema.", "state_dict.", "model_state_dict."]
        .into_iter()
        .find(|p| {
            let start = format!("{p}model.0.");
            dict.range(start.clone()..)
                .next()
                .is_some_and(|(k, _)| k.starts_with(&start))
        })
}

/// Every tensor of a PyTorch file (zip, legacy or TAR `torch.save` output, a plain pickle,
/// or SafeTensors), by its dotted key, widened to f32. The container is told from the
/// file's first bytes, not its name.
pub fn read_state_dict(path: &Path) -> Result<BTreeMap<String, SourceTensor>, WeightsError> {
    let format = |reason: String| WeightsError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    // Regular files only, checked before opening: opening a FIFO blocks.
    let mut f =
        citrus_core::fs::open_input(path, super::MAX_WEIGHTS_BYTES).map_err(|e| e.or_io(io))?;
    let meta = f.metadata().map_err(io)?;
    let mut head = [0u8; 512];
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]).map_err(io)? {
            0 => break,
            k => n += k,
        }
    }
    let head = &head[..n];
    let is_zip = head.starts_with(b"PK\x03\x04");
    let is_pickle = head.first() == Some(&0x80);
    let is_tar = head.get(257..262) == Some(b"ustar");
    if is_zip || is_pickle || is_tar {
        return read_pytorch(path);
    }
    if head.len() >= 9 && head[8] == b'{' {
        return read_safetensors(path, meta.len());
    }
    Err(format(format!(
        "neither a PyTorch checkpoint (zip or pickle) nor a SafeTensors file ({} bytes, \
         starting {:02x?})",
        meta.len(),
        &head[..head.len().min(8)]
    )))
}

fn read_pytorch(path: &Path) -> Result<BTreeMap<String, SourceTensor>, WeightsError> {
    let format = |reason: String| WeightsError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let reader = PytorchReader::new(path).map_err(|e| {
        format(match e {
            PytorchError::Pickle(_) | PytorchError::InvalidFormat(_) => {
                format!("cannot walk its pickle ({e}); {CONVERSION}")
            }
            PytorchError::Zip(_) | PytorchError::Io(_) | PytorchError::Tar(_) => {
                format!("truncated or damaged PyTorch checkpoint ({e})")
            }
            other => format!("not a readable PyTorch checkpoint ({other})"),
        })
    })?;
    let mut out = BTreeMap::new();
    for (name, t) in reader.into_tensors() {
        let shape = t.shape().to_vec();
        let n = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .filter(|&n| n <= MAX_TENSOR_VALUES)
            .ok_or_else(|| {
                format(format!(
                    "tensor {name} of shape {shape:?} is over {MAX_TENSOR_VALUES} values"
                ))
            })?;
        let bytes = t
            .read()
            .map_err(|e| format(format!("truncated or damaged tensor data ({e})")))?;
        let values = widen(&bytes, dtype_code(t.dtype()), n).ok_or_else(|| {
            format(format!(
                "tensor {name}: {} bytes for {n} values",
                bytes.len()
            ))
        })?;
        out.insert(name, SourceTensor { shape, values });
    }
    Ok(out)
}

/// The element types a PyTorch or SafeTensors tensor can hold, as far as widening goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Elem {
    F64,
    F32,
    F16,
    Bf16,
    I64,
    I32,
    I16,
    I8,
    U64,
    U32,
    U16,
    U8,
}

impl Elem {
    fn size(self) -> usize {
        match self {
            Elem::F64 | Elem::I64 | Elem::U64 => 8,
            Elem::F32 | Elem::I32 | Elem::U32 => 4,
            Elem::F16 | Elem::Bf16 | Elem::I16 | Elem::U16 => 2,
            Elem::I8 | Elem::U8 => 1,
        }
    }

    fn from_safetensors(s: &str) -> Option<Self> {
        Some(match s {
            "F64" => Elem::F64,
            "F32" => Elem::F32,
            "F16" => Elem::F16,
            "BF16" => Elem::Bf16,
            "I64" => Elem::I64,
            "I32" => Elem::I32,
            "I16" => Elem::I16,
            "I8" => Elem::I8,
            "U64" => Elem::U64,
            "U32" => Elem::U32,
            "U16" => Elem::U16,
            "U8" | "BOOL" => Elem::U8,
            _ => return None,
        })
    }
}

fn dtype_code(d: DType) -> Elem {
    match d {
        DType::F64 => Elem::F64,
        DType::F32 => Elem::F32,
        DType::F16 => Elem::F16,
        DType::BF16 => Elem::Bf16,
        DType::I64 => Elem::I64,
        DType::I32 => Elem::I32,
        DType::I16 => Elem::I16,
        DType::I8 => Elem::I8,
        DType::U64 => Elem::U64,
        DType::U32 => Elem::U32,
        DType::U16 => Elem::U16,
        DType::U8 | DType::Bool => Elem::U8,
    }
}

/// `n` little-endian values of `elem` as f32; `None` when `bytes` is not exactly that long.
fn widen(bytes: &[u8], elem: Elem, n: usize) -> Option<Vec<f32>> {
    let size = elem.size();
    if n.checked_mul(size)? != bytes.len() {
        return None;
    }
    let c = bytes.chunks_exact(size);
    let arr = |b: &[u8]| -> [u8; 8] {
        let mut a = [0u8; 8];
        a[..b.len()].copy_from_slice(b);
        a
    };
    Some(match elem {
        Elem::F32 => c
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Elem::F64 => c.map(|b| f64::from_le_bytes(arr(b)) as f32).collect(),
        Elem::F16 => c
            .map(|b| f16::from_bits(u16::from_le_bytes([b[0], b[1]])).to_f32())
            .collect(),
        // bf16 is the top half of an f32.
        Elem::Bf16 => c
            .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
            .collect(),
        Elem::I64 => c.map(|b| i64::from_le_bytes(arr(b)) as f32).collect(),
        Elem::I32 => c
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32)
            .collect(),
        Elem::I16 => c.map(|b| i16::from_le_bytes([b[0], b[1]]) as f32).collect(),
        Elem::I8 => c.map(|b| b[0] as i8 as f32).collect(),
        Elem::U64 => c.map(|b| u64::from_le_bytes(arr(b)) as f32).collect(),
        Elem::U32 => c
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32)
            .collect(),
        Elem::U16 => c.map(|b| u16::from_le_bytes([b[0], b[1]]) as f32).collect(),
        Elem::U8 => c.map(|b| b[0] as f32).collect(),
    })
}

/// A SafeTensors file with PyTorch key names: the header is checked (dtypes, shapes against
/// offsets, offsets inside the file) before any tensor is read.
fn read_safetensors(
    path: &Path,
    file_len: u64,
) -> Result<BTreeMap<String, SourceTensor>, WeightsError> {
    let format = |reason: String| WeightsError::Format {
        path: path.to_path_buf(),
        reason,
    };
    if file_len < 8 {
        return Err(format(format!(
            "{file_len} bytes, shorter than a SafeTensors header"
        )));
    }
    let bytes = super::read_file(path)?;
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap_or([0; 8]));
    if len > MAX_HEADER || 8 + len > bytes.len() as u64 {
        return Err(format(format!(
            "SafeTensors header of {len} bytes does not fit the file's {} (truncated?)",
            bytes.len()
        )));
    }
    let data = &bytes[8 + len as usize..];
    let header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + len as usize])
            .map_err(|e| format(format!("the SafeTensors header is not a JSON object ({e})")))?;
    let mut out = BTreeMap::new();
    for (name, t) in header.iter().filter(|(k, _)| *k != "__metadata__") {
        let bad = |what: String| format(format!("tensor {name}: {what}"));
        let dtype = t.get("dtype").and_then(|d| d.as_str()).unwrap_or("");
        let elem = Elem::from_safetensors(dtype)
            .ok_or_else(|| bad(format!("dtype {dtype:?} unsupported")))?;
        let shape: Vec<usize> = t
            .get("shape")
            .and_then(|s| s.as_array())
            .and_then(|s| s.iter().map(|d| d.as_u64().map(|d| d as usize)).collect())
            .ok_or_else(|| bad("no shape".into()))?;
        let n = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .filter(|&n| n <= MAX_TENSOR_VALUES)
            .ok_or_else(|| {
                bad(format!(
                    "shape {shape:?} is over {MAX_TENSOR_VALUES} values"
                ))
            })?;
        let (start, end) = t
            .get("data_offsets")
            .and_then(|o| o.as_array())
            .filter(|o| o.len() == 2)
            .and_then(|o| Some((o[0].as_u64()? as usize, o[1].as_u64()? as usize)))
            .ok_or_else(|| bad("no data_offsets [start, end]".into()))?;
        if start > end || end > data.len() {
            return Err(bad(format!(
                "data {start}..{end} outside the file's {} data bytes (truncated?)",
                data.len()
            )));
        }
        let values = widen(&data[start..end], elem, n)
            .ok_or_else(|| bad(format!("{} bytes for {n} values of {dtype}", end - start)))?;
        out.insert(name.clone(), SourceTensor { shape, values });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_dtype_widens_and_lengths_are_checked() {
        let h = |v: f32| f16::from_f32(v).to_bits().to_le_bytes();
        let bytes: Vec<u8> = [1.5f32, -2.25].iter().flat_map(|&v| h(v)).collect();
        assert_eq!(widen(&bytes, Elem::F16, 2), Some(vec![1.5, -2.25]));
        assert_eq!(widen(&bytes, Elem::F16, 3), None);
        let bf: Vec<u8> = [1.5f32, -2.25]
            .iter()
            .flat_map(|v| ((v.to_bits() >> 16) as u16).to_le_bytes())
            .collect();
        assert_eq!(widen(&bf, Elem::Bf16, 2), Some(vec![1.5, -2.25]));
        let d: Vec<u8> = [0.1f64, 3.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(widen(&d, Elem::F64, 2), Some(vec![0.1f64 as f32, 3.0]));
        assert_eq!(widen(&7i64.to_le_bytes(), Elem::I64, 1), Some(vec![7.0]));
        assert_eq!(widen(&[], Elem::F32, usize::MAX), None);
    }

    #[test]
    fn the_weights_prefix_is_found_under_a_checkpoint_key() {
        let t = || SourceTensor {
            shape: vec![1],
            values: vec![0.0],
        };
        let mut d = BTreeMap::new();
        d.insert("model.model.0.conv.weight".to_string(), t());
        d.insert("epoch".to_string(), t());
        assert_eq!(weights_prefix(&d), Some("model."));
        d.insert("model.0.conv.weight".to_string(), t());
        assert_eq!(weights_prefix(&d), Some(""));
        assert_eq!(weights_prefix(&BTreeMap::new()), None);
    }
}
