//! Loader throughput: images/s through decode, full training augmentation (mosaic, affine,
//! HSV, ...) and batching into f32 tensors, on this machine's cores.
//!
//! `cargo run --release -p citrus-data --bin bench_loader -- --data DATA_YAML [--imgsz 640]`
//!
//! Exit codes (citrus_core::cli): 0 ok, 1 runtime error, 2 usage error.

use anyhow::Result;
use citrus_core::cli;
use citrus_data::{AugmentConfig, DataConfig, Loader};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Measure loader throughput (images/s) at a training size")]
struct Args {
    /// data.yaml of the dataset to read.
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = "train")]
    split: String,
    #[arg(long, default_value_t = 640)]
    imgsz: u32,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Batches to time (after one warm-up batch).
    #[arg(long, default_value_t = 20)]
    batches: usize,
    /// Also time a second pass with decoded images kept in RAM.
    #[arg(long)]
    ram_cache: bool,
    /// Validation mode (letterbox only) instead of training augmentation.
    #[arg(long)]
    val: bool,
}

/// CPU seconds used by this process so far (all threads), from /proc (Linux); `None` elsewhere.
/// Shown beside wall time because a busy machine slows the wall clock, not the CPU work.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() -> ExitCode {
    cli::run(run)
}

fn run() -> Result<()> {
    let a = Args::parse();
    // The loader checks imgsz and batch; these two are the bench's own.
    citrus_core::bounds::in_range("--batches", a.batches as u64, 1, 100_000).map_err(cli::usage)?;
    citrus_core::bounds::in_range(
        "--imgsz",
        a.imgsz as u64,
        32,
        citrus_core::bounds::MAX_IMGSZ,
    )
    .map_err(cli::usage)?;
    let cfg = DataConfig::from_yaml(&a.data)?;
    let (ds, report) = cfg.split(&a.split)?;
    println!("{}", report.summary());
    let threads = rayon::current_num_threads();
    let make = |ram: bool| -> Result<Loader> {
        let l = if a.val {
            Loader::validation(ds.clone(), a.imgsz, a.batch)?
        } else {
            Loader::new(
                ds.clone(),
                AugmentConfig::default(),
                a.imgsz,
                a.batch,
                0,
                true,
            )?
        };
        Ok(l.with_ram_cache(ram))
    };
    let run = |loader: &Loader, label: &str| {
        let mut it = loader.epoch(0);
        let _ = it.next(); // warm-up: thread start, page cache
        let t = Instant::now();
        let c0 = cpu_seconds();
        let mut images = 0;
        let mut boxes = 0;
        for b in it.take(a.batches) {
            images += b.batch_size;
            boxes += b.targets.len();
        }
        let s = t.elapsed().as_secs_f64();
        println!(
            "{label}: {images} images ({boxes} boxes) in {s:.2} s = {:.1} images/s at {}x{} on {threads} threads",
            images as f64 / s,
            a.imgsz,
            a.imgsz
        );
        if let (Some(c0), Some(c1)) = (c0, cpu_seconds()) {
            let cpu = (c1 - c0).max(1e-9);
            println!(
                "  CPU time {cpu:.2} s = {:.1} images per CPU-second ({:.1} images/s if {threads} cores were free)",
                images as f64 / cpu,
                images as f64 / cpu * threads as f64
            );
        }
    };
    let mode = if a.val {
        "validation (letterbox)"
    } else {
        "train (mosaic + full augmentation)"
    };
    run(&make(false)?, &format!("{mode}, decoding every image"));
    if a.ram_cache {
        let l = make(true)?;
        // Fill the cache with one full epoch, then time the next.
        for _ in l.epoch(0) {}
        let mut it = l.epoch(1);
        let _ = it.next();
        let t = Instant::now();
        let mut images = 0;
        for b in it.take(a.batches) {
            images += b.batch_size;
        }
        let s = t.elapsed().as_secs_f64();
        println!(
            "{mode}, RAM cache warm: {images} images in {s:.2} s = {:.1} images/s",
            images as f64 / s
        );
    }
    Ok(())
}
