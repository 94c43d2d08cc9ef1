//! `summary --config configs/X.toml [--imgsz 640] [--json]`: output shapes, parameters,
//! GFLOPs and weight size of a model variant.

use std::process::ExitCode;

use citrus_core::bounds::{self, MAX_IMGSZ};
use citrus_core::cli;
use citrus_model::config::ModelConfigError;
use citrus_model::{Detector, ModelConfig, device, summary};
use clap::Parser;

#[derive(Parser)]
#[command(about = "Print a model's output levels, parameter count, GFLOPs and weight size")]
struct Args {
    #[arg(long)]
    config: std::path::PathBuf,
    #[arg(long, default_value_t = 640)]
    imgsz: usize,
    #[arg(long)]
    json: bool,
    /// Backend: flex (default), ndarray or wgpu when compiled in.
    #[arg(long)]
    backend: Option<String>,
}

fn run(a: Args) -> anyhow::Result<()> {
    let cfg = ModelConfig::from_file(&a.config).map_err(ModelConfigError::into_cli)?;
    let stride = cfg.max_stride();
    bounds::in_range("--imgsz", a.imgsz as u64, stride as u64, MAX_IMGSZ).map_err(cli::usage)?;
    if !a.imgsz.is_multiple_of(stride) {
        return Err(cli::usage(format!(
            "--imgsz {} must be a multiple of the model's stride {stride}",
            a.imgsz
        )));
    }
    let dev = device::device(a.backend.as_deref())?;
    let model = Detector::new(&cfg, &dev);
    let s = summary::summarize(&model, a.imgsz, &dev)?;
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!("{s}");
    }
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
