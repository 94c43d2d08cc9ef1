//! Few-shot fine-tuning on a handful of real photos, measured honestly by leave-one-photo-out:
//! for each photo, a model is trained on tiles cut from the other photos only and evaluated
//! on the held-out photo whole (tiled detection, boxes merged), so no figure ever comes from a
//! photo that was trained on. The held-out photos' detections are also pooled into one
//! evaluation over all photos: the protocol's headline mAP.
//!
//! Each fold lives in `<work>/fold-<k>/`: its tiles (`tiles/`, a YOLO dataset) and its run
//! (`run/`, resumable: a finished fold is not retrained, an interrupted one resumes).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use citrus_data::Dataset;
use citrus_data::config::write_data_yaml;
use citrus_data::tile_cut::{TileCut, cut_tiles};
use citrus_infer::{PredictConfig, Predictor, TileConfig};
use serde::Serialize;

use crate::config::RunConfig;
use crate::metrics::{EvalConfig, Evaluator, Summary};
use crate::trainer::{RunDir, TrainOptions, train};
use crate::validator::validate_tiled;

/// Tiles of the training photos kept as the runs' validation split: validation only steers
/// `best.safetensors`, which this protocol does not use (the fold's `last` is evaluated), so a
/// few tiles keep each epoch's validation cheap.
const VAL_TILES: usize = 8;

/// One leave-one-photo-out protocol.
#[derive(Debug, Clone)]
pub struct FewShot {
    /// The run every fold trains (its `[train] tiling` is how the held-out photo is cut;
    /// `pretrained` is where fine-tuning starts).
    pub run: RunConfig,
    /// The photos, every one held out once.
    pub photos: Dataset,
    /// How training photos are cut into tiles (`out_size` is the run's `imgsz`).
    pub cut: TileCut,
    /// Folder of the folds.
    pub work: PathBuf,
    /// Hold out only these photos (indices into `photos`; empty: all).
    pub only: Vec<usize>,
    /// Backend name (`flex` by default).
    pub device: Option<String>,
    /// Source-domain images trained beside every fold's tiles, so fine-tuning does not forget
    /// what the pretrained model knew (none: the tiles alone).
    pub mix: Option<Mix>,
    /// Detect the held-out photo's tiles mirrored too (test-time augmentation); finished folds
    /// are only re-evaluated.
    pub augment: bool,
}

/// Images of another dataset added to each fold's training list, and how the tiles are
/// weighted against them.
#[derive(Debug, Clone)]
pub struct Mix {
    /// The source images (with labels beside them in the dataset's layout), absolute paths.
    pub images: Vec<PathBuf>,
    /// Each tile is listed this many times, so a few dozen tiles are not drowned by hundreds
    /// of source images (>= 1).
    pub tile_repeat: usize,
    /// How many of `images` each source gave, in order (one entry for a single source).
    pub per_source: Vec<usize>,
}

impl Mix {
    /// `count` images spread evenly over `ds` (every `len/count`-th, so the pick is
    /// deterministic and covers the whole split); all of them when `count` is 0 or larger.
    pub fn evenly(ds: &Dataset, count: usize, tile_repeat: usize) -> Self {
        let n = ds.samples.len();
        let count = if count == 0 { n } else { count.min(n) };
        let images: Vec<PathBuf> = (0..count)
            .map(|i| ds.samples[i * n / count].image.clone())
            .map(|p| std::path::absolute(&p).unwrap_or(p))
            .collect();
        Self {
            per_source: vec![images.len()],
            images,
            tile_repeat: tile_repeat.max(1),
        }
    }

    /// Several sources as one mix, their images listed in order; none when `sources` is
    /// empty. The first source's `tile_repeat` is kept (every source was built with the same).
    pub fn join(sources: Vec<Mix>) -> Option<Mix> {
        let tile_repeat = sources.first()?.tile_repeat;
        let mut out = Mix {
            images: Vec::new(),
            tile_repeat,
            per_source: Vec::new(),
        };
        for m in sources {
            out.per_source.extend(m.per_source);
            out.images.extend(m.images);
        }
        Some(out)
    }
}

/// The result of one fold.
#[derive(Debug, Clone, Serialize)]
pub struct Fold {
    /// The held-out photo.
    pub photo: String,
    /// Its boxes.
    pub boxes: usize,
    /// Training tiles cut from the other photos.
    pub train_tiles: usize,
    /// Weights evaluated (the run's last epoch).
    pub weights: PathBuf,
    /// Metrics on the held-out photo alone.
    pub summary: Summary,
    /// Seconds this session trained the fold (0 when it was already done).
    pub train_seconds: f64,
}

