//! [`FewShotError`]: why a few-shot protocol was refused or one of its runs failed.

use std::path::PathBuf;

use citrus_core::fs::FsError;
use citrus_data::DatasetError;
use citrus_infer::InferError;
use citrus_model::device::DeviceError;

use crate::config::RunConfigError;
use crate::error::Error;

/// Why a few-shot protocol was refused (before any work: [`super::FewShot::splits`]) or one
/// of its runs failed.
#[derive(Debug, thiserror::Error)]
pub enum FewShotError {
    /// Fewer than two photos (units): none would be left to score.
    #[error(
        "a few-shot protocol needs at least 2 photos (one to train, one to score), {} has {n}",
        root.display()
    )]
    TooFewPhotos {
        /// The photos' folder.
        root: PathBuf,
        /// Photos (units) it has.
        n: usize,
    },
    /// A leave-one-out photo to hold out that does not exist.
    #[error("photo {photo} held out, but there are only {n} (0..{})", n - 1)]
    NoSuchPhoto {
        /// The index asked for.
        photo: usize,
        /// Photos (units) there are.
        n: usize,
    },
    /// `--repeats 0`.
    #[error("--repeats 0: at least one draw per K")]
    NoDraws,
    /// `--shots` with no K.
    #[error("--shots lists no K")]
    NoShots,
    /// A K that leaves no photo to score, or 0.
    #[error(
        "--shots {k}: with {n} photos, K must be 1..{} (one photo at least is held out)",
        n - 1
    )]
    BadK {
        /// The K.
        k: usize,
        /// Photos (units) there are.
        n: usize,
    },
    /// The run config has no `[train.tiling]` to cut the held-out photos with.
    #[error("the run config has no [train.tiling]: how to cut a held-out photo")]
    NoTiling,
    /// The run config has no `[train.tiling]` to cut the release run's photos with.
    #[error("the run config has no [train.tiling]: how to cut a photo")]
    NoReleaseTiling,
    /// The training photos could not be cut into tiles.
    #[error("cutting the tiles into {}", out.display())]
    CutTiles {
        /// The tiles' folder.
        out: PathBuf,
        /// Why.
        source: DatasetError,
    },
    /// The training photos gave no tile with a box.
    #[error("{}: the photos gave no tile with a box", out.display())]
    NoTiles {
        /// The tiles' folder.
        out: PathBuf,
    },
    /// `[fewshot] match_convention` without `[train] pretrained`: no start model to measure
    /// the conventions with.
    #[error(
        "[fewshot] match_convention needs [train] pretrained: the start model measures the \
         grower's and the mix's label conventions"
    )]
    ConventionNeedsStart,
    /// A mix image's link (or copy) or folder for the grower's convention could not be made.
    #[error("writing the convention-matched mix at {}", path.display())]
    MixCopy {
        /// The link or folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A run's `convention.json` (written by this protocol) does not parse.
    #[error("{}: {message} (delete the run's tiles folder to cut it again)", path.display())]
    BadConvention {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A run's training, resume or tiled evaluation failed.
    #[error(transparent)]
    Train(#[from] Error),
    /// The tiling is refused, or a run's weights cannot be loaded for detection.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// The backend named by `--device` is not available.
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// A run's data.yaml could not be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A tile list could not be written.
    #[error(transparent)]
    Fs(#[from] FsError),
}

impl FewShotError {
    /// The run-config error in this, if there is one: a run's settings are refused (the
    /// binary exits 2 on it).
    pub fn run_config(&self) -> Option<&RunConfigError> {
        match self {
            Self::Train(e) => e.run_config(),
            _ => None,
        }
    }
}
