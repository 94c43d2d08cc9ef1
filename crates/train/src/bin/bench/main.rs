//! `bench`: CPU speed of the networks, their blocks and the GEMM underneath, written as a JSON
//! file and a table.
//!
//! Every row runs in a child process of its own (this binary with `--child`), so its peak
//! resident memory (`VmHWM`, reset after set-up) is its own and one row's allocations do not
//! warm or fragment the next. `benches/run.sh` runs these rows next to the PyTorch reference
//! (`benches/pytorch/bench.py`) and prints the ratios.
//!
//! ```text
//! cargo run --release -p citrus-train --bin bench -- [--rows infer/ac-yolo-n,gemm] [--threads 2]
//!     [--backend flex|ndarray|wgpu|cuda] [--json out.json] [--table out.md]
//! cargo run --release -p citrus-train --bin bench -- --peak   # one core's ceiling (peak.rs)
//! ```
//! NdArray, wgpu and CUDA need `--features citrus-model/<name>` at build time. On a GPU every
//! timed run ends with a device sync (the backend queues work), and rows report the device
//! allocator's reserved memory beside the process's RSS. Besides the listed rows, `infer/NAME`
//! and `train/NAME` take any `configs/NAME.toml` (`train/ca-yolov7` at batch 16 on a GPU).

// Every unsafe block says why it holds (issue 39), as in citrus-model.
#![deny(clippy::undocumented_unsafe_blocks)]

mod measure;
mod peak;
mod rows;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{Context, bail};
use citrus_core::cli;
use citrus_model::alloc::CachingAlloc;
use clap::Parser;
use serde::{Deserialize, Serialize};

/// Freed tensors' blocks are reused, not unmapped and faulted in again (see
/// `citrus_model::alloc`); the bound is a safety cap, a quarter of the 24 GiB machines the
/// project targets, far above what the rows keep cached.
#[global_allocator]
static ALLOC: CachingAlloc = CachingAlloc::new(6 << 30);

#[derive(Parser, Debug, Clone)]
#[command(about = "Time inference, a training step, blocks and GEMM on the CPU or a GPU")]
struct Args {
    /// Comma-separated rows (default: all; `--list` prints them).
    #[arg(long, value_delimiter = ',')]
    rows: Vec<String>,
    #[arg(long)]
    list: bool,
    /// Print the peak GFLOP/s of one core (register-only FMA and bf16 dot loops) instead of
    /// the rows: the ceiling each row's GFLOP/s is read against.
    #[arg(long)]
    peak: bool,
    /// flex (default), or ndarray, wgpu, cuda (each when built with
    /// `--features citrus-model/<name>`).
    #[arg(long, alias = "device", default_value = "flex")]
    backend: String,
    /// Worker threads of the rayon pool the backend computes on.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long, default_value = "configs")]
    configs: PathBuf,
    #[arg(long, default_value_t = 640)]
    imgsz: usize,
    #[arg(long, default_value_t = 320)]
    train_imgsz: usize,
    #[arg(long, default_value_t = 8)]
    train_batch: usize,
    /// Batch of the full-width `train/ac-yolo` row (what a 2-core CPU trains it at; 16 on a
    /// GPU).
    #[arg(long, default_value_t = rows::FULL_WIDTH_BATCH)]
    full_width_batch: usize,
    /// Side of the square GEMM.
    #[arg(long, default_value_t = 2048)]
    gemm: usize,
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Most timed repetitions of a row.
    #[arg(long, default_value_t = 15)]
    reps: usize,
    /// Fewest timed repetitions of a row.
    #[arg(long, default_value_t = 3)]
    min_reps: usize,
    /// Seconds of timed repetitions a row may take (slow rows get fewer, down to --min-reps).
    #[arg(long, default_value_t = 10.0)]
    budget: f64,
    /// Turn the caching allocator off (freed blocks go back to the system allocator), to
    /// measure what it saves.
    #[arg(long)]
    no_alloc_cache: bool,
    /// Write all results as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the table (markdown) here as well as to stdout.
    #[arg(long)]
    table: Option<PathBuf>,
    /// Internal: run the single row of `--rows` here and print its result as one JSON line.
    #[arg(long, hide = true)]
    child: bool,
}

