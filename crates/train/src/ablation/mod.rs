//! The papers' ablation tables, trained and measured here: every row of a [`Table`] is one
//! model config (`configs/...`, nano scale) trained with the same base settings at the same
//! budget (data, image size, epochs) for each seed, evaluated on the test split, and the
//! rows' means and spreads over seeds written as `<out>/<table>.md` and `<table>.json`.
//!
//! Row by row and seed by seed the work is resumable: a run folder
//! `<runs>/<table>/<row>-s<seed>/` whose `ablation.json` exists is finished and read back, one
//! with a `state.json` is resumed by the trainer (`--resume`), one without (an interruption
//! before its first epoch was saved) is started over. A folder trained with other settings
//! (another budget, data or base config) is refused rather than mixed into the table.
//!
//! The test figures are the trainer's final report on the best weights (`test/metrics.json`:
//! [`crate::validate`] on the test split, the function `eval` runs, into `citrus_metrics`),
//! so no metric is computed here. Params and GFLOPs come from
//! [`citrus_model::summary::summarize`] at the table's image size; train images/s is the
//! mean of the run's `results.csv` column (training only, validation left out).

mod error;

pub use error::AblationError;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use citrus_data::DataConfig;
use citrus_model::ModelConfig;
use serde::{Deserialize, Serialize};

use crate::config::{RunConfig, RunConfigError, set_flags};
use crate::trainer::{self, TrainOptions, write_atomic};

/// One row of a table: a model config, trained as the others are.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    /// Short name, also the run folder's stem.
    pub key: &'static str,
    /// The row's label in the table (the paper's).
    pub label: &'static str,
    /// The model config, relative to the configs folder.
    pub config: &'static str,
}

/// The two papers' tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// AC-YOLO's Table 3: YOLOv4 -> +AC -> +Mish -> AC-YOLO.
    AcYolo,
    /// CA-YOLOv7 against YOLOv7 and its MobileNet variant.
    CaYolov7,
}

const AC_YOLO_ROWS: [Row; 4] = [
    Row {
        key: "yolov4",
        label: "YOLOv4",
        config: "ablation/yolov4-n.toml",
    },
    Row {
        key: "yolov4-ac",
        label: "+AC",
        config: "ablation/yolov4-ac-n.toml",
    },
    Row {
        key: "yolov4-ac-mish",
        label: "+AC +Mish",
        config: "ablation/yolov4-ac-mish-n.toml",
    },
    // The paper's final model: + CBAM, P2-P4 and its 3-conv PANet blocks.
    Row {
        key: "ac-yolo",
        label: "AC-YOLO (+CBAM, P2-P4)",
        config: "ac-yolo-n.toml",
    },
];

const CA_YOLOV7_ROWS: [Row; 3] = [
    Row {
        key: "yolov7",
        label: "YOLOv7",
        config: "ablation/yolov7-n.toml",
    },
    Row {
        key: "ca-yolov7",
        label: "CA-YOLOv7",
        config: "ca-yolov7-n.toml",
    },
    Row {
        key: "ca-yolov7-mobilenet",
        label: "CA-YOLOv7-MobileNet",
        config: "ablation/ca-yolov7-mobilenet-n.toml",
    },
];

impl Table {
    /// `ac-yolo` or `ca-yolov7`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "ac-yolo" => Some(Self::AcYolo),
            "ca-yolov7" => Some(Self::CaYolov7),
            _ => None,
        }
    }

    /// The table's name (its file stem).
    pub fn name(self) -> &'static str {
        match self {
            Self::AcYolo => "ac-yolo",
            Self::CaYolov7 => "ca-yolov7",
        }
    }

    /// The rows, in the paper's order.
    pub fn rows(self) -> &'static [Row] {
        match self {
            Self::AcYolo => &AC_YOLO_ROWS,
            Self::CaYolov7 => &CA_YOLOV7_ROWS,
        }
    }
}

