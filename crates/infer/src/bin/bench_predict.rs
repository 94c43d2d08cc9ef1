//! `bench_predict`: inference speed (on the CPU unless `--device` names another backend).
//! Milliseconds per 640x640 image at batch 1 (median after warm-up, split into preprocess /
//! forward + decode / NMS) for each model config, and seconds per 4032x3024 photo in panorama mode (tiles of 640 with overlap 0.2) for the
//! first config. Random-init weights: speed does not depend on the weights' values, except
//! through the number of boxes reaching NMS, which the YOLO bias prior keeps small.
//! `--weights` times trained checkpoints instead (their own config and weights), `--batch`
//! images per call (the figure stays per image).
//!
//!     bench_predict --configs configs/ac-yolo-n.toml configs/ac-yolo.toml --out runs/bench/predict.json
//!     bench_predict --weights checkpoints/ac-yolo-n-applebbch81.safetensors --imgsz 320 --batch 8 --tile-runs 0

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::prelude::Device;
use clap::Parser;
use image::{Rgb, RgbImage};
use serde::Serialize;

use citrus_core::{cli, memory};
use citrus_data::imageio::open_rgb;
use citrus_infer::{PredictConfig, Predictor, TileConfig, Timings, detect_tiled};
use citrus_model::{Detector, ModelConfig};

// Large freed blocks reused between forward passes (see `CachingAlloc::for_inference`).
#[global_allocator]
static ALLOC: citrus_model::alloc::CachingAlloc =
    citrus_model::alloc::CachingAlloc::for_inference();

#[derive(Parser, Debug)]
#[command(
    name = "bench_predict",
    about = "Inference benchmark (batch 1 and panorama mode), on the CPU unless --device"
)]
struct Args {
    #[arg(long, num_args = 1.., default_values = ["configs/ac-yolo-n.toml", "configs/ac-yolo.toml"])]
    configs: Vec<PathBuf>,
    /// Trained checkpoints to time instead of the configs.
    #[arg(long, num_args = 1..)]
    weights: Vec<PathBuf>,
    #[arg(long, default_value_t = 640)]
    imgsz: u32,
    /// Images per call (`predict_batch`); times are reported per image.
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Timed runs per model (after the warm-up).
    #[arg(long, default_value_t = 10)]
    runs: usize,
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Stop a model's timed runs once they have taken this many seconds (at least 3 runs).
    #[arg(long)]
    budget_s: Option<f64>,
    /// Photo for the panorama timing (default: a synthetic 4032x3024 image).
    #[arg(long)]
    photo: Option<PathBuf>,
    /// Timed panorama runs (0 skips the panorama timing).
    #[arg(long, default_value_t = 2)]
    tile_runs: usize,
    #[arg(long, default_value_t = 640)]
    tile: u32,
    #[arg(long, default_value_t = 0.2)]
    overlap: f32,
    /// Tiles per forward pass in the panorama timing.
    #[arg(long, default_value_t = 1)]
    tile_batch: usize,
    #[arg(long, default_value = "runs/bench/predict.json")]
    out: PathBuf,
    /// Backend: flex (CPU), or ndarray/wgpu/cuda when compiled in.
    #[arg(long)]
    device: Option<String>,
    /// Only write the first config's random-init weights here (a checkpoint to try
    /// `predict` and `eval` with before any training) and exit.
    #[arg(long, value_name = "W.safetensors")]
    save_init: Option<PathBuf>,
}

#[derive(Serialize)]
struct ModelResult {
    config: String,
    name: String,
    params: usize,
    imgsz: u32,
    batch: usize,
    runs: usize,
    /// Median over the runs of the whole call (preprocess + forward/decode + NMS), per image.
    median_ms: f64,
    min_ms: f64,
    max_ms: f64,
    /// Median over the runs of the forward pass + decode alone, per image (what ONNX
    /// Runtime's `session.run` on our exported graph computes).
    median_model_ms: f64,
    /// The fastest run's forward + decode, per image (steadier than the median on a VM whose
    /// neighbours steal time: a run can only be slowed down).
    min_model_ms: f64,
    /// Means over the runs.
    mean_split_ms: Timings,
    /// Resident memory (MiB) before the model is built, and the resident peak after its
    /// runs; `None` where the kernel does not report them.
    rss_before_model_mib: Option<f64>,
    peak_rss_mib: Option<f64>,
}

