//! darknet `.weights` files (AlexeyAB's darknet, yolov4.cfg) mapped onto our module paths.
//!
//! The format: a header (`major`, `minor`, `revision` as little-endian i32, then `seen`, the
//! images trained on, as u64 when `major * 10 + minor >= 2`, else u32), then for every `[convolutional]` layer in `.cfg` order: with `batch_normalize`, the
//! BN biases (beta), scales (gamma), rolling mean and rolling variance, `filters` values
//! each, then the weights `[filters, in, size, size]`; without, the biases, then the weights.
//! No shapes are stored: the layout comes from the config, through the explicit layer table
//! of [`layers`] (darknet index -> our module path).
//!
//! What differs from our network, and how it is handled:
//! - BN epsilon: darknet normalizes with `sqrt(var + 1e-5)`, our BatchNorm with
//!   `sqrt(var + 1e-3)`. The variance is shifted on import, `var' = var + 1e-5 - 1e-3`, which
//!   gives exactly darknet's normalization with our epsilon (and back on export), so no
//!   config or checkpoint changes. A shifted variance can be below zero for channels whose
//!   darknet variance is under 1e-3; `var' + 1e-3` stays positive, which is all BN reads.
//! - SPP: darknet concatenates `[pool13; pool9; pool5; x]` (its route `-1,-3,-5,-6`), ours
//!   `[x; pool5; pool9; pool13]`: the input channels of the conv after SPP are permuted.
//! - Levels: yolov4.cfg's `[yolo]` layers come lowest stride first (8, 16, 32, masks 0,1,2 /
//!   3,4,5 / 6,7,8) as ours do; the output convs `head.outs.{0,1,2}` map in that order.
//! - Class count: read from the file's size when it differs from the config's (yolov4.weights
//!   has 80); the output convs then carry the file's shape, and [`super::apply`] skips or
//!   refuses them.
//! - `yolov4.conv.137`: a file that ends exactly at layer 137 (backbone, SPP, top-down path)
//!   gives only those layers. For a config that is not yolov4-shaped (AC-YOLO: levels 2-4,
//!   3-conv blocks, AC, CBAM) only the stem and the CSP stages it has are shared; each other
//!   darknet layer comes back as one tensor `darknet.<index>` of its raw values, which `apply`
//!   lists as unknown.

/// The darknet layer table: darknet's layers of a yolov4-shaped config with our module paths.
#[path = "darknet/layers.rs"]
pub mod layers;
#[path = "darknet/write.rs"]
mod write;

use std::io::Read;
use std::path::Path;

pub use layers::{ConvLayer, Layer};
pub use write::{header_bytes, to_bytes, write};

use super::{NamedTensor, WeightsError};
use crate::config::ModelConfig;
use citrus_core::bounds::MAX_CLASSES;

/// darknet's BatchNorm epsilon (`normalize_cpu`: `sqrt(variance + .00001f)`).
pub const DARKNET_BN_EPS: f64 = 1e-5;
/// Our BatchNorm epsilon ([`crate::nn::conv::ConvBnActConfig::init`]).
pub const OUR_BN_EPS: f64 = 1e-3;

/// darknet's variance -> ours, so that `var' + OUR_BN_EPS = var + DARKNET_BN_EPS`.
pub fn variance_to_ours(v: f32) -> f32 {
    (v as f64 + DARKNET_BN_EPS - OUR_BN_EPS) as f32
}

/// Our variance -> darknet's (the inverse of [`variance_to_ours`]).
pub fn variance_to_darknet(v: f32) -> f32 {
    (v as f64 + OUR_BN_EPS - DARKNET_BN_EPS) as f32
}

/// Where channel `i` of our `[x; pool5; pool9; pool13]` concatenation (`4 * c` channels)
/// sits in darknet's `[pool13; pool9; pool5; x]`.
pub fn spp_channel_in_darknet(i: usize, c: usize) -> usize {
    (3 - i / c) * c + i % c
}

/// The darknet file header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Format major version (0 in AlexeyAB's darknet).
    pub major: i32,
    /// Format minor version (2 in AlexeyAB's darknet).
    pub minor: i32,
    /// Revision.
    pub revision: i32,
    /// Images seen in training.
    pub seen: u64,
    /// Bytes the header takes: 20 with a u64 `seen`, 16 with a u32.
    pub len: usize,
}

/// Byte sizes of the `.weights` files of a config.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileSizes {
    /// The whole net, with a 20-byte header.
    pub full: usize,
    /// Cut before darknet layer [`Self::cut`] like `yolov4.conv.137`, with a 20-byte header.
    pub partial: usize,
    /// The first layer left out of a partial file (137 for yolov4).
    pub cut: usize,
}

/// The sizes for `cfg` at its class count (header of 20 bytes).
pub fn file_sizes(cfg: &ModelConfig) -> FileSizes {
    let convs = layers::convs(cfg);
    let cut = layers::partial_cut(cfg);
    let sum = |f: &dyn Fn(&ConvLayer) -> bool| -> usize {
        convs.iter().filter(|c| f(c)).map(ConvLayer::values).sum()
    };
    FileSizes {
        full: 20 + 4 * sum(&|_| true),
        partial: 20 + 4 * sum(&|c| c.index < cut),
        cut,
    }
}

