//! `export --weights W --format onnx --imgsz 640 --out M.onnx [--dynamic-batch]`: writes the
//! detector as ONNX (opset 17, BN folded, RepConv fused, one input `images` `[B, 3, H, W]`, one
//! output `decoded` `[B, N, 5 + nc]`), atomically.
//!
//! Without trained weights, `--config C --seed S` exports a seeded random network with
//! non-trivial BN statistics (`citrus_model::onnx::random`), and `--save-weights W` saves
//! it as a checkpoint so `forward` can run the same network: the deployment path checked
//! end to end on any architecture.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use burn::prelude::*;
use citrus_core::bounds::{self, MAX_IMGSZ};
use citrus_core::cli;
use citrus_model::config::ModelConfigError;
use citrus_model::onnx::{self, ExportOptions};
use citrus_model::{Detector, ModelConfig, checkpoint};
use clap::{Parser, ValueEnum};

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    /// ONNX, opset 17.
    Onnx,
}

#[derive(Parser)]
#[command(about = "Export a detector to ONNX (decoded boxes and scores as the output)")]
struct Args {
    /// A citrus checkpoint (.safetensors).
    #[arg(long, required_unless_present = "config", conflicts_with = "config")]
    weights: Option<PathBuf>,
    /// A model config: export a seeded random network instead of a checkpoint.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of the random network (`--config` only).
    #[arg(long, default_value_t = 0, requires = "config")]
    seed: u64,
    /// Also save the random network as a checkpoint (`--config` only).
    #[arg(long, requires = "config")]
    save_weights: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value = "onnx")]
    format: Format,
    /// Input side in pixels (a multiple of the model's largest stride).
    #[arg(long, default_value_t = 640)]
    imgsz: usize,
    /// The output file.
    #[arg(long)]
    out: PathBuf,
    /// A symbolic batch dimension instead of batch 1.
    #[arg(long)]
    dynamic_batch: bool,
}

fn model(a: &Args, dev: &Device) -> anyhow::Result<Detector> {
    let Some(cfg_path) = &a.config else {
        // clap guarantees one of the two.
        let w = a
            .weights
            .as_ref()
            .ok_or_else(|| cli::usage("--weights or --config"))?;
        return Ok(checkpoint::load(w, dev)?);
    };
    let cfg = ModelConfig::from_file(cfg_path).map_err(ModelConfigError::into_cli)?;
    dev.seed(a.seed);
    let m = onnx::random::randomize_statistics(Detector::new(&cfg, dev), a.seed);
    if let Some(w) = &a.save_weights {
        checkpoint::save(&m, w, &[])?;
    }
    Ok(m)
}

fn run(a: Args) -> anyhow::Result<()> {
    let Format::Onnx = a.format;
    bounds::in_range("--imgsz", a.imgsz as u64, 1, MAX_IMGSZ).map_err(cli::usage)?;
    // Before any work: neither output over an input, the other output or a device node.
    let inputs: Vec<&Path> = [a.weights.as_deref(), a.config.as_deref()]
        .into_iter()
        .flatten()
        .collect();
    citrus_core::fs::check_output(&a.out, &inputs).map_err(cli::usage)?;
    if let Some(w) = &a.save_weights {
        let others: Vec<&Path> = inputs.iter().copied().chain([a.out.as_path()]).collect();
        citrus_core::fs::check_output(w, &others).map_err(cli::usage)?;
    }
    let dev = Device::flex();
    let model = model(&a, &dev)?;
    let stride = model.max_stride();
    if !a.imgsz.is_multiple_of(stride) {
        return Err(cli::usage(format!(
            "--imgsz {} must be a multiple of the model's stride {stride}",
            a.imgsz
        )));
    }
    let t = Instant::now();
    let s = onnx::export(
        &model,
        &ExportOptions::square(a.imgsz, a.dynamic_batch),
        &a.out,
    )?;
    println!(
        "{}: {} at {}x{} -> {} ({} nodes, {} initializers, {:.1} MB, decoded [{}, {}, {}], {:.2} s)",
        model.config.name,
        if a.dynamic_batch {
            "dynamic batch"
        } else {
            "batch 1"
        },
        a.imgsz,
        a.imgsz,
        a.out.display(),
        s.nodes,
        s.initializers,
        s.bytes as f64 / 1e6,
        if a.dynamic_batch {
            "B".to_string()
        } else {
            "1".to_string()
        },
        s.rows,
        s.outputs_per_row,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