/// One measured row, the format `benches/compare.py` reads from both implementations.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RowResult {
    row: String,
    implementation: String,
    backend: String,
    threads: usize,
    shape: String,
    median_ms: f64,
    min_ms: f64,
    reps: usize,
    /// CPU time (all threads, user + system) per run: robust to other load on the
    /// machine, unlike the wall-clock median; above the median where threads work in parallel.
    cpu_ms: Option<f64>,
    /// Runs `cpu_ms` was averaged over (more than `reps` for fast rows).
    #[serde(default)]
    cpu_runs: usize,
    /// Peak resident memory during the timed runs (MiB), runtime and weights included.
    peak_rss_mib: Option<f64>,
    /// Memory the device's allocator holds after the timed runs (MiB): on a GPU, the
    /// device memory the row needed (its pools keep their pages); none on the CPU backends.
    #[serde(default)]
    device_reserved_mib: Option<f64>,
    params: Option<usize>,
    /// Convolution GFLOPs of one run.
    gflops: Option<f64>,
    /// `gflops / median`.
    gflops_per_s: Option<f64>,
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}

fn run(args: Args) -> anyhow::Result<()> {
    if args.list {
        println!("{}", rows::ROWS.join("\n"));
        return Ok(());
    }
    if args.peak {
        let peaks = peak::measure();
        print!("{}", peak::table(&peaks));
        if let Some(p) = &args.json {
            write_json(
                p,
                &serde_json::json!({ "implementation": "citrus", "peak": peaks }),
            )?;
        }
        return Ok(());
    }
    let selected: Vec<String> = if args.rows.is_empty() {
        rows::ROWS.iter().map(|r| r.to_string()).collect()
    } else {
        args.rows.clone()
    };
    for r in &selected {
        if !rows::ROWS.contains(&r.as_str()) && !config_row(&args, r) {
            return Err(cli::usage(format!(
                "unknown row '{r}' (rows: {}; or infer/NAME, train/NAME for a config {}/NAME.toml)",
                rows::ROWS.join(", "),
                args.configs.display()
            )));
        }
    }
    if args.child {
        let [row] = selected.as_slice() else {
            return Err(cli::usage("--child runs exactly one row"));
        };
        let result = run_row(&args, row)?;
        println!("{}", serde_json::to_string(&result)?);
        return Ok(());
    }
    let mut results = Vec::new();
    for row in &selected {
        eprint!("{row:<24} ");
        let r = spawn_child(&args, row)?;
        eprintln!("{:>10.2} ms", r.median_ms);
        results.push(r);
    }
    let table = render_table(&results);
    println!("{table}");
    if let Some(p) = &args.table {
        std::fs::write(p, &table).with_context(|| format!("cannot write {}", p.display()))?;
    }
    if let Some(p) = &args.json {
        write_json(
            p,
            &serde_json::json!({ "implementation": "citrus", "rows": results }),
        )?;
    }
    Ok(())
}

/// `doc` as pretty JSON at `path` (the `--json` of the rows and of `--peak`).
fn write_json(path: &Path, doc: &serde_json::Value) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(doc)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// `infer/NAME` or `train/NAME` for a network config in `--configs` outside the default rows.
fn config_row(args: &Args, row: &str) -> bool {
    match row.split_once('/') {
        Some(("infer" | "train", name)) => {
            !name.is_empty()
                && !name.contains(['/', '.'])
                && args.configs.join(format!("{name}.toml")).is_file()
        }
        _ => false,
    }
}

