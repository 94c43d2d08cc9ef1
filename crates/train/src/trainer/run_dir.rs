//! The run folder `runs/<name>/` and everything in it the trainer writes: the config,
//! `state.json`, `results.csv` and its plot, the per-epoch checkpoints and the weights.
//!
//! Every file is written atomically (temp file + rename), `state.json` last, so an
//! interruption at any point leaves the previous epoch resumable; opening a run to resume
//! removes what an interruption left behind (temp files, an unfinished epoch's checkpoint,
//! its `results.csv` row).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::config::{RunConfig, check_run_name};
use crate::metrics;

/// Header of `results.csv` (one row per epoch; ultralytics' column names).
pub const CSV_HEADER: &str = "epoch,train/box_loss,train/obj_loss,train/cls_loss,metrics/precision,metrics/recall,metrics/mAP50,metrics/mAP50-95,lr,epoch_s,images_per_s,val_s,val_images_per_s";

/// Numbered folders tried for one name (`exp`, `exp2`, ...) before giving up.
const MAX_RUNS_PER_NAME: u64 = 100_000;

/// What `state.json` records after each epoch.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Epochs finished (the next epoch to run).
    pub epochs_done: usize,
    /// Optimizer steps taken.
    pub steps: usize,
    /// EMA updates taken (its decay ramp-up position).
    pub ema_updates: usize,
    /// Best val fitness so far (`-inf` before the first epoch).
    pub best_fitness: f64,
    /// Epoch (1-based) of the best fitness.
    pub best_epoch: usize,
    /// Checkpoint folder of the last finished epoch, relative to the run dir.
    pub checkpoint: String,
    /// Anchors in use (autoanchor may have replaced the config's).
    pub anchors: Vec<[[f32; 2]; 3]>,
    /// Classes of the model.
    pub num_classes: usize,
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

/// Writes `bytes` to `path` through a temp file beside it and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot move {} into place", path.display()))
}

/// A run folder. Created fresh by [`RunDir::create`] or reopened by [`RunDir::open`].
#[derive(Debug, Clone)]
pub struct RunDir {
    dir: PathBuf,
}

