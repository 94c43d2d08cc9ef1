//! `ablate --table ac-yolo|ca-yolov7 --data DATA --imgsz S --epochs N --seeds K
//! [--out benches/ablation] [--rows KEY,...]`: trains every row of a paper's ablation table
//! (or the rows named) at the same budget, evaluates each run's best weights on the test
//! split and writes `<out>/<table>.md` and `<table>.json` (P, R, mAP50, mAP50-95, APs, ARs,
//! params, GFLOPs, train images/s; mean and spread over seeds).
//!
//! Resumable: run it again after an interruption and finished runs are read back, an
//! interrupted one resumes from its last epoch (`runs/ablation/<table>/<row>-s<seed>/`).
//!
//! Exit codes: 0 written, 1 a runtime error, 2 a usage error (a flag, or a row config refused
//! at this size).

// The flags' doc comments are clap's help text, where `[train]` and `<table>` read as
// written; rustdoc would take them for links and HTML.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::path::PathBuf;
use std::process::ExitCode;

use citrus_core::{bounds, cli};
use citrus_model::alloc::CachingAlloc;
use citrus_train::ablation::{AblationOptions, Table, markdown, run_table};
use citrus_train::config::MAX_EPOCHS;
use clap::Parser;

// As in `train`: reuse the training step's large freed blocks (at most 4 GiB cached).
#[global_allocator]
static ALLOC: CachingAlloc = CachingAlloc::new(4 << 30);

/// Most seeds per row.
const MAX_SEEDS: u64 = 100;

#[derive(Parser)]
#[command(about = "Train and evaluate every row of the AC-YOLO or CA-YOLOv7 ablation table")]
struct Args {
    /// The table: ac-yolo (YOLOv4, +AC, +AC +Mish, AC-YOLO) or ca-yolov7 (YOLOv7, CA-YOLOv7,
    /// CA-YOLOv7-MobileNet).
    #[arg(long)]
    table: String,
    /// A data.yaml with a test split, or "synthetic" (the base config's synthetic orchard).
    #[arg(long)]
    data: String,
    /// Training and evaluation input side (a multiple of 32: every row's stride).
    #[arg(long)]
    imgsz: usize,
    /// Epochs of every run.
    #[arg(long)]
    epochs: usize,
    /// Seeds per row (the base config's seed, +1, ...).
    #[arg(long, default_value_t = 1)]
    seeds: usize,
    /// Where <table>.md and <table>.json are written.
    #[arg(long, default_value = "benches/ablation")]
    out: PathBuf,
    /// Run config whose [train], [augment] and [loss] every row trains with.
    #[arg(long, default_value = "configs/applebbch81.toml")]
    base: PathBuf,
    /// Folder of the row configs.
    #[arg(long, default_value = "configs")]
    configs: PathBuf,
    /// Parent of the tables' run folders.
    #[arg(long, default_value = "runs/ablation")]
    runs: PathBuf,
    /// Backend: flex (default, CPU), or wgpu / cuda / ndarray when built with that feature.
    #[arg(long)]
    device: Option<String>,
    /// Only these rows, by key (comma-separated; e.g. `ca-yolov7` with `--set
    /// loss.assigner=yolov5`, for one row under another setting). All rows by default.
    #[arg(long, value_delimiter = ',')]
    rows: Vec<String>,
    /// Override a field of the base config, `KEY=VALUE` (e.g. `--set loss.assigner=yolov5`);
    /// repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}

fn run(a: Args) -> anyhow::Result<()> {
    let table = Table::parse(&a.table).ok_or_else(|| {
        cli::usage(format!(
            "--table {:?}: must be ac-yolo or ca-yolov7",
            a.table
        ))
    })?;
    bounds::in_range("--epochs", a.epochs as u64, 1, MAX_EPOCHS).map_err(cli::usage)?;
    bounds::in_range("--seeds", a.seeds as u64, 1, MAX_SEEDS).map_err(cli::usage)?;
    bounds::rule(
        "--data",
        !a.data.is_empty(),
        "must name a data.yaml or \"synthetic\"",
    )
    .map_err(cli::usage)?;
    let opts = AblationOptions {
        table,
        configs: a.configs,
        base: a.base,
        data: a.data,
        imgsz: a.imgsz,
        epochs: a.epochs,
        seeds: a.seeds,
        runs: a.runs,
        out: a.out,
        device: a.device,
        only: a.rows,
        sets: a.sets,
    };
    opts.rows()
        .map_err(|e| cli::usage(format!("--rows: {e}")))?;
    let report = run_table(&opts).map_err(|e| {
        // A row or base config refused at these settings is the invocation's to fix.
        match e.run_config() {
            Some(_) => cli::usage(cli::format_error(&e.into())),
            None => anyhow::Error::from(e),
        }
    })?;
    print!("{}", markdown(&report));
    let stem = opts.out.join(table.name());
    println!(
        "\nwritten: {} and {}",
        stem.with_extension("md").display(),
        stem.with_extension("json").display()
    );
    Ok(())
}
