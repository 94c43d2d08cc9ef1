//! The epoch loop of a [`Trainer`]: train, validate, save, decide whether to stop; then the
//! final report on the best weights.

use std::time::Instant;

use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::store::{BurnpackStore, ModuleSnapshot};
use citrus_core::fs as cfs;
use citrus_data::Loader;
use citrus_infer::Timings;
use citrus_metrics::{Summary, write_report};
use citrus_model::{Detector, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};

use super::interrupt::{self, Interrupted};
use super::{EpochRow, EpochStats, MAX_SKIPPED_IN_A_ROW, TrainOutcome, Trainer, data, multi_scale};
use crate::error::Error;
use crate::validator::{validate, validate_with, write_contact_sheet};

/// Why the epoch loop ended.
enum Next {
    Continue,
    Stop,
}

fn progress_bar(len: usize, prefix: String) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    let style =
        ProgressStyle::with_template("{prefix:>9} [{bar:25}] {pos}/{len} {msg} [{elapsed}<{eta}]")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_prefix(prefix);
    bar
}

impl Trainer {
    /// Runs the remaining epochs (each [`Trainer::train_epoch`], [`Trainer::validate`],
    /// [`Trainer::save`]), stopping early per `stop_after` and `patience`, then writes the
    /// final `val/` (and `test/`) report with the best weights. If this session created the
    /// run folder and fails before its first epoch is saved, the folder is removed.
    pub fn fit(mut self, model: Detector) -> Result<TrainOutcome, Error> {
        let result = self.fit_epochs(model);
        // An interrupted run stays: its state.json resumes it, even before its first epoch.
        let interrupted = matches!(result, Err(Error::Interrupted(_)));
        if result.is_err() && !interrupted && self.created && self.state.epochs_done == 0 {
            self.run.clone().discard();
        }
        result
    }

    fn fit_epochs(&mut self, mut model: Detector) -> Result<TrainOutcome, Error> {
        let started = Instant::now();
        let epochs = self.cfg.train.epochs;
        for epoch in self.first_epoch..epochs {
            let (m, stats) = self.train_epoch(model, epoch)?;
            model = m;
            let t_val = Instant::now();
            let (summary, timings) = self.validate();
            let val = ValTime {
                seconds: t_val.elapsed().as_secs_f64(),
                images: timings.images,
            };
            eprintln!(
                "{:>9}  P {:.3}  R {:.3}  mAP50 {:.3}  mAP50-95 {:.3}  ({:.0} s train, {:.0} s val)",
                "val",
                summary.precision,
                summary.recall,
                summary.map50,
                summary.map50_95,
                stats.seconds,
                val.seconds
            );
            self.save(&model, epoch, &stats, &summary, val)?;
            self.stop_if_interrupted()?;
            if let Next::Stop = self.next(epoch) {
                break;
            }
        }
        let train_seconds = started.elapsed().as_secs_f64();
        let final_metrics = self.report(train_seconds)?;
        Ok(TrainOutcome {
            run_dir: self.run.path().to_path_buf(),
            best: self.run.best(),
            last: self.run.last(),
            final_metrics,
            epochs_run: self.state.epochs_done,
            train_seconds,
            train_images_per_s: self.images_seen as f64 / train_seconds.max(1e-9),
        })
    }

