//! The one error type of the inference layer. Errors of the crates below it (a checkpoint,
//! a file guard, a bound) are variants of their own, so a caller can branch on them without
//! downcasting; every message names the file or the value, as the binaries print it.

use std::path::PathBuf;

use citrus_core::BoundsError;
use citrus_core::fs::FsError;
use citrus_data::imageio::{DecodeError, IMAGE_EXTENSIONS};
use citrus_model::checkpoint::{CheckpointError, NAMES_KEY, TILING_KEY};
use citrus_track::TrackError;

/// Why a prediction, a tiling, a merge setting or a source could not be used.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// A setting outside its bounds (`imgsz`, `conf`, `tile`, ...).
    #[error(transparent)]
    Bounds(#[from] BoundsError),
    /// The weights could not be read or do not fit.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// An input file refused by the file guard (missing, a folder, a device, too large).
    #[error(transparent)]
    File(#[from] FsError),
    /// The input size is not a multiple of the model's largest stride.
    #[error("imgsz {imgsz} must be a positive multiple of the model's stride {stride}")]
    Stride {
        /// The size asked for.
        imgsz: u32,
        /// The model's largest stride.
        stride: u32,
    },
    /// An image with no pixels.
    #[error("empty image ({width}x{height})")]
    EmptyImage {
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
    },
    /// Not one class name per model class.
    #[error("{} class names ({}) for a model of {classes} classes", names.len(), names.join(", "))]
    NameCount {
        /// The names given.
        names: Vec<String>,
        /// The model's class count.
        classes: usize,
    },
    /// The class names a checkpoint records are not a JSON list of strings.
    #[error("{}: metadata {NAMES_KEY} is not a JSON list of strings", path.display())]
    NamesNotJson {
        /// The checkpoint.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The class names a checkpoint records do not fit its model.
    #[error("{}: {source}", path.display())]
    CheckpointNames {
        /// The checkpoint.
        path: PathBuf,
        /// What is wrong with them ([`InferError::NameCount`]).
        #[source]
        source: Box<InferError>,
    },
    /// The finest tile scale is too small to detect in.
    #[error("tile {tile} at {scales} scales halves to {finest} px, under 32")]
    TileTooFine {
        /// The coarsest tile side.
        tile: u32,
        /// The scale count.
        scales: u32,
        /// The finest side.
        finest: u32,
    },
    /// A tile overlap outside `0..1`.
    #[error("overlap {0} must be in 0..1 (a fraction of the tile)")]
    Overlap(f32),
    /// A merge threshold outside `0..=1`.
    #[error("match threshold {0} must be in 0..=1")]
    MatchThreshold(f32),
    /// A match metric that is neither `iou` nor `ios`.
    #[error("unknown match metric '{0}' (use iou or ios)")]
    UnknownMetric(String),
    /// A merge that is none of `nms`, `nmm`, `greedy-nmm`.
    #[error("unknown merge '{0}' (use nms, nmm or greedy-nmm)")]
    UnknownMerge(String),
    /// `--tile auto` on weights that record no tiling.
    #[error("--tile auto: {} records no tiling (metadata {TILING_KEY}); give --tile PX", path.display())]
    NoTiling {
        /// The weights.
        path: PathBuf,
    },
    /// An [`ImageDetector`](crate::ImageDetector) returned another number of results than
    /// it was given tiles.
    #[error("detector returned {results} results for {tiles} tiles")]
    TileCount {
        /// Results returned.
        results: usize,
        /// Tiles given.
        tiles: usize,
    },
    /// The error of a caller's own [`ImageDetector`](crate::ImageDetector) (a closure's).
    #[error(transparent)]
    Detector(Box<dyn std::error::Error + Send + Sync>),
    /// A source that does not exist.
    #[error("{} does not exist", path.display())]
    NoSource {
        /// The path given.
        path: PathBuf,
    },
    /// A source folder that cannot be listed.
    #[error("cannot list {}", path.display())]
    ListFolder {
        /// The folder.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A source folder without images.
    #[error("{}: no images ({}) in this folder", path.display(), IMAGE_EXTENSIONS.join(", "))]
    NoImages {
        /// The folder.
        path: PathBuf,
    },
    /// A source that is neither an image, a folder nor a `.txt` list.
    #[error(
        "{}: not an image ({}), a folder or a .txt list of images",
        path.display(),
        IMAGE_EXTENSIONS.join(", ")
    )]
    NotASource {
        /// The path given.
        path: PathBuf,
    },
    /// A list file that cannot be read (the file guard's refusal is the source).
    #[error("cannot read list {}", path.display())]
    ReadList {
        /// The list file.
        path: PathBuf,
        /// Why.
        #[source]
        source: FsError,
    },
    /// A list file that names no image.
    #[error("list {} names no images", path.display())]
    EmptyList {
        /// The list file.
        path: PathBuf,
    },
    /// Tracker settings out of range.
    #[error(transparent)]
    Tracker(#[from] TrackError),
    /// A tracker config file that is not TOML of [`citrus_track::TrackerConfig`]'s fields.
    #[error("{}: {source}", path.display())]
    TrackConfigParse {
        /// The file.
        path: PathBuf,
        /// The TOML error (line, column, the field it does not know).
        #[source]
        source: toml::de::Error,
    },
    /// A tracker config file with a value out of its range.
    #[error("{}: {source}", path.display())]
    TrackConfigValue {
        /// The file.
        path: PathBuf,
        /// The field and its range.
        #[source]
        source: TrackError,
    },
    /// A frame of a tracked sequence that could not be read (the error names the file): a
    /// sequence cannot skip a frame.
    #[error("frame {frame}: {source}")]
    FrameRead {
        /// The frame (from 1).
        frame: u64,
        /// Why.
        #[source]
        source: DecodeError,
    },
    /// A frame of a tracked sequence with no pixels.
    #[error("frame {frame}: {} is an empty image", path.display())]
    EmptyFrame {
        /// The frame (from 1).
        frame: u64,
        /// Its image file.
        path: PathBuf,
    },
    /// A sequence's `poses.json` that cannot be used (unreadable JSON, a pose that is not
    /// a rigid transform, frames that are not the source's images).
    #[error("{}: {why}", path.display())]
    Poses {
        /// The poses file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A frame's depth map that cannot be used.
    #[error("frame {frame}: depth map {}: {why}", path.display())]
    Depth {
        /// The frame (from 1).
        frame: u64,
        /// The depth map.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The error of the frame callback of [`crate::track::track_sequence`] (a drawing that
    /// could not be written, ...).
    #[error("frame {frame} ({}): {source}", path.display())]
    FrameCallback {
        /// The frame (from 1).
        frame: u64,
        /// Its image file.
        path: PathBuf,
        /// The callback's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}