/// Runs this binary on one row in a fresh process and reads back its JSON line.
fn spawn_child(args: &Args, row: &str) -> anyhow::Result<RowResult> {
    let exe = std::env::current_exe()?;
    let out = Command::new(exe)
        .arg("--child")
        .args(["--rows", row, "--backend", &args.backend])
        .arg("--configs")
        .arg(&args.configs)
        .args(
            [
                ("--threads", args.threads.to_string()),
                ("--imgsz", args.imgsz.to_string()),
                ("--train-imgsz", args.train_imgsz.to_string()),
                ("--train-batch", args.train_batch.to_string()),
                ("--full-width-batch", args.full_width_batch.to_string()),
                ("--gemm", args.gemm.to_string()),
                ("--warmup", args.warmup.to_string()),
                ("--reps", args.reps.to_string()),
                ("--min-reps", args.min_reps.to_string()),
                ("--budget", args.budget.to_string()),
            ]
            .iter()
            .flat_map(|(k, v)| [k.to_string(), v.clone()]),
        )
        .args(args.no_alloc_cache.then_some("--no-alloc-cache"))
        .env("RAYON_NUM_THREADS", args.threads.to_string())
        .output()?;
    if !out.status.success() {
        bail!(
            "row {row} failed ({}):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8(out.stdout)?;
    let line = stdout.lines().last().context("the child printed nothing")?;
    Ok(serde_json::from_str(line)?)
}

/// Builds and times one row in this process.
fn run_row(args: &Args, row: &str) -> anyhow::Result<RowResult> {
    if args.no_alloc_cache {
        ALLOC.set_max_cached(0);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("rayon pool")?;
    let device = citrus_model::device::device(Some(&args.backend))?;
    let setup = rows::Setup {
        device: device.clone(),
        configs: args.configs.clone(),
        imgsz: args.imgsz,
        train_imgsz: args.train_imgsz,
        train_batch: args.train_batch,
        full_width_batch: args.full_width_batch,
        gemm_size: args.gemm,
    };
    let mut p = rows::prepare(row, &setup)?;
    if citrus_model::device::is_gpu(&device) {
        // A GPU backend returns once the work is queued: a run ends when the device is done.
        let (mut inner, dev) = (p.run, device.clone());
        p.run = Box::new(move || {
            inner();
            if let Err(e) = dev.sync() {
                // The timing closure returns nothing; a failed kernel ends the row's process.
                eprintln!("device sync failed: {e:?}");
                std::process::exit(1);
            }
        });
    }
    let plan = measure::Plan {
        warmup: args.warmup,
        reps: args.reps,
        min_reps: args.min_reps,
        budget_s: args.budget,
    };
    let t = measure::run(plan, &mut p.run);
    let median = t.median();
    let gflops = p.flops.map(|f| f / 1e9);
    Ok(RowResult {
        row: row.to_string(),
        implementation: "citrus".into(),
        backend: args.backend.clone(),
        threads: args.threads,
        shape: p.shape,
        median_ms: median * 1e3,
        min_ms: t.min() * 1e3,
        reps: t.seconds.len(),
        cpu_ms: t.cpu_per_run().map(|c| c * 1e3),
        cpu_runs: t.cpu_runs,
        peak_rss_mib: measure::peak_rss_mib(),
        device_reserved_mib: device
            .memory_pool_usage()
            .map(|u| u.bytes_reserved as f64 / (1 << 20) as f64),
        params: p.params,
        gflops,
        gflops_per_s: gflops.filter(|&g| g > 0.0).map(|g| g / median),
    })
}

fn render_table(rows: &[RowResult]) -> String {
    let mut s = Vec::new();
    let opt = |v: Option<f64>, prec: usize| v.map_or("-".into(), |v| format!("{v:.prec$}"));
    writeln!(
        s,
        "| row | shape | median ms | min ms | CPU ms | reps | peak MiB | device MiB | params | GFLOPs | GFLOP/s |"
    )
    .unwrap();
    writeln!(s, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|").unwrap();
    for r in rows {
        writeln!(
            s,
            "| {} | {} | {:.2} | {:.2} | {} | {} | {} | {} | {} | {} | {} |",
            r.row,
            r.shape,
            r.median_ms,
            r.min_ms,
            opt(r.cpu_ms, 2),
            r.reps,
            opt(r.peak_rss_mib, 0),
            opt(r.device_reserved_mib, 0),
            r.params.map_or("-".into(), |p| p.to_string()),
            opt(r.gflops, 2),
            opt(r.gflops_per_s, 1),
        )
        .unwrap();
    }
    String::from_utf8(s).unwrap()
}
