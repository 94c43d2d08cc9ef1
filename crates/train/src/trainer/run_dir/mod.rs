//! The run folder `runs/<name>/` and everything in it the trainer writes: the config,
//! `state.json`, `results.csv` and its plot, the per-epoch checkpoints and the weights.
//!
//! Every file is written durably and atomically ([`citrus_core::fs::write_atomic`]), an
//! epoch's checkpoint folder is renamed into place whole, and `state.json` is written last,
//! so an interruption at any point leaves the previous epoch resumable. Opening a run to
//! resume first checks that its config, state, checkpoint and `results.csv` agree (before
//! any data is generated or loaded), then removes what an interruption left behind (temp
//! files, an unfinished epoch's checkpoint, its `results.csv` row).

use std::io::Write;
use std::path::{Path, PathBuf};

use citrus_core::fs::{self as cfs, write_atomic};
use citrus_metrics::plots;
use citrus_model::checkpoint;
use serde::{Deserialize, Serialize};

use crate::config::{RunConfig, check_run_name};
use crate::error::Error;

/// Largest `state.json` read (a real one is under 2 KiB).
const MAX_STATE_BYTES: u64 = 1 << 20;

/// A run folder whose files disagree with each other, found before a resume does any work.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct ResumeError {
    /// The file at fault.
    pub path: PathBuf,
    /// What disagrees, in a phrase.
    pub problem: String,
}

fn disagree(path: &Path, problem: impl Into<String>) -> Error {
    ResumeError {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
    .into()
}

/// FNV-1a of a file's bytes, in hex: `state.json` records the one of `config.toml`, so a
/// swapped or edited config is refused on resume.
pub fn content_hash(bytes: &[u8]) -> String {
    let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{h:016x}")
}

/// Header of `results.csv` (one row per epoch; ultralytics' column names).
pub const CSV_HEADER: &str = "epoch,train/box_loss,train/obj_loss,train/cls_loss,metrics/precision,metrics/recall,metrics/mAP50,metrics/mAP50-95,lr,epoch_s,images_per_s,val_s,val_images_per_s";

/// Numbered folders tried for one name (`exp`, `exp2`, ...) before giving up.
const MAX_RUNS_PER_NAME: u64 = 100_000;

/// Reads a fitness where `null` stands for "none yet" (`-inf`): serde_json writes a
/// non-finite float as `null`.
fn fitness_or_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NEG_INFINITY))
}

/// What `state.json` records after each epoch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Epochs finished (the next epoch to run).
    pub epochs_done: usize,
    /// Optimizer steps taken.
    pub steps: usize,
    /// EMA updates taken (its decay ramp-up position).
    pub ema_updates: usize,
    /// Best val fitness so far (`-inf` before the first epoch; JSON has no `-inf`, so it
    /// is written as `null` and read back as `-inf`).
    #[serde(deserialize_with = "fitness_or_null")]
    pub best_fitness: f64,
    /// Epoch (1-based) of the best fitness.
    pub best_epoch: usize,
    /// Checkpoint folder of the last finished epoch, relative to the run dir.
    pub checkpoint: String,
    /// Anchors in use (autoanchor may have replaced the config's).
    pub anchors: Vec<[[f32; 2]; 3]>,
    /// Classes of the model.
    pub num_classes: usize,
    /// [`content_hash`] of `config.toml` (absent in runs written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_hash: Option<String>,
}

/// One row of `results.csv`.
#[derive(Debug, Clone, Copy)]
pub struct EpochRow {
    /// Epoch, 1-based.
    pub epoch: usize,
    /// Mean box, objectness and class losses over the epoch's batches.
    pub losses: [f64; 3],
    /// Val precision.
    pub precision: f64,
    /// Val recall.
    pub recall: f64,
    /// Val mAP at IoU 0.5.
    pub map50: f64,
    /// Val mAP at IoU 0.5:0.95.
    pub map50_95: f64,
    /// Learning rate of the last optimizer step.
    pub lr: f64,
    /// Seconds of training (validation excluded).
    pub epoch_s: f64,
    /// Training throughput.
    pub images_per_s: f64,
    /// Seconds of validation (loading, inference, NMS, metrics).
    pub val_s: f64,
    /// Validation throughput.
    pub val_images_per_s: f64,
}