/// What to run and where.
#[derive(Debug, Clone)]
pub struct AblationOptions {
    /// The table.
    pub table: Table,
    /// Folder of the row configs (`configs`).
    pub configs: PathBuf,
    /// The run config whose `[train]`, `[augment]` and `[loss]` every row trains with (its
    /// `[model]` is replaced by the row's).
    pub base: PathBuf,
    /// `[train] data`: a data.yaml with a test split, or `"synthetic"`.
    pub data: String,
    /// Training and evaluation input side.
    pub imgsz: usize,
    /// Epochs of every run.
    pub epochs: usize,
    /// Seeds per row: the base config's seed, +1, ...
    pub seeds: usize,
    /// Parent of the tables' run folders (`runs/ablation`).
    pub runs: PathBuf,
    /// Where `<table>.md` and `<table>.json` go (`benches/ablation`).
    pub out: PathBuf,
    /// Backend (`flex` by default).
    pub device: Option<String>,
    /// Only these rows (by key), in the table's order; all when empty.
    pub only: Vec<String>,
    /// `KEY=VALUE` overrides of the base config ([`RunConfig::from_file_with`]).
    pub sets: Vec<String>,
}

impl AblationOptions {
    /// The base run config with [`Self::sets`] applied, validated.
    pub fn base_config(&self) -> Result<RunConfig, RunConfigError> {
        RunConfig::from_file_with(&self.base, &self.sets)
    }

    /// The rows to run: the table's, filtered by [`Self::only`]. An unknown key is an error
    /// naming the table's keys.
    pub fn rows(&self) -> Result<Vec<&'static Row>, AblationError> {
        let all = self.table.rows();
        if let Some(bad) = self
            .only
            .iter()
            .find(|k| !all.iter().any(|r| r.key == k.as_str()))
        {
            return Err(AblationError::UnknownRow {
                row: bad.clone(),
                table: self.table.name(),
                keys: all.iter().map(|r| r.key).collect(),
            });
        }
        Ok(all
            .iter()
            .filter(|r| self.only.is_empty() || self.only.iter().any(|k| k == r.key))
            .collect())
    }
}

/// One trained and evaluated run: a row at one seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    /// The row's key.
    pub row: String,
    /// The training seed.
    pub seed: u64,
    /// The run folder.
    pub run_dir: PathBuf,
    /// Epochs trained.
    pub epochs: usize,
    /// Test figures of the best weights; `params`, `gflops`, `train_images_per_s` too.
    pub metrics: BTreeMap<String, f64>,
}

/// Mean and spread of one figure over a row's seeds (or a few-shot K's draws).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Stat {
    /// Mean over seeds.
    pub mean: f64,
    /// Sample standard deviation over seeds (0 for one seed).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Stat {
    /// The statistics of `values` (a row's seeds, a few-shot K's draws).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = match values.len() {
            0 | 1 => 0.0,
            k => values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (k - 1) as f64,
        };
        Self {
            mean,
            std: var.sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// A row's runs and their statistics.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RowReport {
    /// The row's key.
    pub key: String,
    /// The row's label.
    pub label: String,
    /// Its model config.
    pub config: String,
    /// One entry per seed.
    pub runs: Vec<RunResult>,
    /// Per figure (see [`FIGURES`]), over the seeds.
    pub stats: BTreeMap<String, Stat>,
}

/// A whole table: the settings it ran with and its rows.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TableReport {
    /// `ac-yolo` or `ca-yolov7`.
    pub table: String,
    /// The dataset.
    pub data: String,
    /// The base run config.
    pub base: String,
    /// Input side.
    pub imgsz: usize,
    /// Epochs per run.
    pub epochs: usize,
    /// Seeds per row.
    pub seeds: Vec<u64>,
    /// The rows, in the paper's order.
    pub rows: Vec<RowReport>,
}

/// The figures of a table, in column order: key in [`RunResult::metrics`] and column title.
pub const FIGURES: [(&str, &str); 10] = [
    ("precision", "P"),
    ("recall", "R"),
    ("map50", "mAP50"),
    ("map50_95", "mAP50-95"),
    ("ap_small", "APs"),
    ("ar_small", "ARs"),
    ("params", "Params (M)"),
    ("gflops", "GFLOPs"),
    ("train_images_per_s", "train img/s"),
    ("train_seconds", "train s"),
];

