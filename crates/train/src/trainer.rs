//! The training loop (ultralytics' trainer): data, model, optimizer, EMA, per-epoch
//! validation, `results.csv` + plots, atomic checkpoints, resume and early stopping.
//!
//! A run directory `runs/<name>/` holds:
//! - `config.toml`: the config the run started with (resume reads it back);
//! - `state.json`: the last finished epoch and the path of its checkpoint (written last, by
//!   rename, so an interruption at any point leaves the previous epoch resumable);
//! - `ckpt/epoch-N/`: training weights (burnpack, keeps parameter ids for the optimizer state),
//!   optimizer state, EMA weights;
//! - `weights/last.safetensors`, `weights/best.safetensors`: EMA weights for eval/predict;
//! - `results.csv`, `results.png`, and the final `val/` report.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use citrus_data::{DataConfig, Dataset, Loader};
use citrus_model::{Detector, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::loss::YoloLoss;
use crate::metrics::{self, Summary};
use crate::optim::{Ema, build_optimizer, build_scheduler};
use crate::validator::{ValSettings, validate};

/// What `state.json` records after each epoch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Epochs finished (the next epoch to run).
    pub epochs_done: usize,
    /// Optimizer steps taken.
    pub steps: usize,
    pub ema_updates: usize,
    pub best_fitness: f64,
    pub best_epoch: usize,
    /// Checkpoint folder of the last finished epoch, relative to the run dir.
    pub checkpoint: String,
    /// Anchors in use (autoanchor may have replaced the config's).
    pub anchors: Vec<[[f32; 2]; 3]>,
    pub num_classes: usize,
}

/// Where a finished run left its results.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    pub run_dir: PathBuf,
    pub best: PathBuf,
    pub last: PathBuf,
    pub final_metrics: Summary,
    pub epochs_run: usize,
    pub train_seconds: f64,
    pub train_images_per_s: f64,
}

fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} into place", path.display()))
}

/// The dataset of a run: the built-in synthetic orchard (generated on first use) or a yaml.
pub fn resolve_data(cfg: &RunConfig) -> anyhow::Result<PathBuf> {
    let t = &cfg.train;
    if t.data != "synthetic" {
        return Ok(PathBuf::from(&t.data));
    }
    let s = &t.synth;
    let yaml = s.dir.join("data.yaml");
    let stamp = s.dir.join("synth.json");
    let want = serde_json::to_string(s)?;
    if yaml.exists() && std::fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) {
        return Ok(yaml);
    }
    eprintln!(
        "Generating the synthetic orchard: {} images (seed {}) in {}",
        s.images,
        s.seed,
        s.dir.display()
    );
    if s.dir.exists() {
        std::fs::remove_dir_all(&s.dir)
            .with_context(|| format!("cannot clear {}", s.dir.display()))?;
    }
    let summary = citrus_data::synth::write_dataset(
        &s.dir,
        &citrus_data::synth::SynthOptions {
            images: s.images,
            seed: s.seed,
            val_fraction: s.val_fraction,
            test_fraction: s.test_fraction,
            ..Default::default()
        },
    )?;
    eprintln!(
        "  {} train / {} val / {} test images, {} labelled fruit",
        summary.train, summary.val, summary.test, summary.labelled
    );
    write_atomic(&stamp, want.as_bytes())?;
    Ok(yaml)
}

fn load_split(yaml: &Path, split: &str) -> anyhow::Result<Dataset> {
    let dc = DataConfig::from_yaml(yaml)?;
    let (ds, report) = dc.split(split)?;
    eprintln!("{split}: {}", report.summary());
    if ds.is_empty() {
        bail!(
            "split `{split}` of {} has no usable samples",
            yaml.display()
        );
    }
    Ok(ds)
}

/// Replaces the anchors with k-means++ ones when the config's cannot reach the training boxes
/// (best possible recall under 0.98, YOLOv5's check_anchors).
fn autoanchor(cfg: &mut RunConfig, train: &Dataset) {
    let current: Vec<[f32; 2]> = cfg.model.anchors.iter().flatten().copied().collect();
    let opts = citrus_data::anchors::KMeansOptions {
        seed: cfg.train.seed,
        ..Default::default()
    };
    let (now, new) =
        citrus_data::anchors::auto_anchors(train, cfg.train.imgsz as u32, &current, &opts);
    match new {
        None => eprintln!(
            "autoanchor: anchors fit (BPR {:.3}, avg IoU {:.3})",
            now.bpr, now.avg_iou
        ),
        Some(new) => {
            eprintln!(
                "autoanchor: BPR {:.3} -> {:.3}, avg IoU {:.3} -> {:.3} with k-means++ anchors {:?}",
                now.bpr, new.bpr, now.avg_iou, new.avg_iou, new.anchors
            );
            cfg.model.anchors = new.anchors.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        }
    }
}