impl EpochRow {
    /// The CSV line, in the format every earlier run wrote.
    pub fn to_csv(&self) -> String {
        format!(
            "{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.6},{:.1},{:.2},{:.1},{:.2}",
            self.epoch,
            self.losses[0],
            self.losses[1],
            self.losses[2],
            self.precision,
            self.recall,
            self.map50,
            self.map50_95,
            self.lr,
            self.epoch_s,
            self.images_per_s,
            self.val_s,
            self.val_images_per_s
        )
    }
}

/// A run folder. Created fresh by [`RunDir::create`] or reopened by [`RunDir::open`].
#[derive(Debug, Clone)]
pub struct RunDir {
    dir: PathBuf,
}

impl RunDir {
    /// Creates `root/name` (or `name2`, `name3`, ... when taken). `name` must be one folder
    /// name, so a run never writes outside `root`.
    pub fn create(root: &Path, name: &str) -> Result<Self, Error> {
        check_run_name("train.name", name)?;
        std::fs::create_dir_all(root).map_err(|source| Error::CreateDir {
            path: root.to_path_buf(),
            source,
        })?;
        for k in 1..=MAX_RUNS_PER_NAME {
            let dir = match k {
                1 => root.join(name),
                _ => root.join(format!("{name}{k}")),
            };
            // `create_dir` (not `_all`) fails on a folder that appeared meanwhile: two runs
            // starting at once never share one.
            match std::fs::create_dir(&dir) {
                Ok(()) => return Ok(Self { dir }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(source) => return Err(Error::CreateDir { path: dir, source }),
            }
        }
        Err(Error::NamesTaken {
            path: root.join(name),
            max: MAX_RUNS_PER_NAME,
        })
    }

    /// Opens an existing run to resume it: reads `state.json` and `config.toml`, checks
    /// that they, the checkpoint and `results.csv` agree ([`ResumeError`] naming the file
    /// otherwise), then removes what an interruption may have left (temp files, checkpoint
    /// folders other than the state's, `results.csv` rows after its last finished epoch).
    pub fn open(dir: &Path) -> Result<(Self, TrainState), Error> {
        let (run, state, _) = Self::open_with_config(dir)?;
        Ok((run, state))
    }

    /// [`RunDir::open`], also returning the run's config.
    pub fn open_with_config(dir: &Path) -> Result<(Self, TrainState, RunConfig), Error> {
        let run = Self {
            dir: dir.to_path_buf(),
        };
        let path = dir.join("state.json");
        if !path.exists() {
            return Err(Error::NoState {
                dir: dir.to_path_buf(),
            });
        }
        let text = cfs::read_input_string(&path, MAX_STATE_BYTES)?;
        let state: TrainState = serde_json::from_str(&text)
            .map_err(|e| disagree(&path, format!("not a training state: {e}")))?;
        let cfg_path = run.config_path();
        let cfg_bytes = cfs::read_input(&cfg_path, cfs::MAX_CONFIG_BYTES)?;
        let cfg = RunConfig::from_file(&cfg_path)?;
        if let Some(h) = &state.config_hash
            && *h != content_hash(&cfg_bytes)
        {
            return Err(disagree(
                &cfg_path,
                "differs from the config this run started with (state.json records another \
                 hash): put the original back, or start a new run",
            ));
        }
        run.check_state(&state, &cfg)?;
        run.check_checkpoint(&state, &cfg)?;
        run.check_results(state.epochs_done)?;
        run.clean_after_interruption(&state)?;
        run.truncate_results(state.epochs_done)?;
        Ok((run, state, cfg))
    }

    /// `state.json`'s fields against themselves and the config.
    fn check_state(&self, s: &TrainState, cfg: &RunConfig) -> Result<(), Error> {
        let path = self.dir.join("state.json");
        let epochs = cfg.train.epochs;
        let fail = |p: String| Err(disagree(&path, p));
        if s.epochs_done > epochs {
            return fail(format!(
                "epochs_done = {} is more than the {epochs} epochs of {}",
                s.epochs_done,
                self.config_path().display()
            ));
        }
        if s.best_epoch > s.epochs_done {
            return fail(format!(
                "best_epoch = {} is after epochs_done = {}",
                s.best_epoch, s.epochs_done
            ));
        }
        let want = match s.epochs_done {
            0 => String::new(),
            n => self.checkpoint(n).0,
        };
        if s.checkpoint != want {
            return fail(format!(
                "checkpoint = {:?} is not {want:?}, the folder of epoch {}",
                s.checkpoint, s.epochs_done
            ));
        }
        if s.best_fitness.is_nan() || (s.epochs_done > 0 && !s.best_fitness.is_finite()) {
            return fail(format!(
                "best_fitness = {} is not a fitness",
                s.best_fitness
            ));
        }
        if s.num_classes != cfg.model.num_classes {
            return fail(format!(
                "num_classes = {} but {} says model.num_classes = {}",
                s.num_classes,
                self.config_path().display(),
                cfg.model.num_classes
            ));
        }
        if s.anchors.len() != cfg.model.anchors.len()
            || s.anchors
                .iter()
                .flatten()
                .flatten()
                .any(|a| !(a.is_finite() && *a > 0.0))
        {
            return fail(format!(
                "anchors are not {} levels of positive sizes, as {} has",
                cfg.model.anchors.len(),
                self.config_path().display()
            ));
        }
        Ok(())
    }

    /// The state's checkpoint folder holds its three files, and its weights are of the
    /// config's model (read from the EMA file's metadata: no tensor is loaded).
    fn check_checkpoint(&self, s: &TrainState, cfg: &RunConfig) -> Result<(), Error> {
        if s.epochs_done == 0 {
            return Ok(());
        }
        let ck = self.dir.join(&s.checkpoint);
        for f in ["model.bpk", "optim.bpk", "ema.safetensors"] {
            let p = ck.join(f);
            if !p.is_file() {
                return Err(disagree(
                    &p,
                    format!(
                        "missing, though state.json names {} as epoch {}'s checkpoint",
                        s.checkpoint, s.epochs_done
                    ),
                ));
            }
        }
        let ema = ck.join("ema.safetensors");
        let saved = checkpoint::read_config(&ema)?;
        let mut expected = cfg.model.clone();
        expected.anchors = s.anchors.clone();
        expected.num_classes = s.num_classes;
        let (a, b) = (
            serde_json::to_value(&saved)?,
            serde_json::to_value(&expected)?,
        );
        if a != b {
            let field = match (&a, &b) {
                (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
                    b.iter().find(|(k, v)| a.get(*k) != Some(*v)).map(|(k, v)| {
                        let got = a.get(k).map_or("nothing".to_string(), |x| x.to_string());
                        format!(
                            "model.{k} = {got} where {} says {v}",
                            self.config_path().display()
                        )
                    })
                }
                _ => None,
            };
            return Err(disagree(
                &ema,
                format!(
                    "the checkpoint is of another model: {}",
                    field.unwrap_or_else(|| "its config differs".into())
                ),
            ));
        }
        Ok(())
    }

    /// `results.csv` has a row for every finished epoch, 1 to `epochs_done` in order (rows
    /// after it are an interrupted epoch's and are dropped later).
    fn check_results(&self, epochs_done: usize) -> Result<(), Error> {
        let path = self.results_csv();
        if epochs_done == 0 && !path.exists() {
            return Ok(());
        }
        let text = cfs::read_input_string(&path, cfs::MAX_CONFIG_BYTES)?;
        let mut lines = text.lines();
        if lines.next() != Some(CSV_HEADER) {
            return Err(disagree(&path, "its header is not the trainer's"));
        }
        let rows: Vec<Option<usize>> = lines
            .map(|l| l.split(',').next().and_then(|e| e.parse().ok()))
            .collect();
        // Rows are epochs 1, 2, ... in order, each once: at least the finished ones, plus at
        // most the rows of epochs a signal cut before state.json recorded them (dropped by
        // the resume). A repeated or garbled file is refused, not resumed with its rows.
        let consecutive = rows.iter().enumerate().all(|(i, e)| *e == Some(i + 1));
        if !consecutive || rows.len() < epochs_done {
            return Err(disagree(
                &path,
                format!(
                    "holds {} rows where state.json says epochs 1 to {epochs_done} are done",
                    rows.len()
                ),
            ));
        }
        Ok(())
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// `config.toml`: the config the run started with (resume reads it back).
    pub fn config_path(&self) -> PathBuf {
        self.dir.join("config.toml")
    }

    /// Writes `config.toml`; returns its [`content_hash`].
    pub fn write_config(&self, cfg: &RunConfig) -> Result<String, Error> {
        let text = toml::to_string(cfg).map_err(Error::SerializeConfig)?;
        write_atomic(&self.config_path(), text.as_bytes())?;
        Ok(content_hash(text.as_bytes()))
    }

    /// Writes `state.json`: the commit point of an epoch.
    pub fn write_state(&self, state: &TrainState) -> Result<(), Error> {
        write_atomic(
            &self.dir.join("state.json"),
            serde_json::to_string_pretty(state)?.as_bytes(),
        )?;
        Ok(())
    }

    /// `results.csv`.
    pub fn results_csv(&self) -> PathBuf {
        self.dir.join("results.csv")
    }

    /// Appends a row to `results.csv` (with the header when the file is new) and redraws
    /// `results.png`; a plot failure is a warning, not an error.
    pub fn append_results(&self, row: &EpochRow) -> Result<(), Error> {
        let path = self.results_csv();
        let new = !path.exists();
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| Error::Open {
                path: path.clone(),
                source,
            })?;
        let append = |source: std::io::Error| Error::Append {
            path: path.clone(),
            source,
        };
        if new {
            writeln!(f, "{CSV_HEADER}").map_err(append)?;
        }
        writeln!(f, "{}", row.to_csv()).map_err(append)?;
        f.sync_all().map_err(|source| Error::Sync {
            path: path.clone(),
            source,
        })?;
        drop(f);
        if let Err(e) = plots::results_grid(&path, self.dir.join("results.png")) {
            eprintln!("warning: cannot plot results: {e:#}");
        }
        Ok(())
    }

    /// Drops rows of epochs after `epochs_done` (an interrupted epoch may have written one).
    pub fn truncate_results(&self, epochs_done: usize) -> Result<(), Error> {
        let path = self.results_csv();
        let Ok(text) = std::fs::read_to_string(&path) else {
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
        write_atomic(&path, out.as_bytes())?;
        Ok(())
    }

    /// Where an epoch's checkpoint is written before it is renamed into place whole (a
    /// folder the state never names, so a resume removes it).
    pub fn partial_checkpoint(&self, epoch: usize) -> PathBuf {
        self.dir.join(format!("ckpt/epoch-{epoch}.partial"))
    }

    /// The checkpoint folder of an epoch (1-based): relative name and full path.
    pub fn checkpoint(&self, epoch: usize) -> (String, PathBuf) {
        let rel = format!("ckpt/epoch-{epoch}");
        let full = self.dir.join(&rel);
        (rel, full)
    }

    /// Removes a checkpoint folder named relative to the run (the previous epoch's, once
    /// the state points past it).
    pub fn remove_checkpoint(&self, rel: &str) {
        // Best effort: a leftover folder is removed on the next resume.
        let _ = std::fs::remove_dir_all(self.dir.join(rel));
    }

    /// `weights/best.safetensors` (EMA weights of the best epoch).
    pub fn best(&self) -> PathBuf {
        self.dir.join("weights").join("best.safetensors")
    }

    /// `weights/last.safetensors` (EMA weights of the last epoch).
    pub fn last(&self) -> PathBuf {
        self.dir.join("weights").join("last.safetensors")
    }

    /// Removes `*.tmp` files (a write an interruption cut short) from the run folder,
    /// `weights/` and every checkpoint folder, and checkpoint folders other than the one
    /// `state` points at (an epoch that was being saved).
    fn clean_after_interruption(&self, state: &TrainState) -> Result<(), Error> {
        let mut dirs = vec![self.dir.clone(), self.dir.join("weights")];
        let ckpt = self.dir.join("ckpt");
        if let Ok(entries) = std::fs::read_dir(&ckpt) {
            for e in entries.flatten() {
                let p = e.path();
                if !p.is_dir() {
                    continue;
                }
                let rel = format!("ckpt/{}", e.file_name().to_string_lossy());
                if rel == state.checkpoint {
                    dirs.push(p);
                } else {
                    std::fs::remove_dir_all(&p)
                        .map_err(|source| Error::RemoveUnfinished { path: p, source })?;
                }
            }
        }
        for d in dirs {
            let Ok(entries) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in entries.flatten() {
                let p = e.path();
                if p.is_file() && p.extension().is_some_and(|x| x == "tmp") {
                    std::fs::remove_file(&p).map_err(|source| Error::Remove { path: p, source })?;
                }
            }
        }
        Ok(())
    }

    /// Removes the folder: for a run whose start failed, so it leaves nothing behind.
    pub fn discard(self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[cfg(test)]
mod tests;
