//! `eval`: evaluate detections.
//!
//! Weights mode runs trained weights over a dataset split and writes a report (P, R, F1 at
//! the best-F1 confidence, AP50, AP75, mAP50-95, APs/m/l, ARs/m/l, per-class AP, PR and F1
//! curves, confusion matrix, time per image, model size) to `runs/eval/<name>/`:
//!
//!     eval --weights runs/x/weights/best.safetensors --data data.yaml --split test
//!
//! With `--tile 640 --overlap 0.2` each image is detected in tiles that are merged back
//! (the deploy crate's panorama mode), so the mAP is that of the merged whole images.
//!
//! COCO mode compares a COCO results file with COCO ground truth exactly as
//! pycocotools' `COCOeval` (bbox) does, prints its summary table and writes the
//! 12 numbers as JSON; it is citrus-metrics' `coco_eval` (the same library function),
//! which builds without Burn:
//!
//!     eval --coco-gt instances_val.json --coco-dt results.json --json metrics.json
//!
//! MOT mode scores tracks against ground truth, both MOT Challenge text files
//! (`frame,id,x,y,w,h,...`): CLEAR MOT and IDF1 as motmetrics computes them (IoU 0.5), HOTA as
//! TrackEval (citrus-metrics' `mot`, checked against both to 1e-9):
//!
//!     eval --mot-gt seq/gt/gt.txt --mot-dt tracks.txt --json mot.json

// The flags' doc comments are clap's help text, where JSON shapes such as `[x,y,w,h]` read
// as written; rustdoc would take them for links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use clap::Parser;
use serde_json::json;

use citrus_core::cli;
use citrus_data::{DataConfig, Loader};
use citrus_infer::cli::TileArgs;
use citrus_infer::{PredictConfig, Predictor};
use citrus_metrics::report::format_table;
use citrus_metrics::{EvalConfig, Evaluator, Summary, evaluate_coco_files, write_report};
use citrus_model::checkpoint;
use citrus_train::validator::{validate_tiled, validate_with, write_contact_sheet};

// Large freed blocks reused between forward passes (see `CachingAlloc::for_inference`).
#[global_allocator]
static ALLOC: citrus_model::alloc::CachingAlloc =
    citrus_model::alloc::CachingAlloc::for_inference();

#[derive(Parser, Debug)]
#[command(
    name = "eval",
    about = "Evaluate trained weights on a dataset split, or COCO results files (pycocotools-compatible bbox mAP)"
)]
struct Args {
    /// COCO ground truth (images, annotations, categories).
    #[arg(
        long,
        value_name = "GT.json",
        requires = "coco_dt",
        conflicts_with = "weights"
    )]
    coco_gt: Option<PathBuf>,
    /// COCO results: a list of {image_id, category_id, bbox [x,y,w,h], score}.
    #[arg(long, value_name = "DT.json", requires = "coco_gt")]
    coco_dt: Option<PathBuf>,
    /// Write the 12 summary numbers (AP AP50 AP75 APs APm APl AR1 AR10 AR100 ARs ARm ARl) here;
    /// with `--mot-gt`, the tracking metrics.
    #[arg(long, value_name = "OUT.json")]
    json: Option<PathBuf>,
    /// MOT Challenge ground truth (`frame,id,x,y,w,h,conf,class,visibility`; conf 0 rows
    /// ignored).
    #[arg(
        long,
        value_name = "GT.txt",
        requires = "mot_dt",
        conflicts_with_all = ["weights", "coco_gt"]
    )]
    mot_gt: Option<PathBuf>,
    /// MOT Challenge tracks (`frame,id,x,y,w,h,score,...`), e.g. `predict --track`'s tracks.txt.
    #[arg(long, value_name = "TRACKS.txt", requires = "mot_gt")]
    mot_dt: Option<PathBuf>,

    /// Weights to evaluate (SafeTensors written by `train`).
    #[arg(long, requires = "data")]
    weights: Option<PathBuf>,
    /// The dataset's data.yaml (or a folder with one, or a folder of images/ and labels/).
    #[arg(long, value_name = "DATA_YAML", requires = "weights")]
    data: Option<PathBuf>,
    /// Split of the data.yaml to evaluate.
    #[arg(long, default_value = "test")]
    split: String,
    /// Model input side, a multiple of the model's stride (default: the size the weights were
    /// trained at, else 640).
    #[arg(long)]
    imgsz: Option<u32>,
    /// Minimum score kept (low, so the PR curve is complete).
    #[arg(long, default_value_t = 0.001)]
    conf: f32,
    /// NMS IoU threshold.
    #[arg(long, default_value_t = 0.6)]
    iou: f32,
    /// Boxes per image after NMS (and after merging, with --tile).
    #[arg(long, default_value_t = 300)]
    max_det: usize,
    /// Test-time augmentation: also detect each image (each tile) mirrored left-right.
    #[arg(long)]
    augment: bool,
    /// Images per forward pass (whole-image mode).
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Report folder name under --project (default: model-split, numbered if taken).
    #[arg(long)]
    name: Option<String>,
    #[arg(long, default_value = "runs/eval")]
    project: PathBuf,
    /// Backend: flex (CPU), or ndarray/wgpu/cuda when compiled in.
    #[arg(long)]
    device: Option<String>,
    /// Arithmetic of the convolutions: fp32, or bf16 (operands rounded to bf16, f32
    /// accumulation; CPU only): bf16's accuracy cost.
    #[arg(long, default_value = "fp32")]
    precision: citrus_model::precision::Precision,
    #[command(flatten)]
    tiles: TileArgs,
}