/// The run config of a row at one seed: the base config with the row's `[model]` and the
/// table's data, size, epochs, seed and run name. Validated (the size must suit every row's
/// stride).
pub fn row_config(
    opts: &AblationOptions,
    row: &Row,
    seed: u64,
) -> Result<RunConfig, AblationError> {
    let mut cfg = opts.base_config()?;
    cfg.model = ModelConfig::from_file(opts.configs.join(row.config))?;
    cfg.train.name = run_name(row, seed);
    cfg.train.data = opts.data.clone();
    cfg.train.imgsz = opts.imgsz;
    cfg.train.epochs = opts.epochs;
    cfg.train.seed = seed;
    cfg.validate().map_err(|source| AblationError::RowConfig {
        key: row.key,
        config: row.config,
        source,
    })?;
    Ok(cfg)
}

/// The base config as the report names it: its path, and the overrides applied to it.
fn base_name(opts: &AblationOptions) -> String {
    let path = opts.base.display().to_string();
    if opts.sets.is_empty() {
        path
    } else {
        format!("{path} {}", set_flags(&opts.sets))
    }
}

fn run_name(row: &Row, seed: u64) -> String {
    format!("{}-s{seed}", row.key)
}

/// The seeds of a table: the base config's seed and the next ones.
pub fn seeds(opts: &AblationOptions) -> Result<Vec<u64>, AblationError> {
    let base = opts.base_config()?.train.seed;
    Ok((0..opts.seeds as u64).map(|k| base + k).collect())
}

/// The folder holding a table's run folders.
pub fn table_runs(opts: &AblationOptions) -> PathBuf {
    opts.runs.join(opts.table.name())
}

/// Trains (or resumes, or reads back) and evaluates one row at one seed.
pub fn run_row(opts: &AblationOptions, row: &Row, seed: u64) -> Result<RunResult, AblationError> {
    let cfg = row_config(opts, row, seed)?;
    let root = table_runs(opts);
    let dir = root.join(run_name(row, seed));
    let marker = dir.join("ablation.json");
    let resume = if dir.exists() {
        check_same_settings(&dir, &cfg)?;
        if let Ok(text) = std::fs::read_to_string(&marker) {
            let done: RunResult =
                serde_json::from_str(&text).map_err(|source| AblationError::BadJson {
                    path: marker.clone(),
                    source,
                })?;
            eprintln!("{}: finished earlier, not retrained", dir.display());
            return Ok(done);
        }
        if dir.join("state.json").exists() {
            true
        } else {
            // Interrupted before its first epoch was saved: nothing to resume.
            eprintln!("{}: no finished epoch, starting it over", dir.display());
            std::fs::remove_dir_all(&dir).map_err(|source| AblationError::Remove {
                path: dir.clone(),
                source,
            })?;
            false
        }
    } else {
        false
    };
    let train_opts = TrainOptions {
        runs_root: root.clone(),
        stop_after: None,
        device: opts.device.clone(),
    };
    eprintln!(
        "== {} {} (seed {seed}): {}",
        opts.table.name(),
        row.label,
        if resume { "resuming" } else { "training" }
    );
    let outcome = trainer::train(cfg.clone(), resume.then_some(dir.as_path()), &train_opts)?;
    if outcome.run_dir != dir {
        return Err(AblationError::WrongRunDir {
            got: outcome.run_dir,
            want: dir,
        });
    }
    let result = measure(opts, row, seed, &dir, outcome.epochs_run)?;
    write_atomic(&marker, serde_json::to_string_pretty(&result)?.as_bytes())?;
    Ok(result)
}

/// A run folder left by an earlier call must hold the same settings.
fn check_same_settings(dir: &Path, cfg: &RunConfig) -> Result<(), AblationError> {
    let path = dir.join("config.toml");
    let Ok(text) = std::fs::read_to_string(&path) else {
        if dir.join("state.json").exists() || dir.join("ablation.json").exists() {
            return Err(AblationError::MissingConfig { path });
        }
        return Ok(());
    };
    let stored: RunConfig =
        toml::from_str(&text).map_err(|source| AblationError::BadConfig { path, source })?;
    let ser = |c: &RunConfig| toml::to_string(c).map_err(AblationError::SerializeConfig);
    if ser(&stored)? != ser(cfg)? {
        return Err(AblationError::OtherSettings {
            dir: dir.to_path_buf(),
        });
    }
    Ok(())
}

