//! Writes a darknet fixture of a yolov4-shaped config for `benches/weights/darknet_check.py`:
//! a net with every tensor drawn at random (seeded), its darknet `.cfg` and `.weights` (our
//! writer), a random input, and our outputs for it, so that darknet's own reader (OpenCV's
//! `readNetFromDarknet`) can be compared with our forward pass.
//!
//! `cargo run --release -p citrus-model --example darknet_fixture -- CONFIG OUT_DIR [IMGSZ] [SEED]`
//! writes `OUT_DIR/{model.cfg, model.weights, model-opencv-eps.weights, input.npy, out0.npy..,
//! decoded.npy, meta.json}`;
//! with `OUT_DIR` `-` it prints the `.cfg` only.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use burn::prelude::*;
use citrus_model::decode::LevelDecode;
use citrus_model::weights::darknet::{self, layers};
use citrus_model::weights::{self, NamedTensor, OnMismatch};
use citrus_model::{Detector, ModelConfig};

/// The BatchNorm epsilon of OpenCV's darknet importer (darknet's own is 1e-5).
const OPENCV_BN_EPS: f64 = 1e-6;

/// SplitMix64, seeded.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        lo + (hi - lo) * (((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32)
    }
}

/// A float32 `.npy` (format 1.0) of `values` with `shape`.
fn write_npy(path: &Path, shape: &[usize], values: &[f32]) -> anyhow::Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {tuple}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    values
        .iter()
        .for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
    std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        bail!("usage: darknet_fixture CONFIG OUT_DIR [IMGSZ] [SEED]");
    }
    let cfg = ModelConfig::from_file(&args[0])?;
    let imgsz: usize = args.get(2).map_or(Ok(64), |s| s.parse())?;
    let seed: u64 = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let text = layers::cfg_text(&cfg, imgsz).context("the config has no darknet form")?;
    if args[1] == "-" {
        print!("{text}");
        return Ok(());
    }
    let dir = PathBuf::from(&args[1]);
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("model.cfg"), text)?;

    let mut model = Detector::new(&cfg, &Default::default());
    let mut rng = Rng(seed);
    let tensors = random_weights(&model, &mut rng);
    weights::apply(&mut model, tensors, OnMismatch::Fail)?;
    darknet::write(&model, &dir.join("model.weights"))?;
    write_opencv_eps_variant(&cfg, &model, &dir)?;

    let x: Vec<f32> = (0..3 * imgsz * imgsz)
        .map(|_| rng.uniform(0.0, 1.0))
        .collect();
    write_npy(&dir.join("input.npy"), &[1, 3, imgsz, imgsz], &x)?;
    let (decoded, no) = forward_and_decode(&model, &cfg, x, imgsz, &dir)?;
    write_npy(
        &dir.join("decoded.npy"),
        &[decoded.len() / no, no],
        &decoded,
    )?;
    write_meta(&cfg, &model, imgsz, seed, &dir)?;
    println!("wrote {}", dir.display());
    Ok(())
}

/// Every tensor of `model` drawn uniformly: BN scales and variances in 0.5..1.5, conv
/// weights in +-sqrt(3 / fan_in), the rest in +-0.2.
fn random_weights(model: &Detector, rng: &mut Rng) -> Vec<NamedTensor> {
    weights::shapes(model)
        .into_iter()
        .map(|(name, shape)| {
            let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
            let (lo, hi) = if name.ends_with("running_var") || name.ends_with("gamma") {
                (0.5, 1.5)
            } else if name.ends_with("weight") {
                let s = (3.0 / fan_in as f32).sqrt();
                (-s, s)
            } else {
                (-0.2, 0.2)
            };
            let values = (0..shape.iter().product())
                .map(|_| rng.uniform(lo, hi))
                .collect();
            NamedTensor {
                name,
                shape,
                values,
            }
        })
        .collect()
}

