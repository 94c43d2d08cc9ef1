//! [`Error`]: why a training session (its setup, an epoch, a save, the final report), a
//! resume or a validation failed. The few-shot protocol and the ablation tables have their
//! own ([`crate::fewshot::FewShotError`], [`crate::ablation::AblationError`]), which wrap this
//! one when a run they train fails.
//!
//! Every variant prints what the trainer always printed: a message naming the file, the
//! epoch or the value, with the underlying error as its [`source`](std::error::Error::source),
//! so `citrus_core::cli::format_error` prints the whole chain on one line.

use std::io;
use std::path::PathBuf;

use citrus_core::BoundsError;
use citrus_core::fs::FsError;
use citrus_data::synth::SynthError;
use citrus_data::{DatasetError, LoaderError};
use citrus_infer::InferError;
use citrus_metrics::MetricsError;
use citrus_model::checkpoint::CheckpointError;
use citrus_model::device::DeviceError;
use citrus_model::precision::PrecisionError;
use citrus_model::weights::WeightsError;

use crate::config::RunConfigError;
use crate::trainer::{Interrupted, ResumeError};

/// Why a training session, a resume or a validation failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The run's settings are refused (the config, an override, the class count, the memory
    /// a step needs): the user's input, exit 2 in the binaries ([`Error::run_config`]).
    #[error(transparent)]
    Config(#[from] RunConfigError),
    /// A run name that is not one folder name.
    #[error(transparent)]
    Name(#[from] BoundsError),
    /// The files of a run folder disagree with each other (found before a resume does any
    /// work).
    #[error(transparent)]
    Resume(#[from] ResumeError),
    /// `--resume` of a folder with no `state.json`.
    #[error("{} has no state.json to resume from", dir.display())]
    NoState {
        /// The folder.
        dir: PathBuf,
    },
    /// Every numbered folder of a run name exists.
    #[error(
        "{} to {}{max} all exist: choose another train.name",
        path.display(),
        path.display()
    )]
    NamesTaken {
        /// `runs/<name>`, the first one tried.
        path: PathBuf,
        /// The last number tried.
        max: u64,
    },
    /// A signal stopped the run at a safe point; it is resumable.
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
    /// The Ctrl-C / SIGTERM handler could not be installed.
    #[error("cannot install the interrupt handler: {error}")]
    InterruptHandler {
        /// ctrlc's error.
        error: ctrlc::Error,
    },
    /// A split of the run's dataset with no usable sample.
    #[error("split `{split}` of {} has no usable samples", yaml.display())]
    EmptySplit {
        /// The split's name.
        split: String,
        /// The data.yaml.
        yaml: PathBuf,
    },
    /// The dataset's yaml or one of its splits cannot be used.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A batch loader could not be built or reconfigured.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// The built-in synthetic orchard could not be generated.
    #[error(transparent)]
    Synth(#[from] SynthError),
    /// An outdated synthetic orchard could not be removed before regenerating it.
    #[error("cannot clear {}", path.display())]
    Clear {
        /// Its folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// No image of a split being detected in tiles could be decoded.
    #[error("no image of split `{split}` could be read")]
    NoImageRead {
        /// The split's name.
        split: String,
    },
    /// The backend named by `--device` is not available.
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// `train.precision` is not supported on the device.
    #[error("train.precision")]
    Precision(#[source] PrecisionError),
    /// `train.pretrained` could not be loaded into the model.
    #[error("train.pretrained = {}", path.display())]
    Pretrained {
        /// The weights file.
        path: PathBuf,
        /// Why.
        source: WeightsError,
    },
    /// A checkpoint (EMA weights, `best`, `last`) could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A parameter-group pattern of the optimizer or the schedule is refused (burn's error,
    /// as its `Debug` text).
    #[error("{0}")]
    ParamGroup(String),
    /// A training checkpoint's weights or optimizer state could not be loaded.
    #[error("cannot load {}: {msg}", path.display())]
    Load {
        /// The file.
        path: PathBuf,
        /// burn's error, as text.
        msg: String,
    },
    /// A training checkpoint's weights or optimizer state could not be saved.
    #[error("cannot save {}: {msg}", path.display())]
    Save {
        /// The file.
        path: PathBuf,
        /// burn's error, as text.
        msg: String,
    },
    /// A checkpoint being resumed holds a NaN or an infinity.
    #[error("{}: tensor {tensor} holds NaN or infinite values", path.display())]
    NonFiniteCheckpoint {
        /// The checkpoint's weights.
        path: PathBuf,
        /// The first tensor at fault.
        tensor: String,
    },
    /// Too many batches in a row had a non-finite loss.
    #[error(
        "epoch {epoch}: {in_a_row} batches in a row had a non-finite loss: training diverged \
         (check lr0, the [loss] gains and the labels)"
    )]
    Diverged {
        /// The epoch, 1-based.
        epoch: usize,
        /// Batches skipped in a row.
        in_a_row: usize,
    },
    /// An epoch's weights hold a NaN or an infinity: nothing of them is saved.
    #[error(
        "epoch {epoch}: the {what} weights hold NaN or infinite values (first: {tensor}); \
         not saved, the last saved epoch is {saved}"
    )]
    NonFiniteWeights {
        /// The epoch, 1-based.
        epoch: usize,
        /// `training` or `EMA`.
        what: &'static str,
        /// The first tensor at fault.
        tensor: String,
        /// Epochs saved.
        saved: usize,
    },
    /// An input was refused or could not be read, or an output could not be written (the
    /// [`FsError`] names the path).
    #[error(transparent)]
    Fs(#[from] FsError),
    /// A folder could not be created.
    #[error("cannot create {}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A stale file or folder could not be removed.
    #[error("cannot remove {}", path.display())]
    Remove {
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A checkpoint folder an interruption left unfinished could not be removed.
    #[error("cannot remove the unfinished checkpoint {}", path.display())]
    RemoveUnfinished {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// An epoch's checkpoint folder could not be renamed into place.
    #[error("cannot move {} into place", path.display())]
    Rename {
        /// Where it was to go.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A file could not be opened for appending.
    #[error("cannot open {}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A row could not be appended (the OS error is the message, as it always was).
    #[error("{source}")]
    Append {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A written file could not be flushed to the disk.
    #[error("cannot sync {}", path.display())]
    Sync {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A value could not be serialized to JSON.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The run config could not be serialized to TOML.
    #[error("cannot serialize the run config")]
    SerializeConfig(#[source] toml::ser::Error),
    /// A report, a plot or a contact sheet could not be written.
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// Tiled detection refused its settings or failed.
    #[error(transparent)]
    Infer(#[from] InferError),
}

impl Error {
    /// The run-config error this is, if it is one: a setting the user gave is refused (the
    /// binaries exit 2 on it).
    pub fn run_config(&self) -> Option<&RunConfigError> {
        match self {
            Self::Config(e) => Some(e),
            _ => None,
        }
    }
}

/// The error and its causes joined by `: `, as the binaries print them (without their
/// dedup of repeated causes): for tests that check the words.
#[cfg(test)]
pub(crate) fn chain_text(e: &dyn std::error::Error) -> String {
    let mut parts = vec![e.to_string()];
    let mut next = e.source();
    while let Some(c) = next {
        parts.push(c.to_string());
        next = c.source();
    }
    parts.join(": ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ablation::AblationError;
    use crate::fewshot::FewShotError;

    fn refused() -> RunConfigError {
        RunConfigError::Set("x".into())
    }

    /// What the binaries exit 2 on: a run-config error however deep it is wrapped, and
    /// nothing else (a bad run name at `RunDir::create` stays a runtime error, as it was).
    #[test]
    fn run_config_finds_the_settings_errors_only() {
        assert!(Error::Config(refused()).run_config().is_some());
        let name = BoundsError::Rule {
            name: "train.name".into(),
            rule: "one folder".into(),
        };
        assert!(Error::Name(name).run_config().is_none());
        assert!(
            FewShotError::Train(Error::Config(refused()))
                .run_config()
                .is_some()
        );
        assert!(FewShotError::NoShots.run_config().is_none());
        let row = AblationError::RowConfig {
            key: "yolov7",
            config: "ablation/yolov7-n.toml",
            source: refused(),
        };
        assert!(row.run_config().is_some());
        assert!(
            AblationError::Train(Error::Config(refused()))
                .run_config()
                .is_some()
        );
        assert!(AblationError::Config(refused()).run_config().is_some());
        let other = AblationError::NoTestSplit { data: "d".into() };
        assert!(other.run_config().is_none());
    }

    /// A context keeps its cause as the source (a message that is its cause, as `Append`'s,
    /// prints once: the binaries' printer drops a cause its message already ends with).
    #[test]
    fn contexts_keep_their_cause() {
        let io = || io::Error::other("disk full");
        let e = Error::CreateDir {
            path: "runs/x".into(),
            source: io(),
        };
        assert_eq!(chain_text(&e), "cannot create runs/x: disk full");
        let e = Error::Append {
            path: "runs/x/results.csv".into(),
            source: io(),
        };
        assert_eq!(chain_text(&e), "disk full: disk full");
        let e = Error::Precision(PrecisionError::NotOnThisDevice("Wgpu".into()));
        assert!(
            chain_text(&e).starts_with("train.precision: --precision bf16"),
            "{e:?}"
        );
    }
}
