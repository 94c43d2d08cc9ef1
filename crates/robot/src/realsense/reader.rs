//! Opening a RealSense recording and reading its frames: a rosbag2 `.db3` (layout in the
//! parent module's docs) or, by its magic line, a ROS1 `.bag` ([`super::ros1`]).

use citrus_core::camera::Intrinsics;
use rusqlite::{Connection, OpenFlags, OptionalExtension};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::error::CameraError;
use super::extrinsics::Extrinsics;
use super::msgs::{self, Pixels, StreamIntrinsics};
use super::stream::{FrameRef, Stream, checked_intrinsics, depth_to_color, find_stream, tf_topic};
use super::{align, cdr};
use crate::localization::DepthImage;

/// Where the messages are: SQLite (`.db3`) or a ROS1 bag.
enum Source {
    Db3(Connection),
    Bag(super::bag::Bag),
}

/// An opened recording: both streams' intrinsics, the depth units, the depth-to-colour
/// extrinsics and the frame lists; frames decode on demand.
pub struct Recording {
    path: PathBuf,
    source: Source,
    topics: HashMap<String, i64>,
    color_stream: Stream,
    depth_stream: Stream,
    /// Colour intrinsics; `depth_scale` is the recording's depth units (aligned depth is in
    /// the colour grid, in those units).
    pub color: Intrinsics,
    /// Depth intrinsics; `depth_scale` is the recording's depth units.
    pub depth: Intrinsics,
    /// Metres per depth unit (`Depth_Units`).
    pub depth_units_m: f64,
    /// Depth camera frame to colour camera frame.
    pub depth_to_color: Extrinsics,
    /// Colour frames in bag-time order.
    pub color_frames: Vec<FrameRef>,
    /// Depth frames in bag-time order.
    pub depth_frames: Vec<FrameRef>,
    pairs: Vec<(usize, usize)>,
}

type Sql<T> = Result<T, rusqlite::Error>;

impl Recording {
    /// Opens and checks a recording: SQLite integrity, both streams, their intrinsics,
    /// the depth units and the extrinsics. Frames are listed, not decoded.
    pub fn open(path: &Path) -> Result<Recording, CameraError> {
        let p = path.to_path_buf();
        // Checked before anything opens it (a FIFO would block the open, a folder reach
        // SQLite as "disk I/O error"), and again on the handle the magic is read from.
        let file =
            citrus_core::fs::open_input(path, u64::MAX).map_err(|e| CameraError::input(path, e))?;
        if is_ros1_bag(file) {
            return Self::open_bag(path);
        }
        // Read-only and immutable: SQLite then takes no locks and never writes `-shm` or
        // `-wal` files beside a WAL-mode recording (a plain read-only open does).
        let flags = OpenFlags::SQLITE_OPEN_READ_ONLY
            | OpenFlags::SQLITE_OPEN_URI
            | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(immutable_uri(path), flags).map_err(|e| {
            CameraError::Open {
                path: p.clone(),
                detail: e.to_string(),
            }
        })?;
        let corrupt = |e: rusqlite::Error| CameraError::Corrupt {
            path: p.clone(),
            detail: e.to_string(),
        };
        // A truncated file still opens; only reading its pages shows the damage.
        let check: String = conn
            .query_row("PRAGMA quick_check", [], |r| r.get(0))
            .map_err(corrupt)?;
        if check != "ok" {
            return Err(CameraError::Corrupt {
                path: p,
                detail: check,
            });
        }
        let topics = list_topics(&conn).map_err(corrupt)?;
        let color_stream = find_stream(&topics, "Color").ok_or_else(|| CameraError::NoStream {
            path: p.clone(),
            stream: "Color",
        })?;
        let depth_stream = find_stream(&topics, "Depth").ok_or_else(|| CameraError::NoStream {
            path: p.clone(),
            stream: "Depth",
        })?;
        let mut rec = Recording {
            path: p,
            source: Source::Db3(conn),
            topics,
            color_stream,
            depth_stream,
            color: Intrinsics::default(),
            depth: Intrinsics::default(),
            depth_units_m: 0.0,
            depth_to_color: Extrinsics::IDENTITY,
            color_frames: Vec::new(),
            depth_frames: Vec::new(),
            pairs: Vec::new(),
        };
        rec.color_frames = rec.frames(&rec.color_stream.clone())?;
        rec.depth_frames = rec.frames(&rec.depth_stream.clone())?;
        rec.pairs = pair_frames(&rec.color_frames, &rec.depth_frames);
        rec.depth_units_m = rec.depth_units()?;
        rec.color = rec.intrinsics(&rec.color_stream.clone())?;
        rec.depth = rec.intrinsics(&rec.depth_stream.clone())?;
        let tc = rec.extrinsics(&rec.color_stream.clone())?;
        let td = rec.extrinsics(&rec.depth_stream.clone())?;
        rec.depth_to_color = depth_to_color(
            &rec.path,
            (&rec.color_stream, &tc),
            (&rec.depth_stream, &td),
        )?;
        Ok(rec)
    }

