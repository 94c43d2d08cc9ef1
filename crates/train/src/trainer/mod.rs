//! The training loop (ultralytics' BaseTrainer): a [`Trainer`] is set up once (data, model,
//! optimizer, EMA, the run folder), then runs epochs, each trained, validated and saved,
//! with resume, early stopping and a final report on the best weights.
//!
//! A run directory `runs/<name>/` ([`RunDir`]) holds:
//! - `config.toml`: the config the run started with (resume reads it back);
//! - `state.json`: the last finished epoch, the path of its checkpoint and the hash of
//!   `config.toml` (written when the run starts, then last in each save, by rename, so an
//!   interruption at any point leaves the previous epoch, or the start, resumable);
//! - `ckpt/epoch-N/`: training weights (burnpack, keeps parameter ids for the optimizer state),
//!   optimizer state, EMA weights;
//! - `weights/last.safetensors`, `weights/best.safetensors`: EMA weights for eval/predict;
//! - `results.csv`, `results.png`, and the final `val/` (and `test/`) report.
//!
//! A start that fails (bad data, a class count that disagrees with the dataset, a first
//! epoch that cannot finish) leaves no run folder behind; a start interrupted by a signal
//! ([`interrupt`]) leaves one that `--resume` continues.

mod data;
mod epoch;
pub mod freeze;
pub mod interrupt;
mod memory;
mod multi_scale;
mod run_dir;

use std::path::{Path, PathBuf};

use burn::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use citrus_core::bounds;
use citrus_data::Loader;
use citrus_infer::PredictConfig;
use citrus_metrics::Summary;
use citrus_model::{Detector, checkpoint};

use crate::config::{RunConfig, RunConfigError};
use crate::error::Error;
use crate::loss::YoloLoss;
use crate::optim::{Ema, build_optimizer, build_scheduler};

pub use citrus_core::fs::write_atomic;
pub use data::resolve_data;
pub use interrupt::Interrupted;
pub use memory::{ACTIVATION_FACTOR, check_memory};
pub use run_dir::{CSV_HEADER, EpochRow, ResumeError, RunDir, TrainState, content_hash};

/// Batches in a row with a non-finite loss after which training stops with an error: a few
/// are an unlucky batch, more mean the run diverged or its settings are wrong.
pub const MAX_SKIPPED_IN_A_ROW: usize = 5;

/// Where a finished run left its results.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The run folder.
    pub run_dir: PathBuf,
    /// EMA weights of the best epoch.
    pub best: PathBuf,
    /// EMA weights of the last epoch.
    pub last: PathBuf,
    /// Val metrics of the best weights.
    pub final_metrics: Summary,
    /// Epochs finished in total (earlier sessions included).
    pub epochs_run: usize,
    /// Seconds of this session's training (validation included, final report excluded).
    pub train_seconds: f64,
    /// Training images per second in this session.
    pub train_images_per_s: f64,
}

/// Options of a training session that are not part of the run's config.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Parent of run folders (`runs`).
    pub runs_root: PathBuf,
    /// Stop (resumably) after this many epochs of this session, e.g. to fit a time box;
    /// at least 1.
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

/// Trains per `cfg`, or resumes the run in `resume` (whose own `config.toml` then rules and
/// `cfg` is ignored).
pub fn train(
    cfg: RunConfig,
    resume: Option<&Path>,
    opts: &TrainOptions,
) -> Result<TrainOutcome, Error> {
    let (trainer, model) = Trainer::setup(cfg, resume, opts)?;
    trainer.fit(model)
}

/// Losses and timing of one training epoch.
#[derive(Debug, Clone, Copy, Default)]
pub struct EpochStats {
    /// Sums of the box, objectness and class losses over the batches trained.
    pub loss_sums: [f64; 3],
    /// Batches trained (non-finite ones skipped).
    pub batches: usize,
    /// Learning rate of the last optimizer step.
    pub lr: f64,
    /// Seconds the epoch took.
    pub seconds: f64,
}

impl EpochStats {
    /// Mean losses over the batches trained.
    pub fn mean_losses(&self) -> [f64; 3] {
        let k = self.batches.max(1) as f64;
        self.loss_sums.map(|s| s / k)
    }
}

/// What [`Trainer::open_run`] gives back: the run folder, its state, whether this session
/// created the folder, and the model and optimizer (restored on resume).
struct OpenedRun {
    run: RunDir,
    state: TrainState,
    created: bool,
    model: Detector,
    optim: ModuleOptimizer,
}

