//! ROS1 messages of a RealSense `.bag` ([`super::bag`]) and librealsense's ROS1 layout
//! (src/media/ros/ros_file_format.h, file version 3), read into the parts of a
//! [`super::Recording`]:
//!
//! - frames: `/device_0/sensor_N/<Stream>_0/image/data` (`sensor_msgs/Image`); the header's
//!   `seq` is the frame number, its `stamp` the device timestamp (what librealsense's
//!   playback reports);
//! - intrinsics: `.../<Stream>_0/info/camera_info` (`sensor_msgs/CameraInfo`, K);
//! - depth units: `/device_0/sensor_N/option/Depth Units/value` (`std_msgs/Float32`);
//! - extrinsics: `.../<Stream>_0/tf/<ref>` (`geometry_msgs/Transform`, the rotation a
//!   quaternion turned back into librealsense's column-major matrix by its `quat2rot`).
//!
//! ROS1 serialization: little-endian, no alignment; strings and variable arrays are a u32
//! length then the bytes (no NUL); fixed arrays are the elements alone.

use citrus_core::camera::Intrinsics;
use std::collections::HashMap;
use std::path::Path;

use super::bag::Bag;
use super::cdr::CdrError;
use super::error::CameraError;
use super::extrinsics::Extrinsics;
use super::msgs::{self, ImageError, Pixels, StreamIntrinsics};
use super::stream::{FrameRef, Stream, checked_intrinsics, depth_to_color, find_stream, tf_topic};

/// A cursor over one ROS1-serialized message; every read is bounds-checked.
pub struct Ros1<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Ros1<'a> {
    /// A cursor at the message's start.
    pub fn new(buf: &'a [u8]) -> Self {
        Ros1 { buf, pos: 0 }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let cut = CdrError::Truncated {
            what,
            at: self.pos,
            len: self.buf.len(),
        };
        let s = self
            .buf
            .get(self.pos..)
            .and_then(|r| r.get(..n))
            .ok_or(cut)?;
        self.pos += n;
        Ok(s)
    }

    /// An unsigned byte.
    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, what)?[0])
    }

    /// A little-endian u32.
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// A little-endian f32.
    pub fn f32(&mut self, what: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_bits(self.u32(what)?))
    }

    /// A little-endian f64.
    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }

    /// `n` f64s (a fixed array, or a variable one after its count).
    pub fn f64s(&mut self, n: usize, what: &'static str) -> Result<Vec<f64>, CdrError> {
        // The length is checked against the bytes left before anything is allocated.
        let b = self.take(n.saturating_mul(8), what)?;
        Ok(b.chunks_exact(8)
            .map(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                f64::from_le_bytes(a)
            })
            .collect())
    }

    /// A u32-length-prefixed byte array.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }

    /// A u32-length-prefixed UTF-8 string.
    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let at = self.pos;
        let b = self.bytes(what)?;
        String::from_utf8(b.to_vec()).map_err(|_| CdrError::BadString { what, at })
    }

    /// `std_msgs/Header`: seq, stamp (u32 sec, u32 nsec), frame_id. Returns (seq, stamp ns).
    pub fn header(&mut self) -> Result<(u32, i64), CdrError> {
        let seq = self.u32("Header.seq")?;
        let sec = self.u32("Header.stamp.sec")?;
        let nsec = self.u32("Header.stamp.nsec")?;
        self.string("Header.frame_id")?;
        Ok((seq, sec as i64 * 1_000_000_000 + nsec as i64))
    }
}

/// `sensor_msgs/Image`: header, height, width, encoding, is_bigendian, step, data.
pub fn decode_image(buf: &[u8]) -> Result<Pixels, ImageError> {
    let mut c = Ros1::new(buf);
    c.header()?;
    let height = c.u32("Image.height")?;
    let width = c.u32("Image.width")?;
    let encoding = c.string("Image.encoding")?;
    let big = c.u8("Image.is_bigendian")? != 0;
    let step = c.u32("Image.step")?;
    let data = c.bytes("Image.data")?;
    msgs::pixels_from_raw(width, height, encoding, big, step, data)
}