/// The figures of a finished run: its test report, size and speed.
fn measure(
    opts: &AblationOptions,
    row: &Row,
    seed: u64,
    dir: &Path,
    epochs: usize,
) -> Result<RunResult, AblationError> {
    let report = dir.join("test").join("metrics.json");
    let text = std::fs::read_to_string(&report).map_err(|source| AblationError::MissingReport {
        path: report.clone(),
        source,
    })?;
    let m: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| AblationError::BadJson {
            path: report.clone(),
            source,
        })?;
    let num = |v: &serde_json::Value, what: &'static str| {
        v.as_f64().ok_or_else(|| AblationError::NoNumber {
            path: report.clone(),
            what,
        })
    };
    let mut metrics = BTreeMap::new();
    for k in ["precision", "recall", "map50", "map50_95"] {
        metrics.insert(k.to_string(), num(&m[k], k)?);
    }
    metrics.insert("ap_small".into(), num(&m["coco"]["APs"], "coco.APs")?);
    metrics.insert("ar_small".into(), num(&m["coco"]["ARs"], "coco.ARs")?);
    let device = citrus_model::device::device(opts.device.as_deref())?;
    let best = dir.join("weights").join("best.safetensors");
    let model = citrus_model::checkpoint::load(&best, &device)?;
    let s = citrus_model::summary::summarize(&model, opts.imgsz, &device)?;
    metrics.insert("params".into(), s.params as f64 / 1e6);
    metrics.insert("gflops".into(), s.gflops);
    let (ips, seconds) = training_speed(&dir.join("results.csv"))?;
    metrics.insert("train_images_per_s".into(), ips);
    metrics.insert("train_seconds".into(), seconds);
    Ok(RunResult {
        row: row.key.into(),
        seed,
        run_dir: dir.to_path_buf(),
        epochs,
        metrics,
    })
}

/// Mean training images/s and total training seconds over the epochs of `results.csv`.
fn training_speed(csv: &Path) -> Result<(f64, f64), AblationError> {
    let text = std::fs::read_to_string(csv).map_err(|source| AblationError::ReadCsv {
        path: csv.to_path_buf(),
        source,
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &'static str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| AblationError::NoColumn {
                path: csv.to_path_buf(),
                name,
            })
    };
    let (ips, secs) = (col("images_per_s")?, col("epoch_s")?);
    let (mut sum_ips, mut sum_s, mut n) = (0.0, 0.0, 0usize);
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let get = |c: usize| -> Result<f64, AblationError> {
            f.get(c)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| AblationError::BadRow {
                    path: csv.to_path_buf(),
                    line: i + 2,
                })
        };
        sum_ips += get(ips)?;
        sum_s += get(secs)?;
        n += 1;
    }
    if n == 0 {
        return Err(AblationError::NoEpochRows {
            path: csv.to_path_buf(),
        });
    }
    Ok((sum_ips / n as f64, sum_s))
}

/// Runs the whole table (every row, every seed; finished runs are read back) and writes
/// `<out>/<table>.md` and `<table>.json`. Every row's config is checked before the first
/// run starts.
pub fn run_table(opts: &AblationOptions) -> Result<TableReport, AblationError> {
    let seeds = seeds(opts)?;
    let table_rows = opts.rows()?;
    for row in &table_rows {
        row_config(opts, row, seeds[0])?;
    }
    check_test_split(opts)?;
    let mut rows = Vec::new();
    for row in table_rows {
        let mut runs = Vec::new();
        for &seed in &seeds {
            runs.push(run_row(opts, row, seed)?);
        }
        let stats = FIGURES
            .iter()
            .map(|(k, _)| {
                let v: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.metrics.get(*k))
                    .copied()
                    .collect();
                (k.to_string(), Stat::of(&v))
            })
            .collect();
        rows.push(RowReport {
            key: row.key.into(),
            label: row.label.into(),
            config: row.config.into(),
            runs,
            stats,
        });
    }
    let report = TableReport {
        table: opts.table.name().into(),
        data: opts.data.clone(),
        base: base_name(opts),
        imgsz: opts.imgsz,
        epochs: opts.epochs,
        seeds,
        rows,
    };
    std::fs::create_dir_all(&opts.out).map_err(|source| AblationError::CreateDir {
        path: opts.out.clone(),
        source,
    })?;
    let stem = opts.out.join(opts.table.name());
    write_atomic(
        &stem.with_extension("json"),
        (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
    )?;
    write_atomic(&stem.with_extension("md"), markdown(&report).as_bytes())?;
    Ok(report)
}