    /// Trains one epoch (0-based `epoch`): forward, loss, backward, gradient accumulation,
    /// optimizer and EMA steps. A batch with a non-finite loss is skipped with a warning
    /// line on stderr; more than [`MAX_SKIPPED_IN_A_ROW`] in a row stop training with an error.
    pub fn train_epoch(
        &mut self,
        mut model: Detector,
        epoch: usize,
    ) -> Result<(Detector, EpochStats), Error> {
        let t = self.cfg.train.clone();
        if t.close_mosaic > 0 && epoch + t.close_mosaic >= t.epochs && self.cfg.augment.mosaic > 0.0
        {
            let mut a = self.cfg.augment.clone();
            a.mosaic = 0.0;
            a.mixup = 0.0;
            self.loader.set_augment(a)?;
        }
        // Frozen stages: set at the session's first epoch (a resume may start either side of
        // freeze_epochs) and released at freeze_epochs.
        if t.freeze > 0 && (epoch == self.first_epoch || epoch == t.freeze_epochs) {
            let stages = if epoch < t.freeze_epochs { t.freeze } else { 0 };
            let (m, n) = super::freeze::freeze(model, stages);
            model = m;
            if stages > 0 {
                eprintln!(
                    "epochs {}..{}: {n} tensors of the stem and the first {stages} backbone \
                     stages frozen",
                    epoch + 1,
                    t.freeze_epochs
                );
            }
        }
        let nb = self.loader.len();
        let accumulate = self.cfg.accumulate();
        let stride = self.cfg.model.max_stride();
        let bar = progress_bar(nb, format!("{}/{}", epoch + 1, t.epochs));
        let t_epoch = Instant::now();
        let mut accum = GradientsAccumulator::<Detector>::new();
        let mut pending = 0usize;
        let mut stats = EpochStats::default();
        for (i, batch) in self.loader.epoch(epoch).enumerate() {
            if interrupt::requested() {
                bar.abandon();
            }
            self.stop_if_interrupted()?;
            let x = Tensor::<4>::from_data(
                TensorData::new(
                    batch.images,
                    [batch.batch_size, 3, batch.height, batch.width],
                ),
                &self.ad,
            );
            let side = multi_scale::side(t.imgsz, t.multi_scale, stride, t.seed, epoch, i);
            let x = multi_scale::resize(x, side);
            let out = self.loss_fn.forward(model.forward(x), &batch.targets);
            let parts = [out.box_loss, out.obj_loss, out.cls_loss];
            if parts.iter().any(|v| !v.is_finite()) {
                self.skipped_in_a_row += 1;
                // A plain line, not the bar's: a hidden bar (stderr not a terminal, a log
                // file) would swallow it.
                bar.suspend(|| {
                    eprintln!(
                        "warning: epoch {}, batch {}: non-finite loss (box {}, obj {}, cls {}), \
                         batch skipped",
                        epoch + 1,
                        i + 1,
                        parts[0],
                        parts[1],
                        parts[2]
                    )
                });
                if self.skipped_in_a_row > MAX_SKIPPED_IN_A_ROW {
                    bar.abandon();
                    return Err(Error::Diverged {
                        epoch: epoch + 1,
                        in_a_row: self.skipped_in_a_row,
                    });
                }
                continue;
            }
            self.skipped_in_a_row = 0;
            let grads = GradientsParams::from_grads(out.total.backward(), &model);
            accum.accumulate(&model, grads);
            pending += 1;
            self.images_seen += batch.batch_size;
            for (s, p) in stats.loss_sums.iter_mut().zip(parts) {
                *s += p as f64;
            }
            stats.batches += 1;
            if pending == accumulate || i + 1 == nb {
                let lrs = self.sched.step();
                stats.lr = lrs.base();
                model = self.optim.step(lrs, model, accum.grads());
                self.ema.update(&model);
                self.state.steps += 1;
                pending = 0;
            }
            let [b, o, c] = stats.mean_losses();
            let ips = (i + 1) as f64 * t.batch as f64 / t_epoch.elapsed().as_secs_f64();
            bar.set_message(format!(
                "box {b:.4} obj {o:.4} cls {c:.4} lr {:.5} {ips:.1} img/s",
                stats.lr
            ));
            bar.inc(1);
        }
        bar.finish();
        stats.seconds = t_epoch.elapsed().as_secs_f64();
        Ok((model, stats))
    }

    /// The EMA weights on the val split: metrics and per-image timings.
    pub fn validate(&self) -> (Summary, Timings) {
        validate(&self.ema.model, &self.val_loader, self.val, &self.device)
    }

