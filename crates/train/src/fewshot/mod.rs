//! Few-shot fine-tuning on a handful of real photos, measured honestly: every run trains on
//! tiles cut from some photos and is evaluated on the other photos whole (tiled detection,
//! boxes merged), so no figure ever comes from a photo that was trained on. The held-out
//! photos' detections of every run are also pooled into one evaluation: the protocol's
//! headline mAP.
//!
//! Two protocols ([`FewShot::shots`]): leave-one-photo-out (the default: one run per photo, trained
//! on all the others), and K-shot ([`Shots`]): for each K, R seeded draws of K photos, each
//! run trained on its K and evaluated on all the rest, giving a learning curve
//! ([`CurvePoint`]: the figures against K, mean and spread over the draws), the answer to "how
//! many photos must a grower label".
//!
//! Each run lives in its own folder, `<work>/fold-<k>/` (leave-one-out) or
//! `<work>/k<K>-draw<r>/` (K-shot): its tiles (`tiles/`, a YOLO dataset) and its run (`run/`,
//! resumable: a finished run is not retrained, an interrupted one resumes).

pub mod convention;
mod error;
mod recipe;
mod report;

pub use convention::Convention;
pub use error::FewShotError;
pub use recipe::{FewShotConfig, Mix, MixSource};
pub use report::{CurvePoint, FewShotReport, Fold};

use std::path::{Path, PathBuf};
use std::time::Instant;

use citrus_data::Dataset;
use citrus_data::config::write_data_yaml;
use citrus_data::tile_cut::{TileCut, cut_tiles};
use citrus_infer::{PredictConfig, Predictor, TileConfig};
use citrus_metrics::{EvalConfig, Evaluator};
use citrus_model::checkpoint::TilingHint;
use rand::SeedableRng;

use crate::config::RunConfig;
use crate::trainer::{RunDir, TrainOptions, train};
use crate::validator::validate_tiled;
use report::curve_point;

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
    /// Leave-one-out: hold out only these photos (indices into `photos`; empty: all). Not
    /// used by a K-shot protocol.
    pub only: Vec<usize>,
    /// Leave-one-out (`None`) or K-shot draws.
    pub shots: Option<Shots>,
    /// Backend name (`flex` by default).
    pub device: Option<String>,
    /// Source-domain images trained beside every fold's tiles, so fine-tuning does not forget
    /// what the pretrained model knew (none: the tiles alone).
    pub mix: Option<Mix>,
    /// Detect the held-out photo's tiles mirrored too (test-time augmentation); finished folds
    /// are only re-evaluated.
    pub augment: bool,
    /// What one drawn photo is: an image, or every crop of one parent photo.
    pub unit: Unit,
}

/// What the protocol draws, trains on and holds out as one "photo".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Unit {
    /// Each image is a photo.
    #[default]
    Image,
    /// Images named `<parent>_<N>` (crops cut from one photo, as applebbch81's are) are one
    /// photo: drawn, trained and held out together, so that no crop of a held-out photo, which
    /// overlaps its neighbours, is ever trained on.
    Parent,
}

/// The parent photo of a crop named `<parent>_<N>.<ext>` (`N` digits): `<parent>`; a name
/// without such a suffix is its own parent (its stem).
pub fn parent_stem(name: &str) -> &str {
    let stem = name.rsplit_once('.').map_or(name, |(s, _)| s);
    match stem.rsplit_once('_') {
        Some((parent, n))
            if !parent.is_empty() && !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) =>
        {
            parent
        }
        _ => stem,
    }
}

/// The K-shot protocol: for each K of `ks`, `repeats` draws of K distinct photos (seeded:
/// the same seed, K and draw always pick the same photos), each trained on and scored on every
/// other photo.
#[derive(Debug, Clone, PartialEq)]
pub struct Shots {
    /// Photos labelled per run, each in `1..photos` (one photo at least stays held out).
    pub ks: Vec<usize>,
    /// Draws per K (>= 1).
    pub repeats: usize,
    /// Seed of the draws.
    pub seed: u64,
}