/// A training session: everything but the model being trained, which [`Trainer::fit`] and
/// [`Trainer::train_epoch`] take and give back by value (burn's optimizer step consumes it,
/// and a clone would keep burn from updating its tensors in place).
pub struct Trainer {
    cfg: RunConfig,
    run: RunDir,
    /// This session created the run folder (and removes it if the start fails).
    created: bool,
    state: TrainState,
    first_epoch: usize,
    stop_after: Option<usize>,
    yaml: PathBuf,
    device: Device,
    ad: Device,
    loader: Loader,
    val_loader: Loader,
    optim: ModuleOptimizer,
    sched: ModuleLrScheduler,
    ema: Ema,
    loss_fn: YoloLoss,
    val: PredictConfig,
    images_seen: usize,
    skipped_in_a_row: usize,
}

impl Trainer {
    /// Sets a run up: validates the config, loads the data (checking its class count
    /// against the config's), fits the anchors, builds the model, optimizer and EMA (or
    /// restores them from `resume`), and creates the run folder last, so a start that fails
    /// leaves none behind. Returns the trainer and the model to pass to [`Trainer::fit`].
    pub fn setup(
        cfg: RunConfig,
        resume: Option<&Path>,
        opts: &TrainOptions,
    ) -> Result<(Self, Detector), Error> {
        if let Some(n) = opts.stop_after {
            bounds::rule("stop_after", n >= 1, "0 would stop before the first epoch")
                .map_err(RunConfigError::from)?;
        }
        // Everything that can be checked without data is checked before any data is
        // generated or loaded: the run folder's agreement on resume, the memory a step needs.
        let (mut cfg, resumed) = match resume {
            Some(dir) => {
                let (run, state, cfg) = RunDir::open_with_config(dir)?;
                (cfg, Some((run, state)))
            }
            None => {
                cfg.validate()?;
                (cfg, None)
            }
        };
        check_memory(&cfg)?;
        let as_given = cfg.clone();
        let (yaml, loader, val_loader) = Self::load_data(&mut cfg, resumed.as_ref().map(|r| &r.1))?;
        let t = cfg.train.clone();
        let imgsz = t.imgsz as u32;
        let nb = loader.len();

        let device = citrus_model::device::device(opts.device.as_deref())?;
        citrus_model::precision::set_for(t.precision, &device).map_err(Error::Precision)?;
        device.seed(t.seed);
        let ad = device.clone().autodiff();
        let mut model = Detector::new(&cfg.model, &ad);
        // A run resumed before its first save starts from the same weights as a fresh one.
        let from_checkpoint = resumed
            .as_ref()
            .is_some_and(|(_, s)| !s.checkpoint.is_empty());
        if let (false, Some(p)) = (from_checkpoint, &t.pretrained) {
            let report =
                citrus_model::weights::load_pretrained(&mut model, p).map_err(|source| {
                    Error::Pretrained {
                        path: p.clone(),
                        source,
                    }
                })?;
            eprintln!("pretrained weights {}:", p.display());
            for line in report.lines() {
                eprintln!("  {line}");
            }
        }
        let optim = build_optimizer(&cfg)?;
        let OpenedRun {
            run,
            mut state,
            created,
            model,
            optim,
        } = Self::open_run(&cfg, resumed, model, optim, &opts.runs_root)?;
        let rest = Self::finish_setup(
            &cfg, &as_given, &run, created, &mut state, &model, &device, nb,
        );
        let (ema, sched) = match rest {
            Ok(v) => v,
            Err(e) => {
                if created {
                    run.discard();
                }
                return Err(e);
            }
        };
        let loss_fn = YoloLoss::for_family(model.spec(), &cfg.loss, cfg.model.family, t.imgsz);
        let val = PredictConfig {
            imgsz,
            conf: t.val_conf,
            iou: t.val_iou,
            max_det: t.max_det,
            augment: false,
        };
        if t.multi_scale > 0.0 {
            let (lo, hi) = multi_scale::range(t.imgsz, t.multi_scale, cfg.model.max_stride());
            eprintln!("multi-scale: each batch resized to a side in {lo}..={hi}");
        }
        eprintln!(
            "{}: {} params, {} train / {} val images at {}, batch {} x accumulate {}, {} epochs on {:?}",
            cfg.model.name,
            model.num_params(),
            loader.dataset().len(),
            val_loader.dataset().len(),
            t.imgsz,
            t.batch,
            cfg.accumulate(),
            t.epochs,
            device
        );
        let trainer = Self {
            first_epoch: state.epochs_done,
            cfg,
            run,
            created,
            state,
            stop_after: opts.stop_after,
            yaml,
            device,
            ad,
            loader,
            val_loader,
            optim,
            sched,
            ema,
            loss_fn,
            val,
            images_seen: 0,
            skipped_in_a_row: 0,
        };
        Ok((trainer, model))
    }

