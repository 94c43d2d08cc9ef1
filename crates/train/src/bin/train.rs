//! `train --config configs/X.toml [--resume runs/NAME]`: trains a detector and writes
//! `runs/<name>/` (results.csv, plots, weights/best.safetensors, the val report).

use std::path::PathBuf;

use citrus_model::alloc::CachingAlloc;
use citrus_train::config::RunConfig;
use citrus_train::trainer;
use clap::Parser;

// Reuse large freed blocks: a training step frees and reallocates the same activation and
// gradient sizes every step, and glibc would unmap and re-fault them (about a quarter of the
// step's CPU time in the bench profile; peak memory 4.1 -> 2.5 GiB there). At most 4 GiB is
// held in the cache.
#[global_allocator]
static ALLOC: CachingAlloc = CachingAlloc::new(4 << 30);

#[derive(Parser)]
#[command(about = "Train an AC-YOLO / CA-YOLOv7 detector")]
struct Args {
    /// Run config (model, train, augment, loss tables).
    #[arg(
        long,
        default_value = "configs/default.toml",
        required_unless_present = "resume"
    )]
    config: PathBuf,
    /// Continue an interrupted run from its last finished epoch.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Override [train] epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Override [train] name.
    #[arg(long)]
    name: Option<String>,
    /// Override [train] data (a data.yaml or "synthetic").
    #[arg(long)]
    data: Option<String>,
    /// Stop (resumably) after this many epochs in this session.
    #[arg(long)]
    stop_after: Option<usize>,
    /// Parent folder of run folders.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// Backend: flex (default, CPU), or wgpu / ndarray when built with that feature.
    #[arg(long)]
    device: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let opts = trainer::TrainOptions {
        runs_root: a.runs.clone(),
        stop_after: a.stop_after,
        device: a.device.clone(),
    };
    let outcome = match &a.resume {
        Some(dir) => trainer::train(
            RunConfig::from_file(dir.join("config.toml"))?,
            Some(dir),
            &opts,
        )?,
        None => {
            let mut cfg = RunConfig::from_file(&a.config)?;
            if let Some(e) = a.epochs {
                cfg.train.epochs = e;
            }
            if let Some(n) = &a.name {
                cfg.train.name = n.clone();
            }
            if let Some(d) = &a.data {
                cfg.train.data = d.clone();
            }
            cfg.validate()?;
            trainer::train(cfg, None, &opts)?
        }
    };
    let m = &outcome.final_metrics;
    println!(
        "\n{} epochs in {:.0} s ({:.1} train images/s). Best weights: {}",
        outcome.epochs_run,
        outcome.train_seconds,
        outcome.train_images_per_s,
        outcome.best.display()
    );
    println!(
        "val: P {:.3}  R {:.3}  F1 {:.3}  mAP50 {:.3}  mAP50-95 {:.3}  (report: {})",
        m.precision,
        m.recall,
        m.f1,
        m.map50,
        m.map50_95,
        outcome.run_dir.join("val").display()
    );
    Ok(())
}