impl Shots {
    /// The photos draw `r` of K trains on, sorted: a seeded random K of `n`, from a generator
    /// seeded by (seed, K, r) alone, so adding a K or a draw leaves the others' photos as
    /// they were (and their finished runs reusable).
    pub fn draw(&self, n: usize, k: usize, r: usize) -> Vec<usize> {
        let key = self.seed ^ ((k as u64) << 40) ^ ((r as u64) << 20) ^ 0x006b_7368_6f74; // "kshot"
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(key);
        let mut picked = rand::seq::index::sample(&mut rng, n, k.min(n)).into_vec();
        picked.sort_unstable();
        picked
    }
}

/// Which runs a protocol trains: the photos each trains on and is scored on.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Folder name under `work` (`fold-3`, `k2-draw0`).
    pub name: String,
    /// Images trained on (indices into `photos`: every image of the drawn units).
    pub train: Vec<usize>,
    /// Images evaluated (every other one for K-shot; one unit's for leave-one-out).
    pub held: Vec<usize>,
    /// The units trained on, by name (K of them).
    pub train_units: Vec<String>,
    /// The units evaluated, by name.
    pub held_units: Vec<String>,
    /// Photos trained on, as the curve counts them (K).
    pub shots: usize,
    /// Draw number within its K (leave-one-out: the held-out photo's index).
    pub draw: usize,
}

impl FewShot {
    /// The units the protocol draws ([`Unit`]): each one's name and images (indices into
    /// `photos`, in order), in the order their first image appears.
    pub fn units(&self) -> Vec<(String, Vec<usize>)> {
        let names = (0..self.photos.len()).map(|i| (i, photo_name(&self.photos, i)));
        if self.unit == Unit::Image {
            return names.map(|(i, name)| (name, vec![i])).collect();
        }
        let mut units: Vec<(String, Vec<usize>)> = Vec::new();
        for (i, name) in names {
            let parent = parent_stem(&name);
            match units.iter_mut().find(|(k, _)| k == parent) {
                Some((_, ix)) => ix.push(i),
                None => units.push((parent.to_string(), vec![i])),
            }
        }
        units
    }

    /// The runs of the protocol, in order: checked against the photo (unit) count.
    pub fn splits(&self) -> Result<Vec<Split>, FewShotError> {
        let units = self.units();
        let n = units.len();
        if n < 2 {
            return Err(FewShotError::TooFewPhotos {
                root: self.photos.root.clone(),
                n,
            });
        }
        // A split of units as images and names.
        let split = |name: String, train: &[usize], shots: usize, draw: usize| {
            let (mut t, mut h, mut tn, mut hn) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (u, (unit, ix)) in units.iter().enumerate() {
                if train.contains(&u) {
                    t.extend_from_slice(ix);
                    tn.push(unit.clone());
                } else {
                    h.extend_from_slice(ix);
                    hn.push(unit.clone());
                }
            }
            Split {
                name,
                train: t,
                held: h,
                train_units: tn,
                held_units: hn,
                shots,
                draw,
            }
        };
        let Some(shots) = &self.shots else {
            let held: Vec<usize> = if self.only.is_empty() {
                (0..n).collect()
            } else {
                self.only.clone()
            };
            if let Some(&bad) = held.iter().find(|&&k| k >= n) {
                return Err(FewShotError::NoSuchPhoto { photo: bad, n });
            }
            return Ok(held
                .into_iter()
                .map(|k| {
                    let train: Vec<usize> = (0..n).filter(|&i| i != k).collect();
                    split(format!("fold-{k}"), &train, n - 1, k)
                })
                .collect());
        };
        if shots.repeats == 0 {
            return Err(FewShotError::NoDraws);
        }
        if shots.ks.is_empty() {
            return Err(FewShotError::NoShots);
        }
        let mut out = Vec::new();
        for &k in &shots.ks {
            if k == 0 || k >= n {
                return Err(FewShotError::BadK { k, n });
            }
            for r in 0..shots.repeats {
                out.push(split(format!("k{k}-draw{r}"), &shots.draw(n, k, r), k, r));
            }
        }
        Ok(out)
    }

