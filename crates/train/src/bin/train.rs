//! `train --config configs/X.toml [--resume runs/NAME]`: trains a detector and writes
//! `runs/<name>/` (results.csv, plots, weights/best.safetensors, the val report).
//!
//! Exit codes: 0 trained, 1 a runtime error (data, I/O, a diverged run, a run folder whose
//! files disagree), 2 a usage error (a flag or a config value out of bounds, a config that
//! disagrees with its dataset or does not fit the memory budget), 130 interrupted by Ctrl-C
//! or SIGTERM (the run stops at the next safe point and `--resume` continues it).

// The flags' doc comments are clap's help text, where `[train]` reads as written; rustdoc
// would take it for a link.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::PathBuf;
use std::process::ExitCode;

use citrus_core::{bounds, cli};
use citrus_model::alloc::CachingAlloc;
use citrus_train::config::{MAX_EPOCHS, RunConfig, RunConfigError, check_run_name};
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
    /// Run config (model, train, augment, loss tables). Not with --resume (a run keeps its
    /// config).
    #[arg(
        long,
        default_value = "configs/default.toml",
        conflicts_with = "resume"
    )]
    config: PathBuf,
    /// Continue an interrupted run from its last finished epoch.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Override [train] epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Override [train] name (one folder name under --runs).
    #[arg(long)]
    name: Option<String>,
    /// Override [train] data (a data.yaml or "synthetic").
    #[arg(long)]
    data: Option<String>,
    /// Stop (resumably) after this many epochs in this session (at least 1).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    stop_after: Option<usize>,
    /// Parent folder of run folders.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// Backend: flex (default, CPU), or wgpu / cuda / ndarray when built with that feature.
    #[arg(long)]
    device: Option<String>,
    /// Override a field of the config, `KEY=VALUE` (e.g. `--set train.lr0=0.002`,
    /// `--set loss.assigner=yolov5`); repeatable. Not with --resume (a run keeps its config).
    #[arg(long = "set", value_name = "KEY=VALUE", conflicts_with = "resume")]
    sets: Vec<String>,
}

fn main() -> ExitCode {
    let code = cli::run(|| {
        trainer::interrupt::install()?;
        run(Args::parse())
    });
    // A run that finished despite a late signal (in its final report) keeps its code.
    match trainer::interrupt::requested() && code != ExitCode::SUCCESS {
        true => ExitCode::from(trainer::interrupt::EXIT_CODE),
        false => code,
    }
}

/// A run's settings being wrong is the user's invocation being wrong: exit 2.
fn config_usage(e: RunConfigError) -> anyhow::Error {
    cli::usage(cli::format_error(&e.into()))
}

/// A training error: a refused setting is a usage error (exit 2), anything else a runtime
/// error (exit 1).
fn train_error(e: citrus_train::Error) -> anyhow::Error {
    match e.run_config() {
        Some(_) => cli::usage(cli::format_error(&e.into())),
        None => e.into(),
    }
}

/// The config with the command line's overrides, each checked under its flag's name.
fn config(a: &Args) -> anyhow::Result<RunConfig> {
    let mut cfg = RunConfig::from_file_with(&a.config, &a.sets).map_err(config_usage)?;
    if let Some(e) = a.epochs {
        bounds::in_range("--epochs", e as u64, 1, MAX_EPOCHS).map_err(cli::usage)?;
        cfg.train.epochs = e;
    }
    if let Some(n) = &a.name {
        check_run_name("--name", n).map_err(cli::usage)?;
        cfg.train.name = n.clone();
    }
    if let Some(d) = &a.data {
        bounds::rule(
            "--data",
            !d.is_empty(),
            "must name a data.yaml or \"synthetic\"",
        )
        .map_err(cli::usage)?;
        cfg.train.data = d.clone();
    }
    cfg.validate().map_err(config_usage)?;
    Ok(cfg)
}

fn run(a: Args) -> anyhow::Result<()> {
    let opts = trainer::TrainOptions {
        runs_root: a.runs.clone(),
        stop_after: a.stop_after,
        device: a.device.clone(),
    };
    let outcome = match &a.resume {
        Some(dir) => {
            if a.epochs.is_some() || a.name.is_some() || a.data.is_some() {
                eprintln!(
                    "warning: --epochs, --name and --data are ignored with --resume \
                     ({} rules)",
                    dir.join("config.toml").display()
                );
            }
            let cfg = RunConfig::from_file(dir.join("config.toml")).map_err(config_usage)?;
            trainer::train(cfg, Some(dir), &opts).map_err(train_error)?
        }
        None => {
            let cfg = config(&a)?;
            trainer::train(cfg, None, &opts).map_err(train_error)?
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