fn run(args: Args) -> Result<()> {
    if let (Some(w), Some(d)) = (&args.weights, &args.data) {
        return run_weights(&args, w, d);
    }
    if let (Some(gt), Some(dt)) = (&args.mot_gt, &args.mot_dt) {
        return run_mot(gt, dt, args.json.as_deref());
    }
    let (Some(gt), Some(dt)) = (&args.coco_gt, &args.coco_dt) else {
        return Err(cli::usage(
            "nothing to evaluate: give --weights W --data DATA_YAML [--split test], \
             or --coco-gt GT.json --coco-dt DT.json, or --mot-gt GT.txt --mot-dt TRACKS.txt",
        ));
    };
    evaluate_coco_files(
        gt,
        dt,
        args.json.as_deref(),
        &mut std::io::stdout().lock(),
        &mut std::io::stderr().lock(),
    )?;
    Ok(())
}

/// MOT mode: the tracking metrics printed, and written to `json` when given (every field of
/// [`citrus_metrics::mot::MotSummary`]).
fn run_mot(gt: &Path, dt: &Path, json: Option<&Path>) -> Result<()> {
    if let Some(out) = json {
        citrus_core::fs::check_output(out, &[gt, dt]).map_err(cli::usage)?;
    }
    let m = citrus_metrics::mot::evaluate_files(gt, dt)?;
    println!(
        "MOTA {:.4}  MOTP {:.4}  IDF1 {:.4}  HOTA {:.4} (DetA {:.4}, AssA {:.4})",
        m.mota, m.motp, m.idf1, m.hota, m.deta, m.assa
    );
    println!(
        "{} frames, {} ground-truth ids, {} predicted ids, {} id switches, {} false positives, \
         {} misses, {} fragmentations",
        m.num_frames,
        m.num_gt_ids,
        m.num_pred_ids,
        m.id_switches,
        m.num_false_positives,
        m.num_misses,
        m.num_fragmentations
    );
    if let Some(out) = json {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let text = serde_json::to_string_pretty(&m)? + "\n";
        citrus_core::fs::write_atomic(out, text.as_bytes())?;
        eprintln!("written {}", out.display());
    }
    Ok(())
}

/// The report folder: `--name` as given (overwritten), else `model-split`, numbered
/// (`-2`, `-3`, ...) so an earlier report is never overwritten.
fn report_dir(args: &Args, model: &str) -> PathBuf {
    if let Some(n) = &args.name {
        return args.project.join(n);
    }
    let base = format!(
        "{model}-{}{}",
        args.split,
        if args.tiles.tile.is_some() {
            "-tiled"
        } else {
            ""
        }
    );
    let mut dir = args.project.join(&base);
    let mut k = 2;
    while dir.exists() {
        dir = args.project.join(format!("{base}-{k}"));
        k += 1;
    }
    dir
}

/// `--data`: a data.yaml, or a folder holding one, or a folder of YOLO images and labels
/// (`images/` + `labels/`, or the images themselves) taken as every split, with the class
/// names `class0, ...` for the weights' classes.
fn data_config(data: &Path, weights: &Path) -> Result<DataConfig> {
    if !data.is_dir() {
        return Ok(DataConfig::from_yaml(data)?);
    }
    let yaml = data.join("data.yaml");
    if yaml.exists() {
        return Ok(DataConfig::from_yaml(&yaml)?);
    }
    let images = if data.join("images").is_dir() {
        "images"
    } else {
        "."
    };
    let nc = checkpoint::read_config(weights)?.num_classes;
    let names: String = (0..nc).map(|i| format!("  {i}: class{i}\n")).collect();
    let text = format!("path: .\ntrain: {images}\nval: {images}\ntest: {images}\nnames:\n{names}");
    DataConfig::from_yaml_str(&text, &yaml)
        .with_context(|| format!("{} as a folder of images and labels", data.display()))
}

