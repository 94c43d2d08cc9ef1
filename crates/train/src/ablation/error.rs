//! [`AblationError`]: why an ablation table was refused or one of its runs failed.

use std::io;
use std::path::PathBuf;

use citrus_core::fs::FsError;
use citrus_data::DatasetError;
use citrus_model::checkpoint::CheckpointError;
use citrus_model::config::ModelConfigError;
use citrus_model::device::DeviceError;
use citrus_model::summary::SummaryError;

use crate::config::RunConfigError;
use crate::error::Error;

/// Why an ablation table was refused (a row, the base config, the data) or one of its runs
/// failed (trained, read back or measured).
#[derive(Debug, thiserror::Error)]
pub enum AblationError {
    /// The base config (with its `--set` overrides) is refused.
    #[error(transparent)]
    Config(#[from] RunConfigError),
    /// A row's run config is refused at the table's settings.
    #[error("row {key} ({config})")]
    RowConfig {
        /// The row's key.
        key: &'static str,
        /// Its model config, relative to the configs folder.
        config: &'static str,
        /// Why.
        source: RunConfigError,
    },
    /// A row's model config cannot be read.
    #[error(transparent)]
    ModelConfig(#[from] ModelConfigError),
    /// `--rows` names a row the table does not have.
    #[error("row {row:?} is not in table {table}: its rows are {}", keys.join(", "))]
    UnknownRow {
        /// The key asked for.
        row: String,
        /// The table.
        table: &'static str,
        /// The table's keys.
        keys: Vec<&'static str>,
    },
    /// The table needs a test split: the synthetic orchard of the base config has none.
    #[error(
        "{}: [train.synth] test_fraction is 0: the synthetic orchard would have no test split",
        base.display()
    )]
    SyntheticNoTest {
        /// The base config.
        base: PathBuf,
    },
    /// The table needs a test split: the dataset has none.
    #[error("{data} has no test split to evaluate on")]
    NoTestSplit {
        /// The data.yaml.
        data: String,
    },
    /// A finished run folder has no `config.toml`.
    #[error("{} is missing from a finished run", path.display())]
    MissingConfig {
        /// The missing `config.toml`.
        path: PathBuf,
    },
    /// A run folder left by an earlier call was trained with other settings.
    #[error(
        "{} was trained with other settings than this table's (data, size, epochs, base \
         config or the row's model); remove it or give another runs folder",
        dir.display()
    )]
    OtherSettings {
        /// The run folder.
        dir: PathBuf,
    },
    /// A run's `config.toml` does not parse.
    #[error("bad {}", path.display())]
    BadConfig {
        /// The file.
        path: PathBuf,
        /// toml's error.
        source: toml::de::Error,
    },
    /// A run's `ablation.json` or its test `metrics.json` does not parse.
    #[error("bad {}", path.display())]
    BadJson {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        source: serde_json::Error,
    },
    /// A run config could not be serialized to TOML (to compare two).
    #[error(transparent)]
    SerializeConfig(toml::ser::Error),
    /// The trainer wrote its run somewhere else than the table's folder for it.
    #[error("the trainer wrote {} instead of {}", got.display(), want.display())]
    WrongRunDir {
        /// Where it wrote.
        got: PathBuf,
        /// The table's folder for the run.
        want: PathBuf,
    },
    /// A finished run has no test report.
    #[error("{} is missing: the dataset needs a test split", path.display())]
    MissingReport {
        /// The `test/metrics.json`.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A test report lacks a figure.
    #[error("{}: no number `{what}`", path.display())]
    NoNumber {
        /// The `test/metrics.json`.
        path: PathBuf,
        /// The figure's key.
        what: &'static str,
    },
    /// A run's `results.csv` cannot be read.
    #[error("cannot read {}", path.display())]
    ReadCsv {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A run's `results.csv` lacks a column.
    #[error("{}: no column {name}", path.display())]
    NoColumn {
        /// The file.
        path: PathBuf,
        /// The column.
        name: &'static str,
    },
    /// A row of a run's `results.csv` lacks a number.
    #[error("{}:{line}: bad row", path.display())]
    BadRow {
        /// The file.
        path: PathBuf,
        /// The line, 1-based.
        line: usize,
    },
    /// A run's `results.csv` has no epoch row.
    #[error("{} has no epoch rows", path.display())]
    NoEpochRows {
        /// The file.
        path: PathBuf,
    },
    /// A run folder with no finished epoch could not be removed to start it over.
    #[error("cannot remove {}", path.display())]
    Remove {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The output folder could not be created.
    #[error("cannot create {}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A run's training failed.
    #[error(transparent)]
    Train(#[from] Error),
    /// The dataset's yaml cannot be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The backend named by `--device` is not available.
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// A run's best weights cannot be loaded.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A model's size cannot be measured at the table's image size.
    #[error(transparent)]
    Summary(#[from] SummaryError),
    /// An output could not be written.
    #[error(transparent)]
    Fs(#[from] FsError),
    /// A result could not be serialized to JSON.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

impl AblationError {
    /// The run-config error in this, if there is one: the base config or a row's config is
    /// refused at the table's settings (the binary exits 2 on it).
    pub fn run_config(&self) -> Option<&RunConfigError> {
        match self {
            Self::Config(e) | Self::RowConfig { source: e, .. } => Some(e),
            Self::Train(e) => e.run_config(),
            _ => None,
        }
    }
}
