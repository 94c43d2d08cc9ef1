//! What both recording formats share: a stream's topics, its frames before decoding, and
//! the checks of intrinsics and extrinsics. Used by `reader` (rosbag2) and [`super::ros1`].

use citrus_core::camera::Intrinsics;
use std::collections::HashMap;
use std::path::Path;

use super::error::CameraError;
use super::extrinsics::Extrinsics;
use super::msgs::StreamIntrinsics;
use crate::localization::validate_intrinsics;

/// One frame of a stream, not yet decoded.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameRef {
    /// The message's row in the bag.
    pub row: i64,
    /// Bag (recording) time, ns since the recording started.
    pub record_time_ns: i64,
    /// The device's frame timestamp, ms (the bag time where the metadata lacks it).
    pub timestamp_ms: f64,
    /// The device's frame number, where the metadata has it.
    pub frame_number: Option<u64>,
}

/// One image stream's topics.
#[derive(Debug, Clone)]
pub(crate) struct Stream {
    /// `/device_0/sensor_0` .
    pub(crate) sensor: String,
    /// `/device_0/sensor_0/Depth_0` .
    pub(crate) base: String,
    /// The image topic.
    pub(crate) topic: String,
    pub(crate) topic_id: i64,
    pub(crate) compressed: bool,
}

/// The stream's extrinsics topic `<stream>/tf/<ref>` (the first by name when there are
/// several), and the prefix before `<ref>`.
pub(crate) fn tf_topic<'a>(
    topics: &'a HashMap<String, i64>,
    s: &Stream,
) -> (Option<&'a String>, String) {
    let prefix = format!("{}/tf/", s.base);
    let first = topics.keys().filter(|n| n.starts_with(&prefix)).min();
    (first, prefix)
}

/// A stream's intrinsics with the recording's depth units, checked (`topic` is where they
/// were read, for the error).
pub(crate) fn checked_intrinsics(
    path: &Path,
    topic: String,
    k: StreamIntrinsics,
    depth_units_m: f64,
) -> Result<Intrinsics, CameraError> {
    let k = Intrinsics {
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        depth_scale: depth_units_m,
    };
    validate_intrinsics(&k, "").map_err(|source| CameraError::BadIntrinsics {
        path: path.to_path_buf(),
        topic,
        source: Box::new(source),
    })?;
    Ok(k)
}

/// Depth-to-colour extrinsics from both streams' `(reference, reference-to-stream)`:
/// depth -> reference -> colour; both must name the same reference stream.
pub(crate) fn depth_to_color(
    path: &Path,
    (color, tc): (&Stream, &(String, Extrinsics)),
    (depth, td): (&Stream, &(String, Extrinsics)),
) -> Result<Extrinsics, CameraError> {
    if tc.0 != td.0 {
        return Err(CameraError::Missing {
            path: path.to_path_buf(),
            what: "extrinsics of both streams to one reference stream",
            topic: format!("{}/tf/{} and {}/tf/{}", color.base, tc.0, depth.base, td.0),
        });
    }
    Ok(tc.1.after(&td.1.inverse()))
}

/// The first (`/device_0` before `/device_1`, ...) `<kind>_N/image/data[/compressed*]` topic.
pub(crate) fn find_stream(topics: &HashMap<String, i64>, kind: &str) -> Option<Stream> {
    let mut found: Vec<Stream> = topics
        .iter()
        .filter_map(|(name, &id)| {
            let parts: Vec<&str> = name.split('/').collect();
            // ["", "device_0", "sensor_1", "Color_0", "image", "data", ("compressed")?]
            let ok = parts.len() >= 6
                && parts[0].is_empty()
                && parts[1].starts_with("device_")
                && parts[2].starts_with("sensor_")
                && parts[3]
                    .strip_prefix(kind)
                    .is_some_and(|r| r.starts_with('_'))
                && parts[4] == "image"
                && parts[5] == "data";
            let compressed = match parts.get(6..) {
                Some([]) => false,
                Some(["compressed"]) | Some(["compressedDepth"]) => true,
                _ => return None,
            };
            ok.then(|| Stream {
                sensor: parts[..3].join("/"),
                base: parts[..4].join("/"),
                topic: name.clone(),
                topic_id: id,
                compressed,
            })
        })
        .collect();
    found.sort_by(|a, b| a.topic.cmp(&b.topic));
    found.into_iter().next()
}