#[derive(Serialize)]
struct PanoramaResult {
    config: String,
    photo: String,
    width: u32,
    height: u32,
    tile: u32,
    overlap: f32,
    tile_batch: usize,
    tiles: usize,
    runs: usize,
    median_s: f64,
    ms_per_tile: f64,
}

#[derive(Serialize)]
struct Report {
    threads: usize,
    /// `/proc/loadavg` before and after (the CPU may be shared; empty where unavailable).
    loadavg_before: String,
    loadavg_after: String,
    note: &'static str,
    models: Vec<ModelResult>,
    panorama: Option<PanoramaResult>,
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// A 640x640 test pattern: smooth colour fields with round blobs, roughly like foliage and
/// fruit, so the model sees texture rather than a flat image.
fn pattern(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let (fx, fy) = (x as f32 / 37.0, y as f32 / 29.0);
        let blob = ((fx.sin() * fy.cos()) * 0.5 + 0.5) * 255.0;
        Rgb([
            blob as u8,
            (120.0 + 60.0 * (fx * 0.3).cos()) as u8,
            (x ^ y) as u8 / 4,
        ])
    })
}

fn load_model(path: &PathBuf, imgsz: u32, device: &Device) -> Result<Predictor> {
    let cfg = ModelConfig::from_file(path)?;
    let model = Detector::new(&cfg, device);
    Ok(Predictor::new(
        model,
        predict_config(imgsz),
        device.clone(),
    )?)
}

fn predict_config(imgsz: u32) -> PredictConfig {
    PredictConfig {
        imgsz,
        ..PredictConfig::default()
    }
}

