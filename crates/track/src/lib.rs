//! citrus-track: following fruit through the frames, so a row's fruit are counted once and
//! the picking robot targets each fruit once.
//!
//! - [`Tracker`] ([`byte`]): ByteTrack's two-stage association (high-score detections
//!   first, then low-score ones to keep tracks alive), a Kalman filter per box
//!   ([`kalman`]), birth and death rules, and a 3D mode: where detections carry a world
//!   position, distance gates and joins the association cost, and a fruit that left the view
//!   is re-identified by where it is.
//! - [`assign`]: the linear assignment solver (scipy's pairs, ties included) and the gated
//!   assignment trackers use; the MOT metrics use it too.
//! - [`TrackSummary`] and [`count`] ([`summary`]): per track first and last frame, frames
//!   seen, best box, position; the fruit count as the tracks seen long enough, and
//!   along the row ([`count_by_segment`]).
//! - [`View`] ([`view`]): a frame's camera, when known, so tracks with a position are
//!   predicted where they project (camera-motion compensation from the poses).
//! - [`TrackerConfig`] ([`config`]): ultralytics' `bytetrack.yaml` defaults, serde-ready.
//!
//! No tensor library and no image codec: boxes in, ids out.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod assign;
pub mod byte;
pub mod config;
mod error;
pub mod kalman;
pub mod summary;
pub mod view;

pub use byte::{Det, TrackOut, Tracker};
pub use config::{Track3dConfig, TrackerConfig};
pub use error::TrackError;
pub use summary::{SegmentCount, TrackSummary, count, count_by_segment, join_fragments};
pub use view::View;
