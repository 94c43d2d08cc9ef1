//! Weights on disk: SafeTensors (burn-store) with the model's config in the file's metadata,
//! so a checkpoint says what it is, loading builds the right network, and a file of another
//! architecture is refused with a clear message. Writes are atomic (temp file + rename): an
//! interrupted save never leaves a truncated checkpoint behind.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use anyhow::{Context, bail};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};

use crate::config::ModelConfig;
use crate::detector::Detector;

const CONFIG_KEY: &str = "citrus.model_config";

/// Saves the weights (and BatchNorm running statistics) of `model` to `path` atomically,
/// with `extra` metadata entries beside the config.
pub fn save(model: &Detector, path: &Path, extra: &[(&str, String)]) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = path.with_extension("safetensors.tmp");
    let mut store = SafetensorsStore::from_file(&tmp)
        .overwrite(true)
        .metadata(CONFIG_KEY, serde_json::to_string(&model.config)?);
    for (k, v) in extra {
        store = store.metadata(*k, v.clone());
    }
    model
        .save_into(&mut store)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e:?}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// The `__metadata__` table of a SafeTensors file (read from its JSON header only).
pub fn read_metadata(path: &Path) -> anyhow::Result<HashMap<String, String>> {
    let mut f = std::fs::File::open(path)
        .with_context(|| format!("cannot open checkpoint {}", path.display()))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .with_context(|| format!("{} is not a SafeTensors file (too short)", path.display()))?;
    let len = u64::from_le_bytes(len);
    if len > 100 << 20 {
        bail!(
            "{} is not a SafeTensors file (header length {len})",
            path.display()
        );
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .with_context(|| format!("{} is truncated", path.display()))?;
    let v: serde_json::Value = serde_json::from_slice(&header)
        .with_context(|| format!("{} has no valid SafeTensors header", path.display()))?;
    let mut out = HashMap::new();
    if let Some(m) = v.get("__metadata__").and_then(|m| m.as_object()) {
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

/// The input size the checkpoint was trained at, when its metadata records one: the natural
/// default for inference (a model trained at 256 sees fruit 2.5x smaller at 640).
pub fn trained_imgsz(path: &Path) -> Option<u32> {
    read_metadata(path).ok()?.get(IMGSZ_KEY)?.parse().ok()
}

/// The model config stored in a checkpoint.
pub fn read_config(path: &Path) -> anyhow::Result<ModelConfig> {
    let meta = read_metadata(path)?;
    let json = meta.get(CONFIG_KEY).with_context(|| {
        format!(
            "{} was not written by citrus (no model config inside)",
            path.display()
        )
    })?;
    serde_json::from_str(json).with_context(|| format!("bad model config in {}", path.display()))
}

/// Builds the network a checkpoint describes and loads its weights.
pub fn load(path: &Path, device: &Device) -> anyhow::Result<Detector> {
    let cfg = read_config(path)?;
    let mut model = Detector::new(&cfg, device);
    load_into(&mut model, path)?;
    Ok(model)
}

/// Loads a checkpoint into an existing model, refusing one of a different architecture.
pub fn load_into(model: &mut Detector, path: &Path) -> anyhow::Result<()> {
    let cfg = read_config(path)?;
    if cfg != model.config {
        bail!(
            "{} holds a different architecture: {} ({:?}, width {}, depth {}, levels {:?}, {} classes) \
             but the model is {} ({:?}, width {}, depth {}, levels {:?}, {} classes)",
            path.display(),
            cfg.name,
            cfg.family,
            cfg.width,
            cfg.depth,
            cfg.levels,
            cfg.num_classes,
            model.config.name,
            model.config.family,
            model.config.width,
            model.config.depth,
            model.config.levels,
            model.config.num_classes
        );
    }
    let mut store = SafetensorsStore::from_file(path).allow_partial(false);
    let res = model
        .load_from(&mut store)
        .map_err(|e| anyhow::anyhow!("cannot load {}: {e:?}", path.display()))?;
    if !res.errors.is_empty() || !res.missing.is_empty() {
        bail!(
            "{} does not fit the model: {} errors (first: {:?}), {} missing tensors (first: {:?})",
            path.display(),
            res.errors.len(),
            res.errors.first(),
            res.missing.len(),
            res.missing.first()
        );
    }
    Ok(())
}