fn run(args: Args) -> Result<()> {
    if args.runs == 0 {
        return Err(cli::usage("--runs must be at least 1"));
    }
    if args.batch == 0 {
        return Err(cli::usage("--batch must be at least 1"));
    }
    let device = citrus_model::device::device(args.device.as_deref())?;
    let loadavg_before = loadavg();
    if let Some(w) = &args.save_init {
        let p = load_model(&args.configs[0], args.imgsz, &device)?;
        citrus_model::checkpoint::save(p.model(), w, &[("init", "random".to_string())])?;
        println!(
            "random-init {} written to {}",
            p.model().config.name,
            w.display()
        );
        return Ok(());
    }
    let models = time_models(&args, &device)?;
    let panorama = match args.tile_runs {
        0 => None,
        _ => Some(time_panorama(&args, &device)?),
    };
    let report = Report {
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        loadavg_before,
        loadavg_after: loadavg(),
        note: if args.weights.is_empty() {
            "random-init weights, Flex CPU backend, times per image"
        } else {
            "trained weights, Flex CPU backend, times per image"
        },
        models,
        panorama,
    };
    print_table(&report);
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    citrus_core::fs::write_atomic(
        &args.out,
        (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
    )?;
    println!(
        "load average before: {}, after: {}",
        report.loadavg_before, report.loadavg_after
    );
    println!("written to {}", args.out.display());
    Ok(())
}

/// Each model (`--weights`, else `--config`) on a batch of the synthetic pattern: warm-up
/// runs, then `--runs` timed ones.
fn time_models(args: &Args, device: &Device) -> Result<Vec<ModelResult>> {
    let imgs = vec![pattern(args.imgsz, args.imgsz); args.batch];
    let mut models = Vec::new();
    let timed: Vec<(&PathBuf, bool)> = if args.weights.is_empty() {
        args.configs.iter().map(|c| (c, false)).collect()
    } else {
        args.weights.iter().map(|w| (w, true)).collect()
    };
    for (path, trained) in timed {
        memory::reset_peak_rss();
        let rss_before_model_mib = memory::rss_mib();
        let mut p = if trained {
            Predictor::load(path, predict_config(args.imgsz), device.clone())?
        } else {
            load_model(path, args.imgsz, device)?
        };
        for _ in 0..args.warmup {
            p.predict_batch(&imgs)?;
        }
        p.reset_timings();
        let (mut times, mut model_times) = (Vec::new(), Vec::new());
        let started = Instant::now();
        while times.len() < args.runs
            && (times.len() < 3
                || args
                    .budget_s
                    .is_none_or(|b| started.elapsed().as_secs_f64() < b))
        {
            let (before, t0) = (p.timings(), Instant::now());
            p.predict_batch(&imgs)?;
            times.push(t0.elapsed().as_secs_f64() * 1e3 / args.batch as f64);
            model_times.push(p.timings().since(&before).per_image().inference_ms);
        }
        let (min, max) = times
            .iter()
            .fold((f64::MAX, 0.0f64), |(a, b), &t| (a.min(t), b.max(t)));
        let r = ModelResult {
            config: path.display().to_string(),
            name: p.model().config.name.clone(),
            params: p.model().num_params(),
            imgsz: args.imgsz,
            batch: args.batch,
            runs: times.len(),
            median_ms: median(&mut times),
            min_ms: min,
            max_ms: max,
            min_model_ms: model_times.iter().copied().fold(f64::MAX, f64::min),
            median_model_ms: median(&mut model_times),
            mean_split_ms: p.timings().per_image(),
            rss_before_model_mib,
            peak_rss_mib: memory::peak_rss_mib(),
        };
        eprintln!(
            "{}: median {:.1} ms, model {:.1} ms",
            r.name, r.median_ms, r.median_model_ms
        );
        models.push(r);
    }
    Ok(models)
}

/// The first config's whole-photo tiled detection (`--photo`, else a synthetic 4032x3024),
/// one warm-up then `--tile-runs` timed passes.
fn time_panorama(args: &Args, device: &Device) -> Result<PanoramaResult> {
    let path = &args.configs[0];
    let mut p = load_model(path, args.tile, device)?;
    let (photo, label) = match &args.photo {
        Some(f) => (open_rgb(f)?, f.display().to_string()),
        None => (pattern(4032, 3024), "synthetic 4032x3024".to_string()),
    };
    let cfg = TileConfig {
        batch: args.tile_batch,
        ..TileConfig::new(args.tile, args.overlap)
    };
    detect_tiled(&mut p, &photo, &cfg).context("panorama warm-up")?;
    p.reset_timings();
    let mut times = Vec::new();
    let mut tiles = 0;
    for _ in 0..args.tile_runs {
        let t0 = Instant::now();
        tiles = detect_tiled(&mut p, &photo, &cfg)?.tiles;
        times.push(t0.elapsed().as_secs_f64());
    }
    let r = PanoramaResult {
        config: path.display().to_string(),
        photo: label,
        width: photo.width(),
        height: photo.height(),
        tile: args.tile,
        overlap: args.overlap,
        tile_batch: args.tile_batch,
        tiles,
        runs: args.tile_runs,
        median_s: median(&mut times),
        ms_per_tile: p.timings().total_ms() / p.timings().images.max(1) as f64,
    };
    eprintln!("panorama: median {:.2} s", r.median_s);
    Ok(r)
}

/// The report as the table on stdout.
fn print_table(report: &Report) {
    println!(
        "{:>14} {:>10} {:>8} {:>10} {:>10} {:>10} {:>10}",
        "model", "params", "imgsz", "median ms", "pre ms", "model ms", "nms ms"
    );
    for m in &report.models {
        println!(
            "{:>14} {:>10} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.2}",
            m.name,
            m.params,
            m.imgsz,
            m.median_ms,
            m.mean_split_ms.preprocess_ms,
            m.mean_split_ms.inference_ms,
            m.mean_split_ms.nms_ms
        );
    }
    if let Some(pr) = &report.panorama {
        println!(
            "panorama {} ({}x{}, {}): {} tiles of {} (overlap {}), {:.2} s per photo, {:.1} ms per tile",
            pr.config,
            pr.width,
            pr.height,
            pr.photo,
            pr.tiles,
            pr.tile,
            pr.overlap,
            pr.median_s,
            pr.ms_per_tile
        );
    }
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
