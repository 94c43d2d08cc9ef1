//! A darknet `.weights` writer: our network in darknet's layer order and conventions (the
//! inverse of [`super::read`]), for round-trip tests and for running our weights in darknet or
//! OpenCV's darknet reader with [`super::layers::cfg_text`].

use std::collections::HashMap;
use std::path::Path;

use super::layers::{self, ConvLayer};
use super::{spp_channel_in_darknet, variance_to_darknet};
use crate::detector::Detector;
use crate::weights::{NamedTensor, WeightsError, tensors_of};

/// AlexeyAB's darknet header: version 0.2.5 and a u64 `seen` (20 bytes).
pub fn header_bytes(seen: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(20);
    for v in [0i32, 2, 5] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&seen.to_le_bytes());
    out
}

/// The darknet `.weights` bytes of `model` (a yolov4-shaped config: levels 3-5, 5-conv
/// blocks, no AC network or CBAM).
pub fn to_bytes(model: &Detector) -> Result<Vec<u8>, WeightsError> {
    let cfg = &model.config;
    let refuse = |reason: String| WeightsError::BadTensor {
        name: cfg.name.clone(),
        reason,
    };
    if let Some(why) = layers::layout_error(cfg) {
        return Err(refuse(why));
    }
    if !layers::is_yolov4_layout(cfg) {
        return Err(refuse(
            "only a yolov4-shaped config (levels 3-5, 5-conv blocks, no AC, no CBAM) has a \
             darknet layout"
                .into(),
        ));
    }
    let mut by_name: HashMap<String, NamedTensor> = tensors_of(model)?
        .into_iter()
        .map(|t| (t.name.clone(), t))
        .collect();
    let mut out = header_bytes(0);
    for c in layers::convs(cfg) {
        let mut take = |suffix: &str| {
            let name = format!("{}.{suffix}", c.path);
            by_name
                .remove(&name)
                .ok_or_else(|| WeightsError::BadTensor {
                    name,
                    reason: format!(
                        "darknet layer {} has no such tensor in the network",
                        c.index
                    ),
                })
        };
        let mut put = |v: &[f32]| {
            v.iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes()))
        };
        if c.batch_normalize {
            let (beta, gamma) = (take("bn.beta")?, take("bn.gamma")?);
            let (mean, var) = (take("bn.running_mean")?, take("bn.running_var")?);
            let w = take("conv.weight")?;
            put(&beta.values);
            put(&gamma.values);
            put(&mean.values);
            let var: Vec<f32> = var.values.iter().map(|&v| variance_to_darknet(v)).collect();
            put(&var);
            put(&weights_to_darknet(&c, w)?);
        } else {
            let (b, w) = (take("bias")?, take("weight")?);
            put(&b.values);
            put(&weights_to_darknet(&c, w)?);
        }
    }
    Ok(out)
}

/// Checks the shape against the layer table and undoes the SPP permutation.
fn weights_to_darknet(c: &ConvLayer, w: NamedTensor) -> Result<Vec<f32>, WeightsError> {
    let want = vec![c.filters, c.in_channels, c.size, c.size];
    if w.shape != want {
        return Err(WeightsError::ShapeMismatch {
            name: w.name,
            expected: want,
            found: w.shape,
        });
    }
    if !c.after_spp {
        return Ok(w.values);
    }
    let (o, i, kk) = (want[0], want[1], c.size * c.size);
    let mut out = vec![0.0; w.values.len()];
    for oc in 0..o {
        for ic in 0..i {
            let dst = (oc * i + spp_channel_in_darknet(ic, i / 4)) * kk;
            let src = (oc * i + ic) * kk;
            out[dst..dst + kk].copy_from_slice(&w.values[src..src + kk]);
        }
    }
    Ok(out)
}

/// Writes `model` as a darknet `.weights` file at `path` (see [`to_bytes`]).
pub fn write(model: &Detector, path: &Path) -> Result<(), WeightsError> {
    let bytes = to_bytes(model)?;
    std::fs::write(path, bytes).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })
}