/// `sensor_msgs/CameraInfo` (ROS1): header, height, width, distortion_model, D (variable),
/// K (9, row-major: fx 0 cx / 0 fy cy / 0 0 1), then R, P, binning, roi (not needed).
pub fn decode_camera_info(buf: &[u8]) -> Result<StreamIntrinsics, CdrError> {
    let mut c = Ros1::new(buf);
    c.header()?;
    let height = c.u32("CameraInfo.height")?;
    let width = c.u32("CameraInfo.width")?;
    c.string("CameraInfo.distortion_model")?;
    let nd = c.u32("CameraInfo.D")? as usize;
    c.f64s(nd, "CameraInfo.D")?;
    let k = c.f64s(9, "CameraInfo.K")?;
    Ok(StreamIntrinsics {
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    })
}

/// `geometry_msgs/Transform`: translation (x, y, z), rotation quaternion (x, y, z, w), as
/// librealsense's `convert(Transform, rs2_extrinsics)` reads it (its `quat2rot`).
pub fn decode_transform(buf: &[u8]) -> Result<Extrinsics, CdrError> {
    let mut c = Ros1::new(buf);
    let t = c.f64s(3, "Transform.translation")?;
    let q = c.f64s(4, "Transform.rotation")?;
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    Ok(Extrinsics {
        rotation: [
            1.0 - 2.0 * y * y - 2.0 * z * z,
            2.0 * x * y + 2.0 * z * w,
            2.0 * x * z - 2.0 * y * w,
            2.0 * x * y - 2.0 * z * w,
            1.0 - 2.0 * x * x - 2.0 * z * z,
            2.0 * y * z + 2.0 * x * w,
            2.0 * x * z + 2.0 * y * w,
            2.0 * y * z - 2.0 * x * w,
            1.0 - 2.0 * x * x - 2.0 * y * y,
        ],
        translation_m: [t[0], t[1], t[2]],
    })
}

/// What a `.bag` gives a [`super::Recording`].
pub(super) struct BagParts {
    pub(super) bag: Bag,
    pub(super) color_stream: Stream,
    pub(super) depth_stream: Stream,
    pub(super) color: Intrinsics,
    pub(super) depth: Intrinsics,
    pub(super) depth_units_m: f64,
    pub(super) depth_to_color: Extrinsics,
    pub(super) color_frames: Vec<FrameRef>,
    pub(super) depth_frames: Vec<FrameRef>,
}

struct Ctx<'a> {
    bag: &'a Bag,
}