    /// A ROS1 `.bag`, read by [`super::ros1`].
    fn open_bag(path: &Path) -> Result<Recording, CameraError> {
        let b = super::ros1::open(path)?;
        let pairs = pair_frames(&b.color_frames, &b.depth_frames);
        Ok(Recording {
            path: path.to_path_buf(),
            topics: b.bag.topics.clone(),
            source: Source::Bag(b.bag),
            color_stream: b.color_stream,
            depth_stream: b.depth_stream,
            color: b.color,
            depth: b.depth,
            depth_units_m: b.depth_units_m,
            depth_to_color: b.depth_to_color,
            color_frames: b.color_frames,
            depth_frames: b.depth_frames,
            pairs,
        })
    }

    /// The recording's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The SQLite connection of a `.db3` (the `.db3`-only steps of [`Recording::open`]).
    fn conn(&self) -> Result<&Connection, CameraError> {
        match &self.source {
            Source::Db3(c) => Ok(c),
            Source::Bag(_) => Err(CameraError::Corrupt {
                path: self.path.clone(),
                detail: "a ROS1 bag has no SQLite tables".into(),
            }),
        }
    }

    fn sql_err(&self, e: rusqlite::Error) -> CameraError {
        CameraError::Corrupt {
            path: self.path.clone(),
            detail: e.to_string(),
        }
    }

    fn missing(&self, what: &'static str, topic: String) -> CameraError {
        CameraError::Missing {
            path: self.path.clone(),
            what,
            topic,
        }
    }

    fn bad(&self, topic: &str, row: i64, detail: impl ToString) -> CameraError {
        CameraError::BadMessage {
            path: self.path.clone(),
            topic: topic.to_string(),
            row,
            detail: detail.to_string(),
        }
    }

