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
//!   playback reports (`get_extrinsics_to`) for the fixture. Each stream's must be a rigid
//!   transform ([`Extrinsics::validate`]: orthonormal, not mirrored, at most 10 m).
//!
//! Frames are decoded on demand (a minute of 640x480 at 30 fps is gigabytes decoded).
//! A damaged file (truncated, not SQLite) fails its integrity check at [`Recording::open`].
//! A path that is not a regular file (a FIFO, a folder) is refused before it is opened
//! (citrus_core's input guard), and a `.db3` is opened read-only and immutable: reading a
//! WAL-mode recording writes no `-shm`/`-wal` beside it.
//!
//! Modules, each using only those before it: [`extrinsics`], [`error`]; [`bag`] (ROS1
//! records), [`cdr`] -> [`msgs`]; [`align`]; [`stream`] (topics, streams and the checks both
//! formats share) -> [`ros1`] -> `reader` ([`Recording`]). citrus-deploy's `replay` turns a
//! recording (and a truth sidecar) into the trial's scenes.

pub mod align;
pub mod bag;
pub mod cdr;
pub mod msgs;
pub mod ros1;

pub mod error;
pub mod extrinsics;
mod reader;
pub mod stream;

pub use error::CameraError;
pub use extrinsics::Extrinsics;
pub use reader::Recording;
pub use stream::FrameRef;