impl Ctx<'_> {
    fn path(&self) -> std::path::PathBuf {
        self.bag.path().to_path_buf()
    }

    fn bad(&self, topic: &str, index: usize, detail: impl ToString) -> CameraError {
        CameraError::BadMessage {
            path: self.path(),
            topic: topic.to_string(),
            row: index as i64,
            detail: detail.to_string(),
        }
    }

    fn missing(&self, what: &'static str, topic: String) -> CameraError {
        CameraError::Missing {
            path: self.path(),
            what,
            topic,
        }
    }

    fn frames(&self, s: &Stream) -> Result<Vec<FrameRef>, CameraError> {
        let mut out = Vec::new();
        for (i, m) in self.bag.on_topic(&s.topic) {
            // Only the header is needed here: read the message's start, all of it only
            // where the header is longer (a long frame_id).
            let head = self.bag.read_prefix(i, 4096)?;
            let h = match Ros1::new(&head).header() {
                Ok(h) => h,
                Err(_) => Ros1::new(&self.bag.read(i)?)
                    .header()
                    .map_err(|e| self.bad(&s.topic, i, e))?,
            };
            out.push(FrameRef {
                row: i as i64,
                record_time_ns: m.time_ns,
                timestamp_ms: h.1 as f64 / 1e6,
                frame_number: Some(h.0 as u64),
            });
        }
        if out.is_empty() {
            return Err(CameraError::NoFrames {
                path: self.path(),
                topic: s.topic.clone(),
            });
        }
        Ok(out)
    }

    fn depth_units(&self, s: &Stream) -> Result<f64, CameraError> {
        let topic = format!("{}/option/Depth Units/value", s.sensor);
        let (i, data) = self
            .bag
            .first(&topic)?
            .ok_or_else(|| self.missing("the depth units (Depth Units)", topic.clone()))?;
        let v = Ros1::new(&data)
            .f32("Float32.data")
            .map_err(|e| self.bad(&topic, i, e))?;
        // The option is an f32: its shortest decimal form is the value meant (0.0001, not
        // 0.0000999999974), the one the .db3's text carries.
        let u: f64 = format!("{v}").parse().unwrap_or(f64::NAN);
        if u.is_finite() && (1e-6..=1.0).contains(&u) {
            Ok(u)
        } else {
            Err(CameraError::BadValue {
                path: self.path(),
                topic,
                what: "Depth_Units",
                value: v.to_string(),
                range: "1e-6..=1 m per unit",
            })
        }
    }

    fn intrinsics(&self, s: &Stream, units: f64) -> Result<Intrinsics, CameraError> {
        let info = format!("{}/info/camera_info", s.base);
        let (i, data) = self
            .bag
            .first(&info)?
            .ok_or_else(|| self.missing("the stream's intrinsics", info.clone()))?;
        let k = decode_camera_info(&data).map_err(|e| self.bad(&info, i, e))?;
        checked_intrinsics(self.bag.path(), info, k, units)
    }

    fn extrinsics(&self, s: &Stream) -> Result<(String, Extrinsics), CameraError> {
        let (topic, prefix) = tf_topic(&self.bag.topics, s);
        let topic =
            topic.ok_or_else(|| self.missing("the stream's extrinsics", format!("{prefix}*")))?;
        let (i, data) = self
            .bag
            .first(topic)?
            .ok_or_else(|| self.missing("the stream's extrinsics", topic.to_string()))?;
        let e = decode_transform(&data).map_err(|e| self.bad(topic, i, e))?;
        // A quaternion that is not unit length gives a scaled matrix: refused here.
        e.validate().map_err(|reason| CameraError::BadExtrinsics {
            path: self.bag.path().to_path_buf(),
            topic: topic.to_string(),
            reason,
        })?;
        Ok((topic[prefix.len()..].to_string(), e))
    }
}

/// Reads a librealsense ROS1 `.bag`: both streams, their intrinsics, the depth units, the
/// extrinsics and the frame lists (frames decode on demand, [`frame_pixels`]).
pub(super) fn open(path: &Path) -> Result<BagParts, CameraError> {
    let bag = Bag::open(path)?;
    let cx = Ctx { bag: &bag };
    let topics: &HashMap<String, i64> = &bag.topics;
    let no = |stream| CameraError::NoStream {
        path: path.to_path_buf(),
        stream,
    };
    // librealsense's ROS1 writer stores raw images only.
    let color_stream = find_stream(topics, "Color")
        .filter(|s| !s.compressed)
        .ok_or_else(|| no("Color"))?;
    let depth_stream = find_stream(topics, "Depth")
        .filter(|s| !s.compressed)
        .ok_or_else(|| no("Depth"))?;
    let color_frames = cx.frames(&color_stream)?;
    let depth_frames = cx.frames(&depth_stream)?;
    let depth_units_m = cx.depth_units(&depth_stream)?;
    let color = cx.intrinsics(&color_stream, depth_units_m)?;
    let depth = cx.intrinsics(&depth_stream, depth_units_m)?;
    let tc = cx.extrinsics(&color_stream)?;
    let td = cx.extrinsics(&depth_stream)?;
    let depth_to_color = depth_to_color(path, (&color_stream, &tc), (&depth_stream, &td))?;
    Ok(BagParts {
        bag,
        color_stream,
        depth_stream,
        color,
        depth,
        depth_units_m,
        depth_to_color,
        color_frames,
        depth_frames,
    })
}

