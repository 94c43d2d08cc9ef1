//! [`SynthError`]: why a synthetic dataset was not written (v1's [`super::write_dataset`] and
//! v2's [`super::v2::generate`]). Every message about a file names it; the cause (the OS's,
//! the encoder's, the settings' check) follows in the source chain, so `citrus_core::cli`
//! prints `cannot write PATH: No space left on device`.

use std::path::PathBuf;

use citrus_core::BoundsError;

use crate::error::DatasetError;
use crate::imageio::SaveError;

/// A synthetic dataset that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The options failed their check (`what`: "scene settings", "synth v2 settings").
    #[error("{what}")]
    Settings {
        /// Which settings.
        what: &'static str,
        /// The field and its bound.
        #[source]
        source: BoundsError,
    },
    /// v1 asked for no image.
    #[error("images = 0: a dataset needs at least one image")]
    NoImages,
    /// v1's split fractions do not make a partition.
    #[error("val fraction {val} and test fraction {test} must be in [0, 1] and sum to at most 1")]
    Fractions {
        /// The val fraction.
        val: f64,
        /// The test fraction.
        test: f64,
    },
    /// An output folder could not be created.
    #[error("cannot create {}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A label, truth or list file could not be written.
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A depth PNG could not be written.
    #[error("cannot write {}", path.display())]
    Depth {
        /// The file.
        path: PathBuf,
        /// The encoder's (or the OS's) error.
        #[source]
        source: image::ImageError,
    },
    /// A rendered depth map does not fill the image it is written as (a renderer bug).
    #[error("depth buffer size")]
    DepthSize {
        /// The depth PNG.
        path: PathBuf,
        /// Its width and height, px.
        size: [usize; 2],
    },
    /// An RGB image could not be written.
    #[error(transparent)]
    Image(#[from] SaveError),
    /// A truth file could not be serialized.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The `data.yaml` could not be written.
    #[error(transparent)]
    Yaml(#[from] DatasetError),
}

impl SynthError {
    pub(crate) fn write(path: PathBuf) -> impl FnOnce(std::io::Error) -> SynthError {
        move |source| SynthError::Write { path, source }
    }

    pub(crate) fn create_dir(path: PathBuf) -> impl FnOnce(std::io::Error) -> SynthError {
        move |source| SynthError::CreateDir { path, source }
    }
}
