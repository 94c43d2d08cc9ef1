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

// Large freed blocks reused between forward passes (see `CachingAlloc::for_inference`).
#[global_allocator]
static ALLOC: citrus_model::alloc::CachingAlloc =
    citrus_model::alloc::CachingAlloc::for_inference();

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

/// Working memory of a forward pass as a multiple of its input's bytes (the activations a
/// pass holds at once): an upper estimate, so a batch the machine cannot hold is refused
/// before the pass instead of aborting inside it.
const ACTIVATIONS_PER_INPUT_BYTE: usize = 64;

/// The largest input magnitude a pixel can plausibly have (0..255 images, with margin):
/// above it a non-finite output is blamed on the input, at or below it on the weights.
const PLAUSIBLE_PIXEL: f32 = 1e4;

/// The files `forward` writes for a model of `levels` levels.
fn outputs(dir: &Path, levels: usize) -> Vec<PathBuf> {
    (0..levels)
        .map(|i| dir.join(format!("out{i}.npy")))
        .chain([dir.join("decoded.npy")])
        .collect()
}

fn run(a: Args) -> anyhow::Result<()> {
    let dev = device::device(a.backend.as_deref())?;
    let model = checkpoint::load(&a.weights, &dev)?;
    let outs = outputs(&a.out_dir, model.spec().strides.len());
    for o in &outs {
        citrus_core::fs::check_output(o, &[&a.weights, &a.input]).map_err(cli::usage)?;
    }
    // Shape and memory are checked from the header, before the array is read.
    let dims = check_input(&a.input, &npy::read_shape(&a.input)?, model.max_stride())?;
    citrus_core::memory::check_tensor(
        &format!("the forward pass over {}", a.input.display()),
        &[
            dims[0],
            dims[1],
            dims[2],
            dims[3],
            ACTIVATIONS_PER_INPUT_BYTE,
        ],
        4,
    )?;
    let input = npy::read(&a.input)?;
    if let Some(i) = input.data.iter().position(|v| !v.is_finite()) {
        anyhow::bail!(
            "input {}: value {} at flat index {i} is not finite (NaN, infinite, or an f64 \
             beyond f32's +-3.4e38)",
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
    // Finite inputs can still overflow f32 inside the network (values near 3e38): an
    // all-NaN output is an error, not a result.
    let bad = decoded.data.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        let peak = input_peak(&a.input)?;
        // Pixels scaled to 0..1 (or 0..255) cannot overflow a sane network: then the
        // weights are what overflows.
        let culprit = if peak <= PLAUSIBLE_PIXEL {
            format!(
                "the input's largest magnitude is only {peak:e}, so the weights {} overflow f32",
                a.weights.display()
            )
        } else {
            format!(
                "the input's largest magnitude is {peak:e}; the networks expect pixels scaled \
                 to 0..1"
            )
        };
        anyhow::bail!(
            "input {}: {bad} of the {} decoded values are not finite ({culprit})",
            a.input.display(),
            decoded.data.len()
        );
    }
    std::fs::create_dir_all(&a.out_dir)
        .with_context(|| format!("cannot create {}", a.out_dir.display()))?;
    for (r, path) in raw.iter().zip(&outs) {
        npy::write(path, &r.shape, &r.data)?;
    }
    npy::write(&outs[raw.len()], &decoded.shape, &decoded.data)?;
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

/// The largest magnitude in the input, for the overflow message (read again: the data moved
/// into the tensor).
fn input_peak(path: &Path) -> anyhow::Result<f32> {
    Ok(npy::read(path)?
        .data
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs())))
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