/// `model-opencv-eps.weights`: `model` with every BN variance raised by darknet's epsilon
/// minus OpenCV's.
fn write_opencv_eps_variant(cfg: &ModelConfig, model: &Detector, dir: &Path) -> anyhow::Result<()> {
    // OpenCV's darknet importer normalizes with epsilon 1e-6, darknet with 1e-5: a second
    // file with every variance raised by the difference makes OpenCV compute darknet's
    // normalization, so the check can tell that gap from arithmetic noise.
    // (A fresh net: `apply` on a clone would also change `model`, whose parameters the
    // clone shares.)
    let mut shifted = Detector::new(cfg, &Default::default());
    let gap = (darknet::DARKNET_BN_EPS - OPENCV_BN_EPS) as f32;
    let raised: Vec<NamedTensor> = weights::tensors_of(model)?
        .into_iter()
        .map(|mut t| {
            if t.name.ends_with("running_var") {
                t.values.iter_mut().for_each(|v| *v += gap);
            }
            t
        })
        .collect();
    weights::apply(&mut shifted, raised, OnMismatch::Fail)?;
    darknet::write(&shifted, &dir.join("model-opencv-eps.weights"))?;
    Ok(())
}

/// The forward pass on `x`: each level's raw map as `out{i}.npy`, and every anchor of
/// every cell decoded (cx, cy, w, h in pixels, objectness, classes). Returns the decoded
/// rows and their width.
fn forward_and_decode(
    model: &Detector,
    cfg: &ModelConfig,
    x: Vec<f32>,
    imgsz: usize,
    dir: &Path,
) -> anyhow::Result<(Vec<f32>, usize)> {
    let input = Tensor::<4>::from_data(
        TensorData::new(x, [1, 3, imgsz, imgsz]),
        &Default::default(),
    );
    let maps = model.forward(input);
    let spec = model.spec();
    let how = LevelDecode::per_level(cfg);
    let no = spec.outputs_per_anchor();
    // decoded: rows level, anchor, row, column: cx, cy, w, h (pixels), objectness, classes.
    let mut decoded = Vec::new();
    for (i, m) in maps.into_iter().enumerate() {
        let dims = m.dims();
        let v: Vec<f32> = m
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        write_npy(&dir.join(format!("out{i}.npy")), &dims, &v)?;
        let (h, w) = (dims[2], dims[3]);
        let at = |a: usize, k: usize, y: usize, x: usize| v[((a * no + k) * h + y) * w + x];
        for (a, anchor) in spec.anchors[i].iter().enumerate() {
            for y in 0..h {
                for xx in 0..w {
                    let t = [
                        at(a, 0, y, xx),
                        at(a, 1, y, xx),
                        at(a, 2, y, xx),
                        at(a, 3, y, xx),
                    ];
                    let b = how[i].cxcywh(t, xx as f32, y as f32, spec.strides[i] as f32, *anchor);
                    decoded.extend_from_slice(&b);
                    decoded.extend((4..no).map(|k| sigmoid(at(a, k, y, xx))));
                }
            }
        }
    }
    Ok((decoded, no))
}

/// `meta.json`: what the checking script needs to find the outputs in darknet's layer list.
fn write_meta(
    cfg: &ModelConfig,
    model: &Detector,
    imgsz: usize,
    seed: u64,
    dir: &Path,
) -> anyhow::Result<()> {
    let spec = model.spec();
    let convs = layers::convs(cfg);
    let outs: Vec<usize> = (0..cfg.levels.len())
        .map(|i| {
            let p = format!("head.outs.{i}");
            convs.iter().find(|c| c.path == p).map_or(0, |c| c.index)
        })
        .collect();
    let yolo: Vec<usize> = layers::layers(cfg)
        .iter()
        .enumerate()
        .filter(|(_, l)| matches!(l, layers::Layer::Yolo(_)))
        .map(|(i, _)| i)
        .collect();
    let meta = serde_json::json!({
        "config": cfg.name, "imgsz": imgsz, "seed": seed, "num_classes": cfg.num_classes,
        "strides": spec.strides, "out_layers": outs, "yolo_layers": yolo,
    });
    std::fs::write(dir.join("meta.json"), serde_json::to_string_pretty(&meta)?)?;
    Ok(())
}
