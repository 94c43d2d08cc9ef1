//! `summary --config configs/X.toml [--imgsz 640] [--json]`: output shapes, parameters,
//! GFLOPs and weight size of a model variant.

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

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let cfg = ModelConfig::from_file(&a.config)?;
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