    /// Records a finished epoch (0-based `epoch`): its `results.csv` row and plot, the
    /// checkpoint folder (training weights, optimizer, EMA), `last` (and `best` when val
    /// fitness improved), then `state.json`, then the previous checkpoint's removal. Weights
    /// with a NaN or an infinity are an error and nothing of them is written.
    pub fn save(
        &mut self,
        model: &Detector,
        epoch: usize,
        stats: &EpochStats,
        summary: &Summary,
        val: ValTime,
    ) -> Result<(), Error> {
        for (what, m) in [("training", model), ("EMA", &self.ema.model)] {
            if let Some(tensor) = checkpoint::first_non_finite(m) {
                return Err(Error::NonFiniteWeights {
                    epoch: epoch + 1,
                    what,
                    tensor,
                    saved: self.state.epochs_done,
                });
            }
        }
        let t = &self.cfg.train;
        let row = EpochRow {
            epoch: epoch + 1,
            losses: stats.mean_losses(),
            precision: summary.precision,
            recall: summary.recall,
            map50: summary.map50,
            map50_95: summary.map50_95,
            lr: stats.lr,
            epoch_s: stats.seconds,
            images_per_s: (stats.batches * t.batch) as f64 / stats.seconds,
            val_s: val.seconds,
            val_images_per_s: val.images as f64 / val.seconds.max(1e-9),
        };
        self.run.append_results(&row)?;
        let fitness = summary.fitness();
        let mut meta = vec![
            ("epoch", (epoch + 1).to_string()),
            ("fitness", format!("{fitness:.6}")),
            // The training size and class names: predict, eval and simulate default to them.
            (checkpoint::IMGSZ_KEY, t.imgsz.to_string()),
            (
                checkpoint::NAMES_KEY,
                serde_json::to_string(&self.loader.dataset().class_names)?,
            ),
        ];
        if let Some(h) = &t.tiling {
            meta.push((checkpoint::TILING_KEY, serde_json::to_string(h)?));
        }
        // The epoch's checkpoint is written under a name no state points at and renamed
        // into place whole; then `last`/`best`, then `state.json` (the commit), then the
        // previous checkpoint's removal. An interruption before the commit leaves the
        // previous state, which a resume continues (re-running this epoch the same way).
        let (rel, ck) = self.run.checkpoint(epoch + 1);
        let partial = self.run.partial_checkpoint(epoch + 1);
        for stale in [&partial, &ck] {
            if stale.exists() {
                std::fs::remove_dir_all(stale).map_err(|source| Error::Remove {
                    path: stale.clone(),
                    source,
                })?;
            }
        }
        std::fs::create_dir_all(&partial).map_err(|source| Error::CreateDir {
            path: partial.clone(),
            source,
        })?;
        let bpk = partial.join("model.bpk");
        model
            .save_into(&mut BurnpackStore::from_file(&bpk).overwrite(true))
            .map_err(|e| Error::Save {
                path: bpk.clone(),
                msg: e.to_string(),
            })?;
        let opt = partial.join("optim.bpk");
        self.optim.save(&opt).map_err(|e| Error::Save {
            path: opt.clone(),
            msg: e.to_string(),
        })?;
        let ema = partial.join("ema.safetensors");
        checkpoint::save(&self.ema.model, &ema, &meta)?;
        for f in [&bpk, &opt, &ema] {
            sync_file(f)?;
        }
        cfs::sync_dir(&partial)?;
        std::fs::rename(&partial, &ck).map_err(|source| Error::Rename {
            path: ck.clone(),
            source,
        })?;
        if let Some(dir) = ck.parent() {
            cfs::sync_dir(dir)?;
        }
        checkpoint::save(&self.ema.model, &self.run.last(), &meta)?;
        sync_file(&self.run.last())?;
        let mut state = self.state.clone();
        if fitness > state.best_fitness {
            state.best_fitness = fitness;
            state.best_epoch = epoch + 1;
            checkpoint::save(&self.ema.model, &self.run.best(), &meta)?;
            sync_file(&self.run.best())?;
        }
        if let Some(pause) = interrupt::save_pause() {
            std::thread::sleep(pause);
        }
        let previous = std::mem::replace(&mut state.checkpoint, rel);
        state.epochs_done = epoch + 1;
        state.ema_updates = self.ema.updates;
        self.run.write_state(&state)?;
        self.state = state;
        if !previous.is_empty() && previous != self.state.checkpoint {
            self.run.remove_checkpoint(&previous);
        }
        Ok(())
    }