/// A table needs a test split: checked before any training.
fn check_test_split(opts: &AblationOptions) -> Result<(), AblationError> {
    if opts.data == "synthetic" {
        let s = opts.base_config()?.train.synth;
        if s.test_fraction <= 0.0 {
            return Err(AblationError::SyntheticNoTest {
                base: opts.base.clone(),
            });
        }
        return Ok(());
    }
    let dc = DataConfig::from_yaml(&opts.data)?;
    if !dc.split_names().contains(&"test") {
        return Err(AblationError::NoTestSplit {
            data: opts.data.clone(),
        });
    }
    Ok(())
}

/// The table as Markdown: one line per row, `mean ± std` over seeds.
pub fn markdown(r: &TableReport) -> String {
    let over = match r.seeds.len() {
        1 => "one seed".to_string(),
        n => format!("mean ± sample std over {n} seeds"),
    };
    let mut s = format!(
        "# {} ablation\n\nData `{}`, {} px, {} epochs per run, seeds {:?}, base config `{}`. \
         Test split, best weights (by val fitness); {over}. APs/ARs: COCO small-area \
         (< 32² px) AP and AR (-1: no small box in the test split). Params and GFLOPs at {} \
         px; train img/s: training only (validation left out).\n\n",
        r.table, r.data, r.imgsz, r.epochs, r.seeds, r.base, r.imgsz
    );
    s.push_str("| row |");
    for (_, title) in FIGURES {
        s.push_str(&format!(" {title} |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(FIGURES.len()));
    s.push('\n');
    for row in &r.rows {
        s.push_str(&format!("| {} |", row.label));
        for (k, _) in FIGURES {
            let cell = match row.stats.get(k) {
                Some(st) => {
                    let digits = match k {
                        "params" | "gflops" => 2,
                        "train_images_per_s" | "train_seconds" => 1,
                        _ => 3,
                    };
                    if r.seeds.len() > 1 {
                        format!("{:.d$} ± {:.d$}", st.mean, st.std, d = digits)
                    } else {
                        format!("{:.d$}", st.mean, d = digits)
                    }
                }
                None => "–".into(),
            };
            s.push_str(&format!(" {cell} |"));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_are_mean_and_sample_std() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!((s.mean, s.min, s.max), (2.5, 1.0, 4.0));
        assert!((s.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(Stat::of(&[0.7]).std, 0.0);
    }

    #[test]
    fn every_row_config_exists_and_is_nano() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for table in [Table::AcYolo, Table::CaYolov7] {
            for row in table.rows() {
                let m = ModelConfig::from_file(configs.join(row.config)).unwrap();
                assert!(m.width <= 0.25 && m.depth <= 0.5, "{}: {m:?}", row.config);
            }
            assert_eq!(Table::parse(table.name()), Some(table));
        }
    }

    #[test]
    fn rows_filter_keeps_table_order_and_refuses_unknown_keys() {
        let opts = |only: &[&str]| AblationOptions {
            table: Table::CaYolov7,
            configs: "configs".into(),
            base: "configs/applebbch81.toml".into(),
            data: "synthetic".into(),
            imgsz: 64,
            epochs: 1,
            seeds: 1,
            runs: "runs".into(),
            out: "out".into(),
            device: None,
            only: only.iter().map(|k| k.to_string()).collect(),
            sets: vec![],
        };
        let keys = |o: &AblationOptions| -> Vec<&'static str> {
            o.rows().unwrap().iter().map(|r| r.key).collect()
        };
        assert_eq!(keys(&opts(&[])).len(), 3);
        assert_eq!(
            keys(&opts(&["ca-yolov7-mobilenet", "yolov7"])),
            ["yolov7", "ca-yolov7-mobilenet"]
        );
        let err = opts(&["yolov4"]).rows().unwrap_err().to_string();
        assert!(
            err.contains("\"yolov4\"") && err.contains("ca-yolov7-mobilenet"),
            "{err}"
        );
    }
}