fn run_weights(args: &Args, weights: &Path, yaml: &Path) -> Result<()> {
    let imgsz = args
        .imgsz
        .or_else(|| citrus_model::checkpoint::trained_imgsz(weights))
        .unwrap_or(640);
    let tile = args.tiles.config(weights).map_err(cli::usage)?;
    let device = citrus_model::device::device(args.device.as_deref())?;
    citrus_model::precision::set_for(args.precision, &device).map_err(cli::usage)?;
    let data = data_config(yaml, weights)?;
    let (ds, check) = data.split(&args.split)?;
    eprintln!("{check}");
    if ds.is_empty() {
        bail!(
            "{}: split `{}` has no usable images",
            yaml.display(),
            args.split
        );
    }
    let mut p = eval_predictor(args, weights, imgsz, &device, (yaml, &ds.class_names))?;
    let params = p.model().num_params();
    let file_bytes = std::fs::metadata(weights).map(|m| m.len()).unwrap_or(0);
    let model_name = p.model().config.name.clone();
    let n = ds.len();
    eprintln!(
        "{model_name}: {n} images of `{}`{}",
        args.split,
        tile.map_or(String::new(), |t| format!(
            ", tiles of {} px with overlap {}{}",
            t.sides()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(" and "),
            t.overlap,
            if t.full_pass { ", full pass" } else { "" }
        ))
    );
    let t_run = Instant::now();
    let (ev, order, timings, extra_tiling) = match &tile {
        None => {
            let settings = *p.config();
            let loader = Loader::validation(ds.clone(), imgsz, args.batch)?;
            let (ev, order, t) = validate_with(p.model(), &loader, settings, &device);
            let timings = json!({
                "preprocess_ms": t.preprocess_ms,
                "inference_ms": t.inference_ms,
                "nms_ms": t.nms_ms,
                "total_ms": t.preprocess_ms + t.inference_ms + t.nms_ms,
            });
            (ev, order, timings, serde_json::Value::Null)
        }
        Some(t) => {
            let mut ev = Evaluator::with_config(ds.class_names.clone(), EvalConfig::default());
            let all: Vec<usize> = (0..ds.len()).collect();
            let r = validate_tiled(&mut p, &ds, &all, t, args.max_det, &mut [&mut ev])?;
            (ev, r.evaluated, r.timings, r.tiling)
        }
    };
    let summary = ev.summary();
    let wall_s = t_run.elapsed().as_secs_f64();
    let dir = report_dir(args, &model_name);
    let extra = json!({
        "weights": weights.display().to_string(),
        "data": yaml.display().to_string(),
        "split": args.split,
        "settings": {
            "imgsz": imgsz, "conf": args.conf, "iou": args.iou, "max_det": args.max_det,
            "augment": args.augment,
        },
        "model": {
            "name": model_name,
            "params": params,
            "weights_mb": params as f64 * 4.0 / 1e6,
            "file_mb": file_bytes as f64 / 1e6,
        },
        "timings_per_image": timings,
        "tiling": extra_tiling,
        "wall_s": wall_s,
    });
    write_report(&dir, &summary, &extra)?;
    write_contact_sheet(&dir, &ev, &order, &ds)?;
    print_results(
        &summary,
        (&model_name, params, file_bytes),
        &timings,
        tile.is_some(),
        wall_s,
    );
    println!("report written to {}", dir.display());
    Ok(())
}

/// The predictor of `weights` at the flags' settings, checked against the data's classes
/// (`names`: the data.yaml and its class names).
fn eval_predictor(
    args: &Args,
    weights: &Path,
    imgsz: u32,
    device: &Device,
    (yaml, names): (&Path, &[String]),
) -> Result<Predictor> {
    let cfg = PredictConfig {
        imgsz,
        conf: args.conf,
        iou: args.iou,
        max_det: args.max_det,
        augment: args.augment,
    };
    let stride = checkpoint::read_config(weights)?.max_stride() as u32;
    cfg.validate(stride).map_err(cli::usage)?;
    let p = Predictor::load(weights, cfg, device.clone())?;
    if p.model().config.num_classes != names.len() {
        bail!(
            "{} has {} classes but {} names {} ({})",
            weights.display(),
            p.model().config.num_classes,
            yaml.display(),
            names.len(),
            names.join(", ")
        );
    }
    Ok(p)
}

/// The metrics table, the model's size and the time per image, on stdout.
fn print_results(
    summary: &Summary,
    (model_name, params, file_bytes): (&str, usize, u64),
    timings: &serde_json::Value,
    tiled: bool,
    wall_s: f64,
) {
    print!("{}", format_table(summary));
    println!(
        "\n{model_name}: {params} parameters ({:.2} MB f32, file {:.2} MB)",
        params as f64 * 4.0 / 1e6,
        file_bytes as f64 / 1e6
    );
    let tm = |k: &str| timings[k].as_f64().unwrap_or(0.0);
    println!(
        "per image: {:.1} ms preprocess, {:.1} ms inference, {:.1} ms NMS{}; {:.1} s in all",
        tm("preprocess_ms"),
        tm("inference_ms"),
        tm("nms_ms"),
        if tiled {
            format!(
                ", {:.1} ms merge, {:.1} ms whole image",
                tm("merge_ms"),
                tm("total_ms")
            )
        } else {
            String::new()
        },
        wall_s
    );
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