    /// An [`Interrupted`] error when a signal asked the run to stop.
    fn stop_if_interrupted(&self) -> Result<(), Error> {
        if interrupt::requested() {
            return Err(Interrupted {
                run: self.run.path().to_path_buf(),
                epochs_done: self.state.epochs_done,
            }
            .into());
        }
        Ok(())
    }

    /// After a saved epoch: stop for `stop_after` (resumably) or for `patience`?
    fn next(&self, epoch: usize) -> Next {
        let t = &self.cfg.train;
        if self
            .stop_after
            .is_some_and(|n| epoch + 1 - self.first_epoch >= n)
            && epoch + 1 < t.epochs
        {
            eprintln!(
                "Stopping after epoch {} (resume with --resume {})",
                epoch + 1,
                self.run.path().display()
            );
            return Next::Stop;
        }
        if t.patience > 0 && epoch + 1 - self.state.best_epoch >= t.patience {
            eprintln!(
                "Early stop: no improvement for {} epochs (best epoch {})",
                t.patience, self.state.best_epoch
            );
            return Next::Stop;
        }
        Next::Continue
    }

    /// The final report of the best weights on val (`val/`) and, when the dataset has one,
    /// on the held-out test split (`test/`): val chose the best epoch. Returns the val
    /// metrics.
    fn report(&self, train_seconds: f64) -> Result<Summary, Error> {
        let best = self.run.best();
        let best_model = checkpoint::load(&best, &self.device)?;
        let (ev, order, timings) =
            validate_with(&best_model, &self.val_loader, self.val, &self.device);
        let summary = ev.summary();
        let extra = serde_json::json!({
            "weights": best.display().to_string(),
            "split": "val",
            "epochs": self.state.epochs_done,
            "best_epoch": self.state.best_epoch,
            "train_seconds": train_seconds,
            "timing_ms_per_image": timings,
            "params": best_model.num_params(),
        });
        let run_dir = self.run.path();
        write_report(run_dir.join("val"), &summary, &extra)?;
        write_contact_sheet(&run_dir.join("val"), &ev, &order, self.val_loader.dataset())?;
        if let Some(test_ds) = data::test_split(&self.yaml)? {
            let t = &self.cfg.train;
            let test_loader =
                Loader::validation(test_ds, t.imgsz as u32, t.batch.max(8))?.with_ram_cache(false);
            let (ev, order, timings) =
                validate_with(&best_model, &test_loader, self.val, &self.device);
            let test = ev.summary();
            let mut extra = extra.clone();
            extra["split"] = "test".into();
            extra["timing_ms_per_image"] = serde_json::to_value(timings)?;
            write_report(run_dir.join("test"), &test, &extra)?;
            write_contact_sheet(&run_dir.join("test"), &ev, &order, test_loader.dataset())?;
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
        Ok(summary)
    }
}

/// Flushes a written file to the disk (the checkpoint writers do not).
fn sync_file(path: &std::path::Path) -> Result<(), Error> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|source| Error::Sync {
            path: path.to_path_buf(),
            source,
        })
}

/// Wall time of one epoch's validation and the images it covered.
#[derive(Debug, Clone, Copy)]
pub struct ValTime {
    /// Seconds, loading, inference, NMS and metrics included.
    pub seconds: f64,
    /// Val images.
    pub images: usize,
}
