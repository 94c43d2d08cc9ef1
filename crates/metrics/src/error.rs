//! [`MetricsError`]: why a metrics job (a report, a plot, a COCO evaluation) failed.

use std::io;
use std::path::PathBuf;

use citrus_core::fs::FsError;

use crate::coco_json::CocoJsonError;

/// Why a metrics job failed; every variant about a file names it.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A COCO ground-truth or results file could not be loaded (the error names the file).
    #[error(transparent)]
    Coco(#[from] CocoJsonError),
    /// An input was refused or could not be read, or an output could not be written (the
    /// [`FsError`] names the path).
    #[error(transparent)]
    Fs(#[from] FsError),
    /// A folder for the outputs could not be created.
    #[error("creating {}: {source}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A report file could not be written.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A PNG could not be encoded or written.
    #[error("writing {}: {source}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's or the OS's error.
        source: image::ImageError,
    },
    /// plotters failed to draw a plot.
    #[error("{}: drawing the plot: {msg}", path.display())]
    Draw {
        /// The PNG being drawn.
        path: PathBuf,
        /// plotters' error, as text (its error type borrows the backend).
        msg: String,
    },
    /// The content of an input (a results.csv) or of a plot's data is unusable.
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The input or the plot being drawn.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// Extra `metrics.json` fields that are not a JSON object or would shadow a metric.
    #[error("{0}")]
    ExtraFields(String),
    /// A value could not be serialized to JSON.
    #[error("serializing {what}: {source}")]
    Json {
        /// What was being serialized.
        what: &'static str,
        /// serde_json's error.
        source: serde_json::Error,
    },
    /// The printed table or notes could not be written (standard output closed).
    #[error("writing the output: {0}")]
    Output(#[source] io::Error),
}