/// The pixels of frame `f` of stream `s`.
pub(super) fn frame_pixels(bag: &Bag, s: &Stream, f: &FrameRef) -> Result<Pixels, CameraError> {
    let index = usize::try_from(f.row).unwrap_or(usize::MAX);
    let data = bag.read(index)?;
    decode_image(&data).map_err(|e| CameraError::BadMessage {
        path: bag.path().to_path_buf(),
        topic: s.topic.clone(),
        row: f.row,
        detail: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(enc: &str, w: u32, h: u32, step: u32, data: &[u8]) -> Vec<u8> {
        let mut m = Vec::new();
        for v in [7u32, 1, 500_000_000, 1] {
            m.extend(v.to_le_bytes());
        }
        m.push(b'x'); // frame_id "x"
        m.extend(h.to_le_bytes());
        m.extend(w.to_le_bytes());
        m.extend((enc.len() as u32).to_le_bytes());
        m.extend(enc.as_bytes());
        m.push(0);
        m.extend(step.to_le_bytes());
        m.extend((data.len() as u32).to_le_bytes());
        m.extend(data);
        m
    }

    #[test]
    fn ros1_messages_decode_and_are_bounded() {
        let m = image("bgr8", 2, 1, 6, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(Ros1::new(&m).header(), Ok((7, 1_500_000_000)));
        assert_eq!(
            decode_image(&m).unwrap(),
            Pixels::Rgb8 {
                width: 2,
                height: 1,
                data: vec![3, 2, 1, 6, 5, 4]
            }
        );
        let m = image("mono16", 1, 2, 2, &[0x70, 0x17, 1, 0]);
        assert!(matches!(decode_image(&m), Ok(Pixels::Depth16 { data, .. }) if data == [6000, 1]));
        let m = image("mono16", 2, 2, 4, &[0; 6]);
        assert!(matches!(
            decode_image(&m),
            Err(ImageError::Size { len: 6, .. })
        ));
        for cut in 0..m.len() {
            assert!(decode_image(&m[..cut]).is_err(), "cut at {cut}");
        }
        // An array length far past the message.
        let mut huge = image("mono16", 1, 1, 2, &[0, 0]);
        let n = huge.len();
        huge[n - 6..n - 2].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            decode_image(&huge),
            Err(ImageError::Cdr(CdrError::Truncated { .. }))
        ));
        // Identity as librealsense's rot2quat writes it (w = -1), and a translation.
        let mut t = Vec::new();
        for v in [-0.015f64, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0] {
            t.extend(v.to_le_bytes());
        }
        let e = decode_transform(&t).unwrap();
        assert_eq!(e.rotation, Extrinsics::IDENTITY.rotation);
        assert_eq!(e.translation_m, [-0.015, 0.0, 0.0]);
        assert!(decode_transform(&t[..50]).is_err());
        // 90 degrees about z: quat2rot's column-major matrix maps x to y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let mut t = vec![0u8; 24];
        for v in [0.0, 0.0, s, s] {
            t.extend(f64::to_le_bytes(v));
        }
        let p = decode_transform(&t).unwrap().apply_mm([1.0, 0.0, 0.0]);
        assert!(p[0].abs() < 1e-12 && (p[1] - 1.0).abs() < 1e-12, "{p:?}");
        // A quaternion of length sqrt(2): quat2rot gives no rotation, and the check says so.
        let mut t = vec![0u8; 24];
        for v in [1.0f64, 0.0, 0.0, 1.0] {
            t.extend(v.to_le_bytes());
        }
        let e = decode_transform(&t).unwrap().validate().unwrap_err();
        assert_eq!(
            e.to_string(),
            "rotation is not orthonormal (|R^T R - I| = 4)"
        );
    }
}