/// The whole protocol's result.
#[derive(Debug, Clone, Serialize)]
pub struct FewShotReport {
    /// Folds, in photo order.
    pub folds: Vec<Fold>,
    /// All held-out photos evaluated together (each by the model that did not see it).
    pub pooled: Summary,
    /// The tiling the held-out photos were detected with.
    pub tiling: TileConfig,
    /// Whether each tile was also detected mirrored.
    pub augment: bool,
    /// Seconds, all folds.
    pub seconds: f64,
}

impl FewShot {
    /// Runs (or resumes) every fold and evaluates it; the pooled evaluation at the end.
    pub fn run(&self) -> anyhow::Result<FewShotReport> {
        let t0 = Instant::now();
        let n = self.photos.len();
        if n < 2 {
            bail!(
                "leave-one-out needs at least 2 photos, {} has {n}",
                self.photos.root.display()
            );
        }
        let Some(hint) = self.run.train.tiling else {
            bail!("the run config has no [train.tiling]: how to cut a held-out photo");
        };
        let tiling = TileConfig::from_hint(&hint);
        tiling.validate()?;
        let held: Vec<usize> = if self.only.is_empty() {
            (0..n).collect()
        } else {
            self.only.clone()
        };
        if let Some(&bad) = held.iter().find(|&&k| k >= n) {
            bail!(
                "photo {bad} held out, but there are only {n} (0..{})",
                n - 1
            );
        }
        let mut pooled =
            Evaluator::with_config(self.photos.class_names.clone(), EvalConfig::default());
        let mut folds = Vec::new();
        for &k in &held {
            let fold = self.fold(k, &tiling, &mut pooled)?;
            eprintln!(
                "fold {k} ({}): mAP50 {:.4}, mAP50-95 {:.4} on {} boxes",
                fold.photo, fold.summary.map50, fold.summary.map50_95, fold.boxes
            );
            folds.push(fold);
        }
        Ok(FewShotReport {
            folds,
            pooled: pooled.summary(),
            tiling,
            augment: self.augment,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// Cuts the fold's tiles (once), trains or resumes its run, evaluates the held-out photo
    /// into a fold evaluator and into `pooled`.
    fn fold(&self, k: usize, tiling: &TileConfig, pooled: &mut Evaluator) -> anyhow::Result<Fold> {
        let dir = self.work.join(format!("fold-{k}"));
        let yaml = self.tiles(Some(k), &dir)?;
        // Tiles are listed relative to the folder (maybe repeated), mixed-in images absolute.
        let train_tiles = std::fs::read_to_string(dir.join("tiles/train.txt"))
            .map(|s| {
                let tiles: std::collections::HashSet<&str> =
                    s.lines().filter(|l| !Path::new(l).is_absolute()).collect();
                tiles.len()
            })
            .unwrap_or(0);
        let (last, train_seconds) = self.train_on(&yaml, &dir)?;
        let cfg = &self.run;
        let device = citrus_model::device::device(self.device.as_deref())?;
        let pc = PredictConfig {
            augment: self.augment,
            ..PredictConfig::val(cfg.train.imgsz as u32)
        };
        let mut p = Predictor::load(&last, pc, device)?;
        let mut ev = Evaluator::with_config(self.photos.class_names.clone(), EvalConfig::default());
        validate_tiled(&mut p, &self.photos, &[k], tiling, 300, &mut ev)?;
        validate_tiled(&mut p, &self.photos, &[k], tiling, 300, pooled)?;
        Ok(Fold {
            photo: photo_name(&self.photos, k),
            boxes: self.photos.samples[k].labels.len(),
            train_tiles,
            weights: last,
            summary: ev.summary(),
            train_seconds,
        })
    }

    /// The release run: the same training on tiles of every photo (nothing held out, so it
    /// has no figure of its own: the protocol's pooled figure is its estimate). Returns its
    /// last weights.
    pub fn train_all(&self) -> anyhow::Result<PathBuf> {
        let dir = self.work.join("all");
        let yaml = self.tiles(None, &dir)?;
        Ok(self.train_on(&yaml, &dir)?.0)
    }

    /// Trains (or resumes, or reuses when finished) the run `<dir>/run` on `yaml`; its last
    /// weights and the seconds this session trained.
    fn train_on(&self, yaml: &Path, dir: &Path) -> anyhow::Result<(PathBuf, f64)> {
        let mut cfg = self.run.clone();
        cfg.train.data = yaml.display().to_string();
        cfg.train.name = "run".into();
        let opts = TrainOptions {
            runs_root: dir.to_path_buf(),
            stop_after: None,
            device: self.device.clone(),
        };
        let run_dir = dir.join("run");
        let t_train = Instant::now();
        if run_dir.join("state.json").exists() {
            let (run, state) = RunDir::open(&run_dir)?;
            if state.epochs_done >= cfg.train.epochs {
                return Ok((run.last(), 0.0));
            }
            let last = train(cfg, Some(&run_dir), &opts)?.last;
            return Ok((last, t_train.elapsed().as_secs_f64()));
        }
        let last = train(cfg, None, &opts)?.last;
        Ok((last, t_train.elapsed().as_secs_f64()))
    }

    /// A training set of tiles of every photo but `exclude`, with a data.yaml (train: all
    /// tiles; val: the first [`VAL_TILES`]). Cut once; a folder that has them reuses them.
    fn tiles(&self, exclude: Option<usize>, dir: &Path) -> anyhow::Result<PathBuf> {
        let out = dir.join("tiles");
        let yaml = out.join("data.yaml");
        if yaml.exists() {
            return Ok(yaml);
        }
        let others: Vec<usize> = (0..self.photos.len())
            .filter(|&i| Some(i) != exclude)
            .collect();
        let mut cut = self.cut.clone();
        cut.out_size = self.run.train.imgsz as u32;
        let written = cut_tiles(&self.photos, &others, &cut, &out)
            .with_context(|| format!("cutting the tiles into {}", out.display()))?;
        if written.is_empty() {
            bail!("{}: the photos gave no tile with a box", out.display());
        }
        let rel = |p: &PathBuf| p.strip_prefix(&out).unwrap_or(p).display().to_string();
        let tiles: String = written.iter().map(|p| rel(p) + "\n").collect();
        let list = match &self.mix {
            None => tiles,
            Some(m) => {
                let source: String = m
                    .images
                    .iter()
                    .map(|p| p.display().to_string() + "\n")
                    .collect();
                tiles.repeat(m.tile_repeat) + &source
            }
        };
        let val: String = written
            .iter()
            .take(VAL_TILES)
            .map(|p| rel(p) + "\n")
            .collect();
        for (name, text) in [("train.txt", &list), ("val.txt", &val)] {
            let p = out.join(name);
            std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        }
        let mixed = match &self.mix {
            None => String::new(),
            Some(m) => format!(
                " Each tile listed {}x, then {} source images.",
                m.tile_repeat,
                m.images.len()
            ),
        };
        let comment = match exclude {
            Some(k) => format!(
                "Fold {k} of a leave-one-photo-out protocol: tiles of every photo of {} but {}.",
                self.photos.root.display(),
                photo_name(&self.photos, k)
            ),
            None => format!("Tiles of every photo of {}.", self.photos.root.display()),
        } + &mixed;
        // Written last: its presence marks the tiles complete.
        write_data_yaml(
            &yaml,
            &[("train", "train.txt"), ("val", "val.txt")],
            &self.photos.class_names,
            &comment,
        )?;
        Ok(yaml)
    }
}

/// The file name of photo `k`.
fn photo_name(ds: &Dataset, k: usize) -> String {
    ds.samples[k]
        .image
        .file_name()
        .map_or_else(|| format!("photo {k}"), |s| s.to_string_lossy().to_string())
}

impl FewShotReport {
    /// A Markdown table: one row per fold, then the pooled figures.
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| held-out photo | boxes | train tiles | P | R | mAP50 | mAP50-95 |\n\
             | --- | --- | --- | --- | --- | --- | --- |\n",
        );
        for f in &self.folds {
            let m = &f.summary;
            s += &format!(
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
                f.photo, f.boxes, f.train_tiles, m.precision, m.recall, m.map50, m.map50_95
            );
        }
        let p = &self.pooled;
        s += &format!(
            "| **pooled ({} photos)** | {} | | {:.3} | {:.3} | **{:.3}** | **{:.3}** |\n",
            p.images, p.instances, p.precision, p.recall, p.map50, p.map50_95
        );
        s
    }
}