    /// The run's data: its dataset resolved (the synthetic orchard generated on first use),
    /// the train split capped at `train.max_train_images`, and, for a new run, the class
    /// count checked against the config's and the anchors fitted (a resumed run keeps its
    /// state's). Returns the data.yaml and the train and val loaders.
    fn load_data(
        cfg: &mut RunConfig,
        resumed: Option<&TrainState>,
    ) -> Result<(PathBuf, Loader, Loader), Error> {
        let yaml = data::resolve_data(cfg)?;
        let mut train_ds = data::load_split(&yaml, "train")?;
        let val_ds = data::load_split(&yaml, "val")?;
        if cfg.train.max_train_images > 0 && train_ds.len() > cfg.train.max_train_images {
            let idx: Vec<usize> = (0..cfg.train.max_train_images).collect();
            train_ds = train_ds.subset(&idx);
        }
        match resumed {
            Some(s) => {
                cfg.model.anchors = s.anchors.clone();
                cfg.model.num_classes = s.num_classes;
            }
            None => {
                if cfg.model.num_classes != train_ds.num_classes() {
                    return Err(RunConfigError::ClassCount {
                        config: cfg.model.num_classes,
                        data: train_ds.num_classes(),
                        yaml,
                    }
                    .into());
                }
                data::autoanchor(cfg, &train_ds);
            }
        }
        let t = &cfg.train;
        let imgsz = t.imgsz as u32;
        let loader = Loader::new(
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
        Ok((yaml, loader, val_loader))
    }

    /// The run folder and its state: a resumed run's, with the model and optimizer restored
    /// from its checkpoint (none yet when it stopped before its first save), or a new folder
    /// under `runs_root` with a fresh state.
    fn open_run(
        cfg: &RunConfig,
        resumed: Option<(RunDir, TrainState)>,
        mut model: Detector,
        mut optim: ModuleOptimizer,
        runs_root: &Path,
    ) -> Result<OpenedRun, Error> {
        let opened = |run, state, created, model, optim| OpenedRun {
            run,
            state,
            created,
            model,
            optim,
        };
        match resumed {
            Some((run, s)) if s.checkpoint.is_empty() => {
                eprintln!("Resuming {} before its first epoch", run.path().display());
                Ok(opened(run, s, false, model, optim))
            }
            Some((run, s)) => {
                let ck = run.path().join(&s.checkpoint);
                let bpk = ck.join("model.bpk");
                model
                    .load_from(&mut BurnpackStore::from_file(&bpk))
                    .map_err(|e| Error::Load {
                        path: bpk.clone(),
                        msg: e.to_string(),
                    })?;
                if let Some(tensor) = checkpoint::first_non_finite(&model) {
                    return Err(Error::NonFiniteCheckpoint { path: bpk, tensor });
                }
                let opt = ck.join("optim.bpk");
                optim = optim.load(&opt).map_err(|e| Error::Load {
                    path: opt.clone(),
                    msg: e.to_string(),
                })?;
                eprintln!(
                    "Resuming {} after epoch {}",
                    run.path().display(),
                    s.epochs_done
                );
                Ok(opened(run, s, false, model, optim))
            }
            None => {
                let state = TrainState {
                    epochs_done: 0,
                    steps: 0,
                    ema_updates: 0,
                    best_fitness: f64::NEG_INFINITY,
                    best_epoch: 0,
                    checkpoint: String::new(),
                    anchors: cfg.model.anchors.clone(),
                    num_classes: cfg.model.num_classes,
                    config_hash: None,
                };
                let run = RunDir::create(runs_root, &cfg.train.name)?;
                Ok(opened(run, state, true, model, optim))
            }
        }
    }

    /// The parts of setup that touch the run folder: the config copy and the start's
    /// state (for a new run), the weights folder,
    /// the EMA (restored from the checkpoint on resume) and the schedule.
    #[allow(clippy::too_many_arguments)]
    fn finish_setup(
        cfg: &RunConfig,
        as_given: &RunConfig,
        run: &RunDir,
        created: bool,
        state: &mut TrainState,
        model: &Detector,
        device: &Device,
        batches_per_epoch: usize,
    ) -> Result<(Ema, ModuleLrScheduler), Error> {
        if created {
            // The start's state: a run interrupted before its first save resumes from it.
            state.config_hash = Some(run.write_config(as_given)?);
            run.write_state(state)?;
        }
        let t = &cfg.train;
        let mut ema = Ema::new(model, t.ema_decay, t.ema_tau, state.ema_updates);
        if !state.checkpoint.is_empty() {
            ema.model = checkpoint::load(
                &run.path().join(&state.checkpoint).join("ema.safetensors"),
                device,
            )?;
        }
        let sched = build_scheduler(cfg, batches_per_epoch, state.steps)?;
        let weights = run.path().join("weights");
        std::fs::create_dir_all(&weights).map_err(|source| Error::CreateDir {
            path: weights,
            source,
        })?;
        Ok((ema, sched))
    }
}