    /// The first message of a topic: (row, data).
    fn first(&self, topic: &str) -> Result<Option<(i64, Vec<u8>)>, CameraError> {
        let Some(&id) = self.topics.get(topic) else {
            return Ok(None);
        };
        self.conn()?
            .query_row(
                "SELECT id, data FROM messages WHERE topic_id = ?1 ORDER BY timestamp, id LIMIT 1",
                [id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(|e| self.sql_err(e))
    }

    /// The first message of a `std_msgs/String` topic, as text.
    fn text(&self, topic: &str) -> Result<Option<String>, CameraError> {
        match self.first(topic)? {
            None => Ok(None),
            Some((row, data)) => cdr::string_msg(&data)
                .map(Some)
                .map_err(|e| self.bad(topic, row, e)),
        }
    }

    fn frames(&self, s: &Stream) -> Result<Vec<FrameRef>, CameraError> {
        // Metadata and frame share the bag timestamp.
        let mut meta: HashMap<i64, (Option<f64>, Option<u64>)> = HashMap::new();
        if let Some(&mid) = self.topics.get(&format!("{}/image/metadata", s.base)) {
            for (row, ts, data) in self.rows(mid)? {
                let text = cdr::string_msg(&data).map_err(|e| self.bad("metadata", row, e))?;
                let t = msgs::text_field(&text, "timestamp").and_then(|v| v.parse::<f64>().ok());
                let n = msgs::text_field(&text, "Frame number").and_then(|v| v.parse().ok());
                meta.insert(ts, (t.filter(|x| x.is_finite()), n));
            }
        }
        let mut stmt = self
            .conn()?
            .prepare(
                "SELECT id, timestamp FROM messages WHERE topic_id = ?1 ORDER BY timestamp, id",
            )
            .map_err(|e| self.sql_err(e))?;
        let rows: Sql<Vec<(i64, i64)>> = stmt
            .query_map([s.topic_id], |r| Ok((r.get(0)?, r.get(1)?)))
            .and_then(|it| it.collect());
        let frames: Vec<FrameRef> = rows
            .map_err(|e| self.sql_err(e))?
            .into_iter()
            .map(|(row, ts)| {
                let (t, n) = meta.get(&ts).copied().unwrap_or((None, None));
                FrameRef {
                    row,
                    record_time_ns: ts,
                    timestamp_ms: t.unwrap_or(ts as f64 / 1e6),
                    frame_number: n,
                }
            })
            .collect();
        if frames.is_empty() {
            return Err(CameraError::NoFrames {
                path: self.path.clone(),
                topic: s.topic.clone(),
            });
        }
        Ok(frames)
    }

    fn rows(&self, topic_id: i64) -> Result<Vec<(i64, i64, Vec<u8>)>, CameraError> {
        self.rows_sql(self.conn()?, topic_id)
            .map_err(|e| self.sql_err(e))
    }

    fn rows_sql(&self, conn: &Connection, topic_id: i64) -> Sql<Vec<(i64, i64, Vec<u8>)>> {
        let mut stmt = conn.prepare(
            "SELECT id, timestamp, data FROM messages WHERE topic_id = ?1 ORDER BY timestamp, id",
        )?;
        stmt.query_map([topic_id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?
            .collect()
    }

    fn depth_units(&self) -> Result<f64, CameraError> {
        let topic = format!("{}/option/Depth_Units/value", self.depth_stream.sensor);
        let text = match self.text(&topic)? {
            Some(t) => t,
            None => {
                let mt = format!("{}/image/metadata", self.depth_stream.base);
                let units = self
                    .text(&mt)?
                    .and_then(|m| msgs::text_field(&m, "depth_units").map(str::to_string));
                units.ok_or_else(|| self.missing("the depth units (Depth_Units)", topic.clone()))?
            }
        };
        match text.trim().parse::<f64>() {
            Ok(u) if u.is_finite() && (1e-6..=1.0).contains(&u) => Ok(u),
            _ => Err(CameraError::BadValue {
                path: self.path.clone(),
                topic,
                what: "Depth_Units",
                value: text,
                range: "1e-6..=1 m per unit",
            }),
        }
    }

    fn intrinsics(&self, s: &Stream) -> Result<Intrinsics, CameraError> {
        let info = format!("{}/image/camera_info", s.base);
        let k: StreamIntrinsics = match self.first(&info)? {
            Some((row, data)) => {
                msgs::decode_camera_info(&data).map_err(|e| self.bad(&info, row, e))?
            }
            None => {
                let topic = format!("{}/camera_info", s.base);
                let text = self.text(&topic)?;
                text.as_deref()
                    .and_then(msgs::intrinsics_from_text)
                    .ok_or_else(|| self.missing("the stream's intrinsics", info.clone()))?
            }
        };
        checked_intrinsics(&self.path, info, k, self.depth_units_m)
    }

    /// (reference name, reference-to-stream extrinsics) from `<stream>/tf/<ref>`.
    fn extrinsics(&self, s: &Stream) -> Result<(String, Extrinsics), CameraError> {
        let (topic, prefix) = tf_topic(&self.topics, s);
        let topic =
            topic.ok_or_else(|| self.missing("the stream's extrinsics", format!("{prefix}*")))?;
        let text = self.text(topic)?.unwrap_or_default();
        let (rotation, translation_m) =
            msgs::extrinsics_from_text(&text).ok_or_else(|| CameraError::BadValue {
                path: self.path.clone(),
                topic: topic.to_string(),
                what: "extrinsics",
                value: text.clone(),
                range: "rotation=9 numbers;translation=3 numbers",
            })?;
        let e = Extrinsics {
            rotation,
            translation_m,
        };
        e.validate().map_err(|reason| CameraError::BadExtrinsics {
            path: self.path.clone(),
            topic: topic.to_string(),
            reason,
        })?;
        Ok((topic[prefix.len()..].to_string(), e))
    }

    fn image(
        &self,
        s: &Stream,
        f: &FrameRef,
        k: &Intrinsics,
        index: usize,
    ) -> Result<Pixels, CameraError> {
        let conn = match &self.source {
            Source::Db3(conn) => conn,
            Source::Bag(bag) => {
                return self.check_size(s, super::ros1::frame_pixels(bag, s, f)?, k, index);
            }
        };
        let data: Vec<u8> = conn
            .query_row("SELECT data FROM messages WHERE id = ?1", [f.row], |r| {
                r.get(0)
            })
            .map_err(|e| self.sql_err(e))?;
        let px = if s.compressed {
            msgs::decode_compressed(&data, (k.width, k.height))
        } else {
            msgs::decode_image(&data)
        }
        .map_err(|e| self.bad(&s.topic, f.row, e))?;
        self.check_size(s, px, k, index)
    }

    fn check_size(
        &self,
        s: &Stream,
        px: Pixels,
        k: &Intrinsics,
        index: usize,
    ) -> Result<Pixels, CameraError> {
        let (w, h) = match &px {
            Pixels::Rgb8 { width, height, .. } | Pixels::Depth16 { width, height, .. } => {
                (*width, *height)
            }
        };
        if (w, h) != (k.width, k.height) {
            return Err(CameraError::FrameSize {
                path: self.path.clone(),
                topic: s.topic.clone(),
                index,
                width: w,
                height: h,
                sw: k.width,
                sh: k.height,
            });
        }
        Ok(px)
    }

    fn no_such(&self, stream: &'static str, index: usize, len: usize) -> CameraError {
        CameraError::NoSuchFrame {
            path: self.path.clone(),
            stream,
            index,
            len,
        }
    }

    /// Colour frame `index` as RGB8, row-major.
    pub fn color_image(&self, index: usize) -> Result<Vec<u8>, CameraError> {
        let f = self
            .color_frames
            .get(index)
            .ok_or_else(|| self.no_such("Color", index, self.color_frames.len()))?;
        match self.image(&self.color_stream, f, &self.color, index)? {
            Pixels::Rgb8 { data, .. } => Ok(data),
            Pixels::Depth16 { .. } => Err(self.bad(
                &self.color_stream.topic,
                f.row,
                "a 16-bit image in the colour stream",
            )),
        }
    }

    /// Depth frame `index` in the depth camera's grid, in depth units.
    pub fn depth_image(&self, index: usize) -> Result<DepthImage, CameraError> {
        let f = self
            .depth_frames
            .get(index)
            .ok_or_else(|| self.no_such("Depth", index, self.depth_frames.len()))?;
        match self.image(&self.depth_stream, f, &self.depth, index)? {
            Pixels::Depth16 {
                width,
                height,
                data,
            } => DepthImage::new(width, height, data)
                .map_err(|e| self.bad(&self.depth_stream.topic, f.row, e)),
            Pixels::Rgb8 { .. } => Err(self.bad(
                &self.depth_stream.topic,
                f.row,
                "an RGB image in the depth stream",
            )),
        }
    }

    /// Depth frame `index` aligned to the colour camera (colour grid, depth units).
    pub fn aligned_depth(&self, index: usize) -> Result<DepthImage, CameraError> {
        let d = self.depth_image(index)?;
        Ok(align::align_to_color(
            &d,
            &self.depth,
            &self.color,
            &self.depth_to_color,
            self.depth_units_m,
        ))
    }

    /// (colour index, depth index) pairs: each colour frame with the depth frame nearest in
    /// device time (a D400 streams both on one clock). Worked out once, at open.
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// Median of the valid (non-zero) pixels of depth frame `index`, mm; `None` if none is.
    pub fn depth_median_mm(&self, index: usize) -> Result<Option<f64>, CameraError> {
        let d = self.depth_image(index)?;
        Ok(median_mm(d.data(), self.depth_units_m))
    }
}

impl Recording {
    /// The recording at a glance (what `deploy camera` writes): `frames` (colour frames
    /// paired with a depth frame), both streams' geometry (`width`, `height`, `fx`, `fy`,
    /// `cx`, `cy`; depth also `units_m`), the depth-to-colour extrinsics, the frame
    /// timestamps (ms) and `first_depth_median_mm` (null when no pixel is valid).
    pub fn summary(&self) -> Result<serde_json::Value, CameraError> {
        let k = |k: &Intrinsics| {
            serde_json::json!({"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy,
                "cx": k.cx, "cy": k.cy})
        };
        let mut depth = k(&self.depth);
        depth["units_m"] = self.depth_units_m.into();
        let ts = |f: &[FrameRef]| f.iter().map(|f| f.timestamp_ms).collect::<Vec<_>>();
        Ok(serde_json::json!({
            "path": self.path.display().to_string(),
            "frames": self.pairs().len(),
            "color_frames": self.color_frames.len(),
            "depth_frames": self.depth_frames.len(),
            "color": k(&self.color),
            "depth": depth,
            "depth_to_color": self.depth_to_color,
            "color_timestamps_ms": ts(&self.color_frames),
            "depth_timestamps_ms": ts(&self.depth_frames),
            "first_depth_median_mm": self.depth_median_mm(0)?,
        }))
    }
}

/// Each colour frame with the depth frame nearest in device time: O((n + m) log m).
fn pair_frames(color: &[FrameRef], depth: &[FrameRef]) -> Vec<(usize, usize)> {
    let mut by_time: Vec<(f64, usize)> = depth
        .iter()
        .enumerate()
        .map(|(i, f)| (f.timestamp_ms, i))
        .collect();
    by_time.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    color
        .iter()
        .enumerate()
        .filter_map(|(ci, c)| {
            let k = by_time.partition_point(|&(t, _)| t < c.timestamp_ms);
            // The nearest is the first at or after, or the one before it.
            let best = [k.checked_sub(1), Some(k)]
                .into_iter()
                .flatten()
                .filter_map(|j| by_time.get(j))
                .min_by(|a, b| {
                    (a.0 - c.timestamp_ms)
                        .abs()
                        .total_cmp(&(b.0 - c.timestamp_ms).abs())
                })?;
            Some((ci, best.1))
        })
        .collect()
}

/// Median of the non-zero values, in mm (the mean of the two middle ones for an even count).
pub fn median_mm(values: &[u16], units_m: f64) -> Option<f64> {
    let mut v: Vec<u16> = values.iter().copied().filter(|&x| x > 0).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    let n = v.len();
    let m = if n % 2 == 1 {
        v[n / 2] as f64
    } else {
        (v[n / 2 - 1] as f64 + v[n / 2] as f64) / 2.0
    };
    Some(m * units_m * 1000.0)
}

fn list_topics(conn: &Connection) -> Sql<HashMap<String, i64>> {
    let mut stmt = conn.prepare("SELECT id, name FROM topics")?;
    stmt.query_map([], |r| Ok((r.get::<_, String>(1)?, r.get(0)?)))?
        .collect()
}

/// Whether the file starts with the ROS1 bag v2.0 magic line.
fn is_ros1_bag(mut file: std::fs::File) -> bool {
    use std::io::Read;
    let mut magic = [0u8; super::bag::MAGIC.len()];
    file.read_exact(&mut magic)
        .is_ok_and(|_| magic == super::bag::MAGIC)
}

/// The SQLite URI opening `path` read-only and immutable: `file:` and the path with every
/// byte outside the URI's unreserved set (and '/') percent-encoded, so '%', '?' and '#' in a
/// name stay part of it; an absolute path gets the empty authority (`file:///abs`), so a
/// path starting with `//` is not read as a host.
fn immutable_uri(path: &Path) -> String {
    #[cfg(unix)]
    let bytes = {
        use std::os::unix::ffi::OsStrExt;
        path.as_os_str().as_bytes().to_vec()
    };
    #[cfg(not(unix))]
    let bytes = path.to_string_lossy().replace('\\', "/").into_bytes();
    let mut uri = String::from(if bytes.first() == Some(&b'/') {
        "file://"
    } else {
        "file:"
    });
    for b in bytes {
        if b.is_ascii_alphanumeric() || b"/-._~".contains(&b) {
            uri.push(char::from(b));
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    uri.push_str("?immutable=1");
    uri
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(t: f64) -> FrameRef {
        FrameRef {
            row: 0,
            record_time_ns: 0,
            timestamp_ms: t,
            frame_number: None,
        }
    }

    #[test]
    fn colour_frames_pair_with_the_nearest_depth_frame() {
        let depth = [f(0.0), f(33.3), f(66.7), f(100.0)];
        let color = [f(1.0), f(50.1), f(49.9), f(500.0), f(-7.0)];
        let p = pair_frames(&color, &depth);
        assert_eq!(p, vec![(0, 0), (1, 2), (2, 1), (3, 3), (4, 0)]);
        assert!(pair_frames(&color, &[]).is_empty());
        assert_eq!(median_mm(&[0, 3, 1, 0, 2], 0.001), Some(2.0));
        assert_eq!(median_mm(&[0, 4, 2], 0.001), Some(3.0));
        assert_eq!(median_mm(&[0, 0], 0.001), None);
    }

    #[test]
    fn uris_escape_what_sqlite_would_read_as_syntax() {
        assert_eq!(
            immutable_uri(Path::new("/tmp/a b/r?x#1%.db3")),
            "file:///tmp/a%20b/r%3Fx%231%25.db3?immutable=1"
        );
        assert_eq!(
            immutable_uri(Path::new("rec.db3")),
            "file:rec.db3?immutable=1"
        );
        assert_eq!(
            immutable_uri(Path::new("//host/rec.db3")),
            "file:////host/rec.db3?immutable=1"
        );
    }
}
