//! RealSense recordings as librealsense writes them: the ROS1 `.bag` of older RealSense
//! Viewers ([`bag`], [`ros1`]; chosen by its `#ROSBAG V2.0` magic line) or (2.57+) a
//! rosbag2 SQLite `.db3`
//! (tables `topics` and `messages`, CDR-serialized ROS 2 messages, read by [`cdr`] and
//! [`msgs`]). What is read, verified against recordings pyrealsense2 2.59.1 itself wrote
//! (`crates/deploy/tests/realsense/make_fixture.py`):
//!
//! - frames: `/device_0/sensor_N/<Stream>_0/image/data` (`sensor_msgs/Image`, compression
//!   off) or `.../image/data/compressed` (colour, `"rgb8; png compressed bgr8"`: an RGB PNG)
//!   and `.../image/data/compressedDepth` (depth, `"16UC1; compressedDepth png"`: a 12-byte
//!   config header, then a 16-bit grey PNG);
//! - per-frame `.../image/metadata` text (`Frame number=..;timestamp=<ms>;..`), joined to its
//!   frame by the bag timestamp both carry;
//! - intrinsics from `.../image/camera_info` (`sensor_msgs/CameraInfo`, K), else the
//!   stream's `camera_info` text (`width=..;height=..;fx=..;ppx=..;fy=..;ppy=..`);
//! - `/device_0/sensor_N/option/Depth_Units/value` (text, metres per depth unit), else the
//!   metadata's `depth_units`;
//! - extrinsics: `.../<Stream>_0/tf/<ref>` text `rotation=..;translation=..`, each the
//!   librealsense extrinsics from the reference stream to that stream (rotation
//!   column-major, metres; the depth stream is its own reference, identity). Depth to colour
//!   is then colour's after the inverse of depth's, which is what librealsense's own
//!   playback reports (`get_extrinsics_to`) for the fixture.
//!
//! Frames are decoded on demand (a minute of 640x480 at 30 fps is gigabytes decoded).
//! A damaged file (truncated, not SQLite) fails its integrity check at [`Recording::open`].
//! [`replay`] turns a recording (and a truth sidecar) into the trial's scenes.

pub mod align;
pub mod bag;
pub mod cdr;
pub mod msgs;
pub mod replay;
pub mod ros1;

mod reader;

pub use reader::{FrameRef, Recording};

use citrus_core::BoundsError;
use std::path::PathBuf;

/// A rigid transform in librealsense's convention: `p' = R p + t`, `R` column-major,
/// `t` in metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Extrinsics {
    /// Rotation, column-major 3x3.
    pub rotation: [f64; 9],
    /// Translation, m.
    pub translation_m: [f64; 3],
}

impl Extrinsics {
    /// No motion.
    pub const IDENTITY: Extrinsics = Extrinsics {
        rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        translation_m: [0.0; 3],
    };

    fn r(&self, row: usize, col: usize) -> f64 {
        self.rotation[col * 3 + row]
    }

    /// Moves a point given in millimetres.
    pub fn apply_mm(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| {
            (0..3).map(|j| self.r(i, j) * p[j]).sum::<f64>() + self.translation_m[i] * 1000.0
        })
    }

    /// The inverse transform (`R^T`, `-R^T t`).
    pub fn inverse(&self) -> Extrinsics {
        let mut rotation = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rotation[j * 3 + i] = self.r(j, i);
            }
        }
        let inv = Extrinsics {
            rotation,
            translation_m: [0.0; 3],
        };
        // No translation in `inv` yet: this is R^T t (units unchanged).
        let t = inv.apply_mm(self.translation_m);
        Extrinsics {
            rotation,
            translation_m: t.map(|x| -x),
        }
    }

    /// `self` after `first`: `p -> self(first(p))`.
    pub fn after(&self, first: &Extrinsics) -> Extrinsics {
        let mut rotation = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rotation[j * 3 + i] = (0..3).map(|k| self.r(i, k) * first.r(k, j)).sum();
            }
        }
        let t = std::array::from_fn(|i| {
            (0..3)
                .map(|k| self.r(i, k) * first.translation_m[k])
                .sum::<f64>()
                + self.translation_m[i]
        });
        Extrinsics {
            rotation,
            translation_m: t,
        }
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrinsics_compose_and_invert() {
        // 90 degrees about z (column-major: first column is the image of x = (0, 1, 0)).
        let e = Extrinsics {
            rotation: [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            translation_m: [0.01, 0.02, -0.03],
        };
        let p = e.apply_mm([1.0, 0.0, 0.0]);
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] - 21.0).abs() < 1e-12);
        let back = e.inverse().apply_mm(e.apply_mm([5.0, -7.0, 300.0]));
        for (a, b) in back.iter().zip([5.0, -7.0, 300.0]) {
            assert!((a - b).abs() < 1e-9);
        }
        let id = e.after(&e.inverse());
        for (a, b) in id.rotation.iter().zip(Extrinsics::IDENTITY.rotation) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(id.translation_m.iter().all(|t| t.abs() < 1e-12));
    }
}