impl RunDir {
    /// Creates `root/name` (or `name2`, `name3`, ... when taken). `name` must be one folder
    /// name, so a run never writes outside `root`.
    pub fn create(root: &Path, name: &str) -> anyhow::Result<Self> {
        check_run_name("train.name", name)?;
        std::fs::create_dir_all(root)
            .with_context(|| format!("cannot create {}", root.display()))?;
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
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", dir.display()));
                }
            }
        }
        anyhow::bail!(
            "{} to {}{MAX_RUNS_PER_NAME} all exist: choose another train.name",
            root.join(name).display(),
            root.join(name).display()
        )
    }

    /// Opens an existing run to resume it: reads `state.json` and removes what an
    /// interruption may have left (temp files, checkpoint folders other than the state's,
    /// `results.csv` rows after its last finished epoch).
    pub fn open(dir: &Path) -> anyhow::Result<(Self, TrainState)> {
        let run = Self {
            dir: dir.to_path_buf(),
        };
        let path = dir.join("state.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{} has no state.json to resume from", dir.display()))?;
        let state: TrainState =
            serde_json::from_str(&text).with_context(|| format!("bad {}", path.display()))?;
        run.clean_after_interruption(&state)?;
        run.truncate_results(state.epochs_done)?;
        Ok((run, state))
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// `config.toml`: the config the run started with (resume reads it back).
    pub fn config_path(&self) -> PathBuf {
        self.dir.join("config.toml")
    }

    /// Writes `config.toml`.
    pub fn write_config(&self, cfg: &RunConfig) -> anyhow::Result<()> {
        let text = toml::to_string(cfg).context("cannot serialize the run config")?;
        write_atomic(&self.config_path(), text.as_bytes())
    }

    /// Writes `state.json`: the commit point of an epoch.
    pub fn write_state(&self, state: &TrainState) -> anyhow::Result<()> {
        write_atomic(
            &self.dir.join("state.json"),
            serde_json::to_string_pretty(state)?.as_bytes(),
        )
    }

    /// `results.csv`.
    pub fn results_csv(&self) -> PathBuf {
        self.dir.join("results.csv")
    }

    /// Appends a row to `results.csv` (with the header when the file is new) and redraws
    /// `results.png`; a plot failure is a warning, not an error.
    pub fn append_results(&self, row: &EpochRow) -> anyhow::Result<()> {
        let path = self.results_csv();
        let new = !path.exists();
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        if new {
            writeln!(f, "{CSV_HEADER}")?;
        }
        writeln!(f, "{}", row.to_csv())?;
        drop(f);
        if let Err(e) = metrics::plots::results_grid(&path, self.dir.join("results.png")) {
            eprintln!("warning: cannot plot results: {e:#}");
        }
        Ok(())
    }

    /// Drops rows of epochs after `epochs_done` (an interrupted epoch may have written one).
    pub fn truncate_results(&self, epochs_done: usize) -> anyhow::Result<()> {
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
        write_atomic(&path, out.as_bytes())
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
    fn clean_after_interruption(&self, state: &TrainState) -> anyhow::Result<()> {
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
                    std::fs::remove_dir_all(&p).with_context(|| {
                        format!("cannot remove the unfinished checkpoint {}", p.display())
                    })?;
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
                    std::fs::remove_file(&p)
                        .with_context(|| format!("cannot remove {}", p.display()))?;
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
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-rundir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn state(epochs_done: usize) -> TrainState {
        TrainState {
            epochs_done,
            steps: 0,
            ema_updates: 0,
            best_fitness: 0.0,
            best_epoch: 0,
            checkpoint: format!("ckpt/epoch-{epochs_done}"),
            anchors: vec![],
            num_classes: 1,
        }
    }

    #[test]
    fn names_are_one_component_and_never_reused() {
        let root = tmp("names");
        let a = RunDir::create(&root, "exp").unwrap();
        let b = RunDir::create(&root, "exp").unwrap();
        assert_eq!(a.path(), root.join("exp"));
        assert_eq!(b.path(), root.join("exp2"));
        // A probe name nothing else uses, so a stray `/tmp/x` cannot fail the check below.
        let probe = format!("citrus-escape-probe-{}", std::process::id());
        let escape = format!("../../{probe}");
        for bad in [escape.as_str(), "a/b", "..", ".", "", "/abs"] {
            let e = RunDir::create(&root, bad).unwrap_err().to_string();
            assert!(e.contains("train.name"), "{bad}: {e}");
        }
        // Nothing was made where the escaping name points, nor on the way there.
        assert!(root.ancestors().take(3).all(|d| !d.join(&probe).exists()));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn open_removes_what_an_interruption_left() {
        let root = tmp("open");
        let run = RunDir::create(&root, "r").unwrap();
        let row = |epoch| EpochRow {
            epoch,
            losses: [0.1, 0.2, 0.3],
            precision: 0.5,
            recall: 0.5,
            map50: 0.5,
            map50_95: 0.25,
            lr: 0.01,
            epoch_s: 1.0,
            images_per_s: 2.0,
            val_s: 0.5,
            val_images_per_s: 4.0,
        };
        for e in 1..=3 {
            // Skip plotting noise: write rows directly.
            let p = run.results_csv();
            let mut text = std::fs::read_to_string(&p).unwrap_or(format!("{CSV_HEADER}\n"));
            text.push_str(&row(e).to_csv());
            text.push('\n');
            std::fs::write(&p, text).unwrap();
        }
        for e in [2, 3] {
            let (_, full) = run.checkpoint(e);
            std::fs::create_dir_all(&full).unwrap();
            std::fs::write(full.join("ema.safetensors.tmp"), b"x").unwrap();
        }
        std::fs::create_dir_all(run.path().join("weights")).unwrap();
        std::fs::write(run.path().join("weights/last.safetensors.tmp"), b"x").unwrap();
        std::fs::write(run.path().join("state.tmp"), b"x").unwrap();
        run.write_state(&state(2)).unwrap();

        let (run, s) = RunDir::open(run.path()).unwrap();
        assert_eq!(s.epochs_done, 2);
        let csv = std::fs::read_to_string(run.results_csv()).unwrap();
        assert_eq!(csv.lines().count(), 3, "{csv}");
        assert!(run.checkpoint(2).1.is_dir() && !run.checkpoint(3).1.exists());
        assert!(!run.checkpoint(2).1.join("ema.safetensors.tmp").exists());
        assert!(!run.path().join("weights/last.safetensors.tmp").exists());
        assert!(!run.path().join("state.tmp").exists());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn csv_row_format_is_stable() {
        let r = EpochRow {
            epoch: 3,
            losses: [0.123456, 0.5, 1.0],
            precision: 0.9,
            recall: 0.8,
            map50: 0.7,
            map50_95: 0.6,
            lr: 0.0012346,
            epoch_s: 12.34,
            images_per_s: 5.678,
            val_s: 3.21,
            val_images_per_s: 59.81,
        };
        assert_eq!(
            r.to_csv(),
            "3,0.12346,0.50000,1.00000,0.90000,0.80000,0.70000,0.60000,0.001235,12.3,5.68,3.2,59.81"
        );
    }
}