const CSV_HEADER: &str = "epoch,train/box_loss,train/obj_loss,train/cls_loss,metrics/precision,metrics/recall,metrics/mAP50,metrics/mAP50-95,lr,epoch_s,images_per_s";

/// Options of a training session that are not part of the run's config.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Parent of run folders (`runs`).
    pub runs_root: PathBuf,
    /// Stop (resumably) after this many epochs of this session, e.g. to fit a time box.
    pub stop_after: Option<usize>,
    /// Backend (`flex` by default; `wgpu` or `ndarray` when compiled in).
    pub device: Option<String>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            runs_root: PathBuf::from("runs"),
            stop_after: None,
            device: None,
        }
    }
}

/// Trains per `cfg`, or resumes the run in `resume`.
pub fn train(
    cfg: RunConfig,
    resume: Option<&Path>,
    opts: &TrainOptions,
) -> anyhow::Result<TrainOutcome> {
    let (mut cfg, run_dir, state) = match resume {
        Some(dir) => {
            let cfg = RunConfig::from_file(dir.join("config.toml"))?;
            let state: TrainState = serde_json::from_str(
                &std::fs::read_to_string(dir.join("state.json")).with_context(|| {
                    format!("{} has no state.json to resume from", dir.display())
                })?,
            )
            .with_context(|| format!("bad {}/state.json", dir.display()))?;
            (cfg, dir.to_path_buf(), Some(state))
        }
        None => {
            let dir = new_run_dir(&opts.runs_root, &cfg.train.name)?;
            write_atomic(&dir.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
            (cfg, dir, None)
        }
    };
    let yaml = resolve_data(&cfg)?;
    let mut train_ds = load_split(&yaml, "train")?;
    let val_ds = load_split(&yaml, "val")?;
    if cfg.train.max_train_images > 0 && train_ds.len() > cfg.train.max_train_images {
        let idx: Vec<usize> = (0..cfg.train.max_train_images).collect();
        train_ds = train_ds.subset(&idx);
    }
    match &state {
        Some(s) => {
            cfg.model.anchors = s.anchors.clone();
            cfg.model.num_classes = s.num_classes;
        }
        None => {
            cfg.model.num_classes = train_ds.num_classes().max(1);
            autoanchor(&mut cfg, &train_ds);
        }
    }
    let t = cfg.train.clone();
    let imgsz = t.imgsz as u32;
    let mut loader = Loader::new(
        train_ds.clone(),
        cfg.augment.clone(),
        imgsz,
        t.batch,
        t.seed,
        true,
    )?
    .with_ram_cache(t.cache_images);
    let val_loader =
        Loader::validation(val_ds, imgsz, t.batch.max(8))?.with_ram_cache(t.cache_images);
    let nb = loader.len();
    let accumulate = cfg.accumulate();

    let device = citrus_model::device::device(opts.device.as_deref())?;
    device.seed(t.seed);
    let ad = device.clone().autodiff();
    let mut model = Detector::new(&cfg.model, &ad);
    let mut optim = build_optimizer(&cfg)?;
    let mut state = match state {
        Some(s) => {
            let ck = run_dir.join(&s.checkpoint);
            model
                .load_from(&mut BurnpackStore::from_file(ck.join("model.bpk")))
                .map_err(|e| anyhow::anyhow!("cannot load {}/model.bpk: {e:?}", ck.display()))?;
            optim = optim
                .load(ck.join("optim.bpk"))
                .map_err(|e| anyhow::anyhow!("cannot load {}/optim.bpk: {e:?}", ck.display()))?;
            eprintln!(
                "Resuming {} after epoch {}",
                run_dir.display(),
                s.epochs_done
            );
            s
        }
        None => TrainState {
            epochs_done: 0,
            steps: 0,
            ema_updates: 0,
            best_fitness: f64::NEG_INFINITY,
            best_epoch: 0,
            checkpoint: String::new(),
            anchors: cfg.model.anchors.clone(),
            num_classes: cfg.model.num_classes,
        },
    };
    let mut ema = Ema::new(&model, t.ema_decay, t.ema_tau, state.ema_updates);
    if !state.checkpoint.is_empty() {
        ema.model = checkpoint::load(
            &run_dir.join(&state.checkpoint).join("ema.safetensors"),
            &device,
        )?;
    }
    let mut sched = build_scheduler(&cfg, nb, state.steps)?;
    let loss_fn = YoloLoss::new(model.spec(), cfg.loss.clone(), t.imgsz);
    let csv_path = run_dir.join("results.csv");
    truncate_csv(&csv_path, state.epochs_done)?;
    let weights = run_dir.join("weights");
    std::fs::create_dir_all(&weights)?;
    let (best, last) = (
        weights.join("best.safetensors"),
        weights.join("last.safetensors"),
    );
    let val = ValSettings {
        conf: t.val_conf,
        iou: t.val_iou,
        max_det: t.max_det,
    };

    eprintln!(
        "{}: {} params, {} train / {} val images at {}, batch {} x accumulate {}, {} epochs on {:?}",
        cfg.model.name,
        model.num_params(),
        loader.dataset().len(),
        val_loader.dataset().len(),
        t.imgsz,
        t.batch,
        accumulate,
        t.epochs,
        device
    );
    let started = Instant::now();
    let mut images_seen = 0usize;
    let first_epoch = state.epochs_done;
    for epoch in first_epoch..t.epochs {
        if t.close_mosaic > 0 && epoch + t.close_mosaic >= t.epochs && cfg.augment.mosaic > 0.0 {
            let mut a = cfg.augment.clone();
            a.mosaic = 0.0;
            a.mixup = 0.0;
            loader.set_augment(a)?;
        }
        let bar = ProgressBar::new(nb as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>9} [{bar:25}] {pos}/{len} {msg} [{elapsed}<{eta}]",
            )
            .unwrap()
            .progress_chars("=> "),
        );
        bar.set_prefix(format!("{}/{}", epoch + 1, t.epochs));
        let t_epoch = Instant::now();
        let mut accum = GradientsAccumulator::<Detector>::new();
        let mut pending = 0usize;
        let (mut sum_box, mut sum_obj, mut sum_cls, mut n_batches) =
            (0.0f64, 0.0f64, 0.0f64, 0usize);
        let mut lr_now = 0.0;
        for (i, batch) in loader.epoch(epoch).enumerate() {
            let x = Tensor::<4>::from_data(
                TensorData::new(
                    batch.images,
                    [batch.batch_size, 3, batch.height, batch.width],
                ),
                &ad,
            );
            let out = loss_fn.forward(model.forward(x), &batch.targets);
            let parts = [out.box_loss, out.obj_loss, out.cls_loss];
            if parts.iter().any(|v| !v.is_finite()) {
                bar.println(format!(
                    "epoch {}: non-finite loss {parts:?} at batch {i}, batch skipped",
                    epoch + 1
                ));
                continue;
            }
            let grads = GradientsParams::from_grads(out.total.backward(), &model);
            accum.accumulate(&model, grads);
            pending += 1;
            images_seen += batch.batch_size;
            sum_box += parts[0] as f64;
            sum_obj += parts[1] as f64;
            sum_cls += parts[2] as f64;
            n_batches += 1;
            if pending == accumulate || i + 1 == nb {
                let lrs = sched.step();
                lr_now = lrs.base();
                model = optim.step(lrs, model, accum.grads());
                ema.update(&model);
                state.steps += 1;
                pending = 0;
            }
            let k = n_batches.max(1) as f64;
            let ips = (i + 1) as f64 * t.batch as f64 / t_epoch.elapsed().as_secs_f64();
            bar.set_message(format!(
                "box {:.4} obj {:.4} cls {:.4} lr {:.5} {:.1} img/s",
                sum_box / k,
                sum_obj / k,
                sum_cls / k,
                lr_now,
                ips
            ));
            bar.inc(1);
        }
        bar.finish();
        let epoch_s = t_epoch.elapsed().as_secs_f64();
        let (summary, _) = validate(&ema.model, &val_loader, val, &device);
        let fitness = summary.fitness();
        let k = n_batches.max(1) as f64;
        eprintln!(
            "{:>9}  P {:.3}  R {:.3}  mAP50 {:.3}  mAP50-95 {:.3}  ({:.0} s)",
            "val", summary.precision, summary.recall, summary.map50, summary.map50_95, epoch_s
        );
        append_csv(
            &csv_path,
            &format!(
                "{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.6},{:.1},{:.2}",
                epoch + 1,
                sum_box / k,
                sum_obj / k,
                sum_cls / k,
                summary.precision,
                summary.recall,
                summary.map50,
                summary.map50_95,
                lr_now,
                epoch_s,
                (n_batches * t.batch) as f64 / epoch_s
            ),
        )?;
        if let Err(e) = metrics::plots::results_grid(&csv_path, run_dir.join("results.png")) {
            eprintln!("warning: cannot plot results: {e:#}");
        }
        // Checkpoint: new epoch folder first, then the state pointing at it, then cleanup.
        let meta = [
            ("epoch", (epoch + 1).to_string()),
            ("fitness", format!("{fitness:.6}")),
            // The training size and class names: predict, eval and simulate default to them.
            (checkpoint::IMGSZ_KEY, t.imgsz.to_string()),
            (
                checkpoint::NAMES_KEY,
                serde_json::to_string(&loader.dataset().class_names)?,
            ),
        ];
        let rel = format!("ckpt/epoch-{}", epoch + 1);
        let ck = run_dir.join(&rel);
        std::fs::create_dir_all(&ck)?;
        model
            .save_into(&mut BurnpackStore::from_file(ck.join("model.bpk")).overwrite(true))
            .map_err(|e| anyhow::anyhow!("cannot save {}/model.bpk: {e:?}", ck.display()))?;
        optim
            .save(ck.join("optim.bpk"))
            .map_err(|e| anyhow::anyhow!("cannot save {}/optim.bpk: {e:?}", ck.display()))?;
        checkpoint::save(&ema.model, &ck.join("ema.safetensors"), &meta)?;
        checkpoint::save(&ema.model, &last, &meta)?;
        let improved = fitness > state.best_fitness;
        if improved {
            state.best_fitness = fitness;
            state.best_epoch = epoch + 1;
            checkpoint::save(&ema.model, &best, &meta)?;
        }
        let previous = std::mem::replace(&mut state.checkpoint, rel);
        state.epochs_done = epoch + 1;
        state.ema_updates = ema.updates;
        write_atomic(
            &run_dir.join("state.json"),
            serde_json::to_string_pretty(&state)?.as_bytes(),
        )?;
        if !previous.is_empty() && previous != state.checkpoint {
            let _ = std::fs::remove_dir_all(run_dir.join(previous));
        }
        if opts
            .stop_after
            .is_some_and(|n| epoch + 1 - first_epoch >= n)
            && epoch + 1 < t.epochs
        {
            eprintln!(
                "Stopping after epoch {} (resume with --resume {})",
                epoch + 1,
                run_dir.display()
            );
            break;
        }
        if t.patience > 0 && epoch + 1 - state.best_epoch >= t.patience {
            eprintln!(
                "Early stop: no improvement for {} epochs (best epoch {})",
                t.patience, state.best_epoch
            );
            break;
        }
    }
    let train_seconds = started.elapsed().as_secs_f64();
    // Final report with the best weights.
    let best_model = checkpoint::load(&best, &device)?;
    let (summary, timings) = validate(&best_model, &val_loader, val, &device);
    let extra = serde_json::json!({
        "weights": best.display().to_string(),
        "split": "val",
        "epochs": state.epochs_done,
        "best_epoch": state.best_epoch,
        "train_seconds": train_seconds,
        "timing_ms_per_image": timings,
        "params": best_model.num_params(),
    });
    metrics::write_report(run_dir.join("val"), &summary, &extra)?;
    // The held-out test split, when the dataset has one: val chose the best epoch.
    let dc = DataConfig::from_yaml(&yaml)?;
    let test_ds = match dc.split_names().contains(&"test") {
        true => Some(dc.split("test")?.0).filter(|ds| !ds.is_empty()),
        false => None,
    };
    if let Some(test_ds) = test_ds {
        let test_loader = Loader::validation(test_ds, imgsz, t.batch.max(8))?.with_ram_cache(false);
        let (test, timings) = validate(&best_model, &test_loader, val, &device);
        let mut extra = extra.clone();
        extra["split"] = "test".into();
        extra["timing_ms_per_image"] = serde_json::to_value(timings)?;
        metrics::write_report(run_dir.join("test"), &test, &extra)?;
        eprintln!(
            "test: P {:.3}  R {:.3}  F1 {:.3}  mAP50 {:.3}  mAP50-95 {:.3}  ({} images; report {})",
            test.precision,
            test.recall,
            test.f1,
            test.map50,
            test.map50_95,
            test_loader.dataset().len(),
            run_dir.join("test").display()
        );
    }
    Ok(TrainOutcome {
        run_dir: run_dir.clone(),
        best,
        last,
        final_metrics: summary,
        epochs_run: state.epochs_done,
        train_seconds,
        train_images_per_s: images_seen as f64 / train_seconds.max(1e-9),
    })
}

fn new_run_dir(root: &Path, name: &str) -> anyhow::Result<PathBuf> {
    for k in 1.. {
        let dir = if k == 1 {
            root.join(name)
        } else {
            root.join(format!("{name}{k}"))
        };
        if !dir.exists() {
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            return Ok(dir);
        }
    }
    unreachable!()
}

fn append_csv(path: &Path, row: &str) -> anyhow::Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    if new {
        writeln!(f, "{CSV_HEADER}")?;
    }
    writeln!(f, "{row}")?;
    Ok(())
}

/// Drops rows of epochs after `epochs_done` (an interrupted epoch may have written one).
fn truncate_csv(path: &Path, epochs_done: usize) -> anyhow::Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        let keep = i == 0
            || line
                .split(',')
                .next()
                .and_then(|e| e.parse::<usize>().ok())
                .is_some_and(|e| e <= epochs_done);
        if keep {
            out.push_str(line);
            out.push('\n');
        }
    }
    write_atomic(path, out.as_bytes())
}