    /// Runs (or resumes) every fold and evaluates it; the pooled evaluation and the
    /// learning curve at the end.
    pub fn run(&self) -> Result<FewShotReport, FewShotError> {
        let t0 = Instant::now();
        let splits = self.splits()?;
        let Some(hint) = self.run.train.tiling else {
            return Err(FewShotError::NoTiling);
        };
        let tiling = TileConfig::from_hint(&hint);
        tiling.validate()?;

        let names = self.photos.class_names.clone();
        let mut pooled = Evaluator::with_config(names.clone(), EvalConfig::default());
        // One pooled evaluator per K, in the order the Ks first appear.
        let mut per_k: Vec<(usize, Evaluator)> = Vec::new();
        let mut folds = Vec::new();
        for (i, split) in splits.iter().enumerate() {
            let at = match per_k.iter().position(|(k, _)| *k == split.shots) {
                Some(at) => at,
                None => {
                    per_k.push((
                        split.shots,
                        Evaluator::with_config(names.clone(), EvalConfig::default()),
                    ));
                    per_k.len() - 1
                }
            };
            let fold = self.fold(split, &hint, &mut [&mut pooled, &mut per_k[at].1])?;
            eprintln!(
                "run {}/{} {} (K = {}, held out {}): mAP50 {:.4}, mAP50-95 {:.4} on {} boxes",
                i + 1,
                splits.len(),
                split.name,
                split.shots,
                fold.photo,
                fold.summary.map50,
                fold.summary.map50_95,
                fold.boxes
            );
            folds.push(fold);
        }
        let curve = per_k
            .into_iter()
            .map(|(k, ev)| curve_point(k, &folds, ev.summary()))
            .collect();
        Ok(FewShotReport {
            protocol: if self.shots.is_some() {
                "k-shot"
            } else {
                "leave-one-out"
            }
            .to_string(),
            folds,
            pooled: pooled.summary(),
            curve,
            tiling,
            augment: self.augment,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// The tile sides a run trains on and the tiling its held-out photos are detected with,
    /// for a run trained on the photos `train`: the config's, or, with `[fewshot] fruit_px`,
    /// scaled so that the median labelled fruit of those photos (side `sqrt(w h)` in photo
    /// pixels) is `fruit_px` pixels at the model input: tile = median x imgsz / fruit_px
    /// (a multiple of 32, at least imgsz), training sides tile/2, 3 tile/4 and tile. The
    /// tiling goes into the run's checkpoints, so `predict --tile auto` cuts the grower's next
    /// photos the same way. Returns the cut, the tiling and the median (None without
    /// `fruit_px` or boxes).
    pub fn split_tiling(
        &self,
        train: &[usize],
        base: &TilingHint,
    ) -> (TileCut, TilingHint, Option<f64>) {
        let imgsz = self.run.train.imgsz as f64;
        let mut cut = self.cut.clone();
        cut.out_size = self.run.train.imgsz as u32;
        let fruit_px = self.run.fewshot.as_ref().and_then(|f| f.fruit_px);
        let mut sides: Vec<f64> = train
            .iter()
            .flat_map(|&i| {
                let s = &self.photos.samples[i];
                let (w, h) = (f64::from(s.width), f64::from(s.height));
                s.labels
                    .iter()
                    .map(move |l| (f64::from(l.w) * w * f64::from(l.h) * h).sqrt())
            })
            .filter(|v| v.is_finite() && *v > 0.0)
            .collect();
        sides.sort_by(f64::total_cmp);
        let (Some(px), Some(&median)) = (fruit_px, sides.get(sides.len() / 2)) else {
            return (cut, *base, None);
        };
        let max = citrus_core::bounds::MAX_IMGSZ as f64;
        let round = |v: f64, to: f64| ((v / to).round() * to).clamp(to, max);
        let tile = round(median * imgsz / f64::from(px), 32.0).max(imgsz);
        let mut train_sides: Vec<u32> = [0.5, 0.75, 1.0]
            .iter()
            .map(|f| round(tile * f, 16.0) as u32)
            .collect();
        train_sides.dedup();
        cut.sides = train_sides;
        let hint = TilingHint {
            tile: tile as u32,
            ..*base
        };
        (cut, hint, Some(median))
    }

    /// Cuts the fold's tiles (once), trains or resumes its run, evaluates the held-out photos
    /// into a fold evaluator and into each of `pooled`.
    fn fold(
        &self,
        split: &Split,
        base: &TilingHint,
        pooled: &mut [&mut Evaluator],
    ) -> Result<Fold, FewShotError> {
        let dir = self.work.join(&split.name);
        let (cut, hint, median_fruit_px) = self.split_tiling(&split.train, base);
        let tiling = &TileConfig::from_hint(&hint);
        tiling.validate()?;
        let yaml = self.tiles(Some(split), &cut, tiling, &dir)?;
        let convention = read_convention(&dir.join("tiles"))?;
        // Tiles are listed relative to the folder (maybe repeated), mixed-in images absolute.
        let train_tiles = std::fs::read_to_string(dir.join("tiles/train.txt"))
            .map(|s| {
                let tiles: std::collections::HashSet<&str> =
                    s.lines().filter(|l| !Path::new(l).is_absolute()).collect();
                tiles.len()
            })
            .unwrap_or(0);
        let (last, train_seconds) = self.train_on(&yaml, &dir, hint)?;
        let cfg = &self.run;
        let device = citrus_model::device::device(self.device.as_deref())?;
        let pc = PredictConfig {
            augment: self.augment,
            ..PredictConfig::val(cfg.train.imgsz as u32)
        };
        let mut p = Predictor::load(&last, pc, device)?;
        let mut ev = Evaluator::with_config(self.photos.class_names.clone(), EvalConfig::default());
        // Detected once, scored into the fold's own evaluation and every pooled one.
        let mut evs: Vec<&mut Evaluator> = vec![&mut ev];
        evs.extend(pooled.iter_mut().map(|e| &mut **e));
        validate_tiled(&mut p, &self.photos, &split.held, tiling, 300, &mut evs)?;
        Ok(Fold {
            photo: split.held_units.join(", "),
            shots: split.shots,
            draw: split.draw,
            trained_on: split.train_units.clone(),
            held_out: split.held_units.clone(),
            boxes: split
                .held
                .iter()
                .map(|&i| self.photos.samples[i].labels.len())
                .sum(),
            train_tiles,
            train_sides: cut.sides.clone(),
            tiling: *tiling,
            median_fruit_px,
            convention,
            weights: last,
            summary: ev.summary(),
            train_seconds,
        })
    }

    /// The release run: the same training on tiles of every photo (nothing held out, so it
    /// has no figure of its own: the protocol's pooled figure is its estimate). Returns its
    /// last weights.
    pub fn train_all(&self) -> Result<PathBuf, FewShotError> {
        let Some(base) = self.run.train.tiling else {
            return Err(FewShotError::NoReleaseTiling);
        };
        let dir = self.work.join("all");
        let all: Vec<usize> = (0..self.photos.len()).collect();
        let (cut, hint, _) = self.split_tiling(&all, &base);
        let yaml = self.tiles(None, &cut, &TileConfig::from_hint(&hint), &dir)?;
        Ok(self.train_on(&yaml, &dir, hint)?.0)
    }

    /// Trains (or resumes, or reuses when finished) the run `<dir>/run` on `yaml`, recording
    /// `tiling` in its checkpoints; its last weights and the seconds this session trained.
    fn train_on(
        &self,
        yaml: &Path,
        dir: &Path,
        tiling: TilingHint,
    ) -> Result<(PathBuf, f64), FewShotError> {
        let mut cfg = self.run.clone();
        cfg.train.tiling = Some(tiling);
        // The cut and mix are this protocol's, already in the tiles: a run records only
        // what it trains with.
        cfg.fewshot = None;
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

    /// A training set of tiles of the split's training photos (every photo without a split),
    /// with a data.yaml (train: all tiles, then the mix; val: the first [`VAL_TILES`]). Cut
    /// once; a folder that has them reuses them. `tiling`: how the run's photos are detected,
    /// for [`Convention::measure`].
    fn tiles(
        &self,
        split: Option<&Split>,
        cut: &TileCut,
        tiling: &TileConfig,
        dir: &Path,
    ) -> Result<PathBuf, FewShotError> {
        let out = dir.join("tiles");
        let yaml = out.join("data.yaml");
        if yaml.exists() {
            return Ok(yaml);
        }
        let others: Vec<usize> = match split {
            Some(s) => s.train.clone(),
            None => (0..self.photos.len()).collect(),
        };
        let written = cut_tiles(&self.photos, &others, cut, &out).map_err(|source| {
            FewShotError::CutTiles {
                out: out.clone(),
                source,
            }
        })?;
        if written.is_empty() {
            return Err(FewShotError::NoTiles { out });
        }
        let rel = |p: &PathBuf| p.strip_prefix(&out).unwrap_or(p).display().to_string();
        let tiles: String = written.iter().map(|p| rel(p) + "\n").collect();
        let list = match &self.mix {
            None => tiles,
            Some(m) => {
                let source: String = self
                    .mix_images(m, &others, tiling, &out)?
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
            citrus_core::fs::write_atomic(&out.join(name), text.as_bytes())?;
        }
        let mixed = match &self.mix {
            None => String::new(),
            Some(m) => format!(
                " Each tile listed {}x, then {} source images.",
                m.tile_repeat,
                m.samples.len()
            ),
        };
        let comment = match split {
            Some(s) if self.shots.is_none() => format!(
                "{} of a leave-one-photo-out protocol: tiles of every photo of {} but {}.",
                s.name,
                self.photos.root.display(),
                s.held_units.join(", ")
            ),
            Some(s) => format!(
                "{} of a K-shot protocol: tiles of {} photos of {}: {}.",
                s.name,
                s.shots,
                self.photos.root.display(),
                s.train_units.join(", ")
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

    /// The mix images a run trains beside its tiles: the sources' own, or with `[fewshot]
    /// match_convention` their links in `out/mix/` with boxes drawn the way the photos
    /// `train` are labelled ([`Convention`], written to `out/convention.json` and said).
    fn mix_images(
        &self,
        mix: &Mix,
        train: &[usize],
        tiling: &TileConfig,
        out: &Path,
    ) -> Result<Vec<PathBuf>, FewShotError> {
        if !self
            .run
            .fewshot
            .as_ref()
            .is_some_and(|f| f.match_convention)
        {
            return Ok(mix.samples.iter().map(|s| s.image.clone()).collect());
        }
        let start = self
            .run
            .train
            .pretrained
            .as_ref()
            .ok_or(FewShotError::ConventionNeedsStart)?;
        let device = citrus_model::device::device(self.device.as_deref())?;
        let pc = PredictConfig::val(self.run.train.imgsz as u32);
        let mut p = Predictor::load(start, pc, device)?;
        let c = Convention::measure(&mut p, &self.photos, train, tiling, mix)?;
        let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
        eprintln!(
            "convention: label/prediction side {} over {} matches on the labelled photos, {} \
             over {} on the mix: mix boxes scaled {:.3}",
            f(c.grower_ratio),
            c.grower_matches,
            f(c.source_ratio),
            c.source_matches,
            c.scale
        );
        let json = serde_json::to_vec_pretty(&c).expect("a Convention serializes");
        citrus_core::fs::write_atomic(&out.join("convention.json"), &json)?;
        convention::write_scaled_mix(mix, c.scale, &out.join("mix"))
    }
}

/// The convention a run's tiles folder recorded (`convention.json`), if it has one.
fn read_convention(tiles: &Path) -> Result<Option<Convention>, FewShotError> {
    let path = tiles.join("convention.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| FewShotError::BadConvention {
            path,
            message: e.to_string(),
        })
}

/// The file name of photo `k`.
fn photo_name(ds: &Dataset, k: usize) -> String {
    ds.samples[k]
        .image
        .file_name()
        .map_or_else(|| format!("photo {k}"), |s| s.to_string_lossy().to_string())
}

#[cfg(test)]
mod tests {
    use super::parent_stem;

    #[test]
    fn a_crop_name_gives_its_parent_photo() {
        assert_eq!(
            parent_stem("DSC_1048_17kv1r22k_10.jpg"),
            "DSC_1048_17kv1r22k"
        );
        assert_eq!(parent_stem("DSC_1048_17kv1r22k_0"), "DSC_1048_17kv1r22k");
        // No digit suffix: the stem is its own parent.
        assert_eq!(parent_stem("IMG_orange.jpg"), "IMG_orange");
        assert_eq!(parent_stem("tree.png"), "tree");
        assert_eq!(parent_stem("_7.jpg"), "_7");
        assert_eq!(parent_stem("a_.jpg"), "a_");
    }
}
