//! Why a recording could not be read.

use citrus_core::BoundsError;
use citrus_core::fs::FsError;
use std::path::{Path, PathBuf};

use super::extrinsics::ExtrinsicsError;

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The file could not be opened.
    #[error("cannot open recording {path}: {detail}")]
    Open {
        /// The recording.
        path: PathBuf,
        /// The reason.
        detail: String,
    },
    /// A recording path that is not a regular file (a folder, a FIFO, a device): refused
    /// before anything opens it, as opening a FIFO blocks until a writer comes.
    #[error("recording {0}")]
    NotAFile(FsError),
    /// Not an intact SQLite database (truncated, damaged, or another format).
    #[error("recording {path} is damaged or not a rosbag2 .db3 (truncated?): {detail}")]
    Corrupt {
        /// The recording.
        path: PathBuf,
        /// What SQLite reported.
        detail: String,
    },
    /// A recording with no stream of this kind.
    #[error(
        "recording {path} has no {stream} stream (no /device_*/sensor_*/{stream}_*/image/data topic)"
    )]
    NoStream {
        /// The recording.
        path: PathBuf,
        /// `Depth` or `Color`.
        stream: &'static str,
    },
    /// A stream without any frame.
    #[error("recording {path}: topic {topic} holds no frame")]
    NoFrames {
        /// The recording.
        path: PathBuf,
        /// The image topic.
        topic: String,
    },
    /// Information the recording lacks.
    #[error("recording {path} lacks {what} (looked in {topic})")]
    Missing {
        /// The recording.
        path: PathBuf,
        /// What is missing.
        what: &'static str,
        /// Where it was looked for.
        topic: String,
    },
    /// A message that does not decode.
    #[error("recording {path}: message {row} of {topic}: {detail}")]
    BadMessage {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The message's row id.
        row: i64,
        /// The reason.
        detail: String,
    },
    /// Intrinsics outside the accepted bounds.
    #[error("recording {path}: intrinsics of {topic}: {source}")]
    BadIntrinsics {
        /// The recording.
        path: PathBuf,
        /// The stream's topic.
        topic: String,
        /// The bound broken (boxed: it is large, and rare).
        source: Box<BoundsError>,
    },
    /// A value outside its range.
    #[error("recording {path}: {what} in {topic} is {value}, expected {range}")]
    BadValue {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The value's name.
        what: &'static str,
        /// The value as found.
        value: String,
        /// The accepted range.
        range: &'static str,
    },
    /// Extrinsics that are not a rigid transform between two streams of one camera.
    #[error("recording {path}: extrinsics in {topic}: {reason}")]
    BadExtrinsics {
        /// The recording.
        path: PathBuf,
        /// Where they were read.
        topic: String,
        /// What is wrong with them.
        reason: ExtrinsicsError,
    },
    /// A frame whose size is not its stream's.
    #[error(
        "recording {path}: frame {index} of {topic} is {width}x{height}, the stream is {sw}x{sh}"
    )]
    FrameSize {
        /// The recording.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Frame index in the stream.
        index: usize,
        /// Frame width, px.
        width: u32,
        /// Frame height, px.
        height: u32,
        /// Stream width, px.
        sw: u32,
        /// Stream height, px.
        sh: u32,
    },
    /// A ROS1 bag whose records do not hold together (truncated, damaged).
    #[error("recording {path} is a damaged ROS1 bag: at byte {at}: {detail}")]
    BadBag {
        /// The recording.
        path: PathBuf,
        /// Offset of the record at fault, bytes.
        at: u64,
        /// The reason.
        detail: String,
    },
    /// A ROS1 bag chunk compressed with a method this reader lacks (bz2).
    #[error(
        "recording {path}: the chunk at byte {at} is {compression:?}-compressed; only uncompressed and lz4 chunks are read (`rosbag decompress` converts it)"
    )]
    UnsupportedCompression {
        /// The recording.
        path: PathBuf,
        /// Offset of the chunk record, bytes.
        at: u64,
        /// The chunk's `compression` field (`lz4`, `bz2`).
        compression: String,
    },
    /// A frame index past the stream's end.
    #[error("recording {path}: {stream} frame {index} requested, the stream has {len}")]
    NoSuchFrame {
        /// The recording.
        path: PathBuf,
        /// `Depth` or `Color`.
        stream: &'static str,
        /// Requested index.
        index: usize,
        /// Frames in the stream.
        len: usize,
    },
}

impl CameraError {
    /// A refusal of citrus_core's input guard for recording `path`: an OS error (a missing
    /// file, no permission) is [`CameraError::Open`], anything else [`CameraError::NotAFile`].
    pub(crate) fn input(path: &Path, e: FsError) -> CameraError {
        match e {
            FsError::Io { source, .. } => CameraError::Open {
                path: path.to_path_buf(),
                detail: source.to_string(),
            },
            other => CameraError::NotAFile(other),
        }
    }
}