fn format_err(path: &Path, reason: String) -> WeightsError {
    WeightsError::Format {
        path: path.to_path_buf(),
        reason,
    }
}

fn i32_at(b: &[u8], at: usize) -> Option<i32> {
    Some(i32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Parses the header at the start of `bytes`.
pub fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, WeightsError> {
    let short = || {
        format_err(
            path,
            format!(
                "{} bytes: too short for a darknet header (16 or 20 bytes)",
                bytes.len()
            ),
        )
    };
    let major = i32_at(bytes, 0).ok_or_else(short)?;
    let minor = i32_at(bytes, 4).ok_or_else(short)?;
    let revision = i32_at(bytes, 8).ok_or_else(short)?;
    if major < 0 || minor < 0 || revision < 0 {
        return Err(format_err(
            path,
            format!(
                "header version {major}.{minor}.{revision} (bytes 0..12): not a darknet \
                 .weights file"
            ),
        ));
    }
    // AlexeyAB darknet's rule (parser.c, load_weights_upto); the product cannot overflow
    // in i64.
    let wide = major as i64 * 10 + minor as i64 >= 2;
    let (seen, len) = if wide {
        let b = bytes.get(12..20).ok_or_else(short)?;
        (u64::from_le_bytes(b.try_into().map_err(|_| short())?), 20)
    } else {
        (i32_at(bytes, 12).ok_or_else(short)? as u32 as u64, 16)
    };
    Ok(Header {
        major,
        minor,
        revision,
        seen,
        len,
    })
}

/// `cfg` with another class count (the file's).
fn with_classes(cfg: &ModelConfig, nc: usize) -> ModelConfig {
    let mut c = cfg.clone();
    c.num_classes = nc;
    c
}

/// The class count a payload of `floats` values implies for a full file, when it is one.
fn classes_from_size(cfg: &ModelConfig, floats: usize) -> Option<usize> {
    let at = |nc| file_sizes(&with_classes(cfg, nc)).full / 4 - 5;
    let (a1, a2) = (at(1), at(2));
    let per_class = a2 - a1;
    let base = a1 - per_class;
    if floats <= base || !(floats - base).is_multiple_of(per_class) {
        return None;
    }
    let nc = (floats - base) / per_class;
    (1..=MAX_CLASSES as usize).contains(&nc).then_some(nc)
}

/// Our names of a shared darknet conv's tensors, in file order (`None` for BN-only slots of a
/// conv without BN).
fn names(c: &ConvLayer) -> [Option<String>; 5] {
    let n = |s: &str| Some(format!("{}.{s}", c.path));
    if c.batch_normalize {
        [
            n("bn.beta"),
            n("bn.gamma"),
            n("bn.running_mean"),
            n("bn.running_var"),
            n("conv.weight"),
        ]
    } else {
        [n("bias"), None, None, None, n("weight")]
    }
}

/// Describes where a payload of `len` bytes after the header stops, against `cfg`'s layout.
fn where_it_ends(cfg: &ModelConfig, header: usize, len: usize) -> String {
    let sizes = file_sizes(cfg);
    let (full, partial) = (sizes.full - 20 + header, sizes.partial - 20 + header);
    let expect = format!(
        "this config's darknet weights are {full} bytes, or {partial} cut at layer {} like \
         yolov4.conv.137",
        sizes.cut
    );
    let end = header + len;
    let mut at = header;
    for c in layers::convs(cfg) {
        let parts: &[(&str, usize)] = if c.batch_normalize {
            &[
                ("biases", c.filters),
                ("scales", c.filters),
                ("rolling_mean", c.filters),
                ("rolling_variance", c.filters),
                ("weights", c.values() - 4 * c.filters),
            ]
        } else {
            &[("biases", c.filters), ("weights", c.values() - c.filters)]
        };
        for &(what, n) in parts {
            if end < at + 4 * n {
                return format!(
                    "ends at byte {end}, inside darknet layer {} ({}), its {what} at bytes \
                     {at}..{}; {expect}",
                    c.index,
                    c.path,
                    at + 4 * n
                );
            }
            at += 4 * n;
        }
        if end == at && end != full {
            return format!(
                "ends at byte {end}, after darknet layer {} ({}); {expect}",
                c.index, c.path
            );
        }
    }
    format!(
        "{} bytes after the last layer (which ends at byte {at}): not this config's weights; \
         {expect}",
        end - at
    )
}

/// Reads a darknet `.weights` file laid out by `cfg`'s yolov4 structure (see the module
/// docs): the whole net, or a file cut at the `yolov4.conv.137` boundary. Tensors come back
/// under our module paths with darknet's values converted (BN variance, SPP channel order),
/// ready for [`super::apply`]. Truncated, oversized or garbled files (a size that matches no
/// layout, a NaN, a negative variance) are [`WeightsError::Format`] errors naming the file,
/// the byte offset and the layer.
pub fn read(path: &Path, cfg: &ModelConfig) -> Result<Vec<NamedTensor>, WeightsError> {
    if let Some(why) = layers::layout_error(cfg) {
        return Err(format_err(path, why));
    }
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    // Regular files only, checked before opening: opening a FIFO blocks.
    let file = citrus_core::fs::open_input(path, u64::MAX).map_err(|e| e.or_io(io))?;
    let meta = file.metadata().map_err(io)?;
    // Bounded read: a file (or a file that grows) larger than the largest layout is refused
    // before it is held in memory.
    let limit = file_sizes(&with_classes(cfg, MAX_CLASSES as usize)).full as u64;
    let mut bytes = Vec::with_capacity(meta.len().min(limit) as usize);
    file.take(limit + 1).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(format_err(
            path,
            format!("more than {limit} bytes: larger than any darknet file of this config"),
        ));
    }
    parse(path, cfg, &bytes)
}

/// [`read`] on bytes already in memory (`path` names them in errors).
pub fn parse(
    path: &Path,
    cfg: &ModelConfig,
    bytes: &[u8],
) -> Result<Vec<NamedTensor>, WeightsError> {
    let header = parse_header(path, bytes)?;
    let payload = bytes.len() - header.len;
    let sizes = file_sizes(cfg);
    let floats = payload / 4;
    let (file_cfg, partial) = if !payload.is_multiple_of(4) {
        return Err(format_err(path, where_it_ends(cfg, header.len, payload)));
    } else if floats == (sizes.full - 20) / 4 {
        (cfg.clone(), false)
    } else if floats == (sizes.partial - 20) / 4 {
        (cfg.clone(), true)
    } else if let Some(nc) = classes_from_size(cfg, floats) {
        (with_classes(cfg, nc), false)
    } else {
        return Err(format_err(path, where_it_ends(cfg, header.len, payload)));
    };
    let cut = if partial { sizes.cut } else { usize::MAX };
    let mut out = Vec::new();
    let mut at = header.len;
    let values = |at: usize, n: usize| -> Vec<f32> {
        bytes[at..at + 4 * n]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    for c in layers::convs(&file_cfg) {
        if c.index >= cut {
            break;
        }
        let shared = layers::shared(cfg, &c);
        let names = names(&c);
        let mut unshared = Vec::new();
        let n = c.filters;
        let mut fields: Vec<(usize, Vec<usize>, &str)> = vec![(0, vec![n], "biases")];
        if c.batch_normalize {
            fields.push((1, vec![n], "scales"));
            fields.push((2, vec![n], "rolling_mean"));
            fields.push((3, vec![n], "rolling_variance"));
        }
        fields.push((4, vec![n, c.in_channels, c.size, c.size], "weights"));
        for (slot, shape, what) in fields {
            let count: usize = shape.iter().product();
            let mut v = values(at, count);
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format_err(
                    path,
                    format!(
                        "byte {}: {} in darknet layer {} ({}), its {what}",
                        at + 4 * i,
                        v[i],
                        c.index,
                        c.path
                    ),
                ));
            }
            if what == "rolling_variance"
                && let Some(i) = v.iter().position(|&x| x < 0.0)
            {
                return Err(format_err(
                    path,
                    format!(
                        "byte {}: negative variance {} in darknet layer {} ({})",
                        at + 4 * i,
                        v[i],
                        c.index,
                        c.path
                    ),
                ));
            }
            at += 4 * count;
            let Some(name) = names[slot].clone().filter(|_| shared) else {
                unshared.extend(v);
                continue;
            };
            if what == "rolling_variance" {
                v.iter_mut().for_each(|x| *x = variance_to_ours(*x));
            }
            if what == "weights" && c.after_spp {
                v = spp_weights_to_ours(&v, &shape);
            }
            out.push(NamedTensor {
                name,
                shape,
                values: v,
            });
        }
        if !unshared.is_empty() {
            // A layer our network lacks: one tensor of darknet's raw values, so that `apply`
            // lists it once as unknown.
            out.push(NamedTensor {
                name: format!("darknet.{}", c.index),
                shape: vec![unshared.len()],
                values: unshared,
            });
        }
    }
    Ok(out)
}

/// Permutes the input channels of the conv after SPP from darknet's concatenation order to
/// ours (`shape` `[out, 4c, k, k]`).
fn spp_weights_to_ours(v: &[f32], shape: &[usize]) -> Vec<f32> {
    let (o, i, kk) = (shape[0], shape[1], shape[2] * shape[3]);
    let c = i / 4;
    let mut out = vec![0.0; v.len()];
    for oc in 0..o {
        for ic in 0..i {
            let src = (oc * i + spp_channel_in_darknet(ic, c)) * kk;
            let dst = (oc * i + ic) * kk;
            out[dst..dst + kk].copy_from_slice(&v[src..src + kk]);
        }
    }
    out
}
