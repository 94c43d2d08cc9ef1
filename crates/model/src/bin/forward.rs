//! `forward --weights W --input X.npy --out-dir D`: runs a checkpoint on an NCHW float32
//! `.npy` batch and writes the raw head maps (`out0.npy`, `out1.npy`, ... lowest stride first,
//! `[B, anchors, H, W, 5 + nc]`, before the sigmoid) and the dense decoded rows
//! (`decoded.npy`, `[B, N, 5 + nc]`, see `citrus_model::decode_dense`). The reference that
//! ONNX exports and imported weights are compared against.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use burn::prelude::*;
use citrus_core::bounds::MAX_IMGSZ;
use citrus_core::cli;
use citrus_model::decode::LevelDecode;
use citrus_model::decode_dense::{HeadMap, decode_dense, raw_levels};
use citrus_model::{checkpoint, device, npy};
use clap::Parser;

#[derive(Parser)]
#[command(about = "Run a checkpoint on an NCHW float32 .npy and write its raw and decoded outputs")]
struct Args {
    /// A citrus checkpoint (.safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// Input batch, `[B, 3, H, W]` float32 (f64/f16 converted), H and W multiples of the
    /// model's largest stride.
    #[arg(long)]
    input: PathBuf,
    /// Folder for out0.npy, out1.npy, ... and decoded.npy (created if missing).
    #[arg(long)]
    out_dir: PathBuf,
    /// Backend: flex (default), ndarray or wgpu when compiled in.
    #[arg(long)]
    backend: Option<String>,
}

/// Checks the input's shape against the model; the message names the file.
fn check_input(path: &Path, shape: &[usize], stride: usize) -> anyhow::Result<[usize; 4]> {
    let bad = |why: String| anyhow::anyhow!("input {}: {why}", path.display());
    let [b, c, h, w] = <[usize; 4]>::try_from(shape)
        .map_err(|_| bad(format!("shape {shape:?} is not rank 4 [B, 3, H, W]")))?;
    if c != 3 {
        return Err(bad(format!(
            "shape {shape:?} has {c} channels, the model takes 3 (RGB, NCHW)"
        )));
    }
    if b == 0 {
        return Err(bad("the batch is empty".into()));
    }
    for (name, v) in [("height", h), ("width", w)] {
        if v == 0 || v % stride != 0 || v as u64 > MAX_IMGSZ {
            return Err(bad(format!(
                "{name} {v} must be a positive multiple of the model's stride {stride}, \
                 at most {MAX_IMGSZ}"
            )));
        }
    }
    Ok([b, c, h, w])
}

fn run(a: Args) -> anyhow::Result<()> {
    let dev = device::device(a.backend.as_deref())?;
    let model = checkpoint::load(&a.weights, &dev)?;
    let input = npy::read(&a.input)?;
    let dims = check_input(&a.input, &input.shape, model.max_stride())?;
    if let Some(i) = input.data.iter().position(|v| !v.is_finite()) {
        anyhow::bail!(
            "input {}: value {} at flat index {i} is not finite",
            a.input.display(),
            input.data[i]
        );
    }
    let x = Tensor::<4>::from_data(TensorData::new(input.data, dims), &dev);
    let maps: Vec<HeadMap> = model
        .forward(x)
        .into_iter()
        .map(HeadMap::from_tensor)
        .collect();
    let spec = model.spec();
    let raw = raw_levels(&maps, &spec)?;
    let how = LevelDecode::per_level(&model.config);
    let decoded = decode_dense(&maps, &spec, &how)?;
    std::fs::create_dir_all(&a.out_dir)
        .with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    for (i, r) in raw.iter().enumerate() {
        npy::write(&a.out_dir.join(format!("out{i}.npy")), &r.shape, &r.data)?;
    }
    npy::write(
        &a.out_dir.join("decoded.npy"),
        &decoded.shape,
        &decoded.data,
    )?;
    println!(
        "{}: {} levels {:?}, decoded {:?} -> {}",
        model.config.name,
        raw.len(),
        raw.iter().map(|r| r.shape.clone()).collect::<Vec<_>>(),
        decoded.shape,
        a.out_dir.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
