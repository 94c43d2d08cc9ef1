//! A recording as the trial's scene source: each colour frame with its paired depth frame
//! aligned to colour (converted to millimetres, as the trial's frames hold), and the fruit
//! truth of a sidecar JSON (a recording has no truth of its own; `make_fixture.py` writes
//! it for the fixtures):
//!
//! `{"frames": [{"fruits": [{"center_mm": [x, y, z], "radius_mm": r, "bbox": [x1, y1, x2, y2]}]}]}`
//!
//! one entry per colour frame, centres in the colour camera frame (mm), `bbox` the fruit's
//! visible colour pixels (pixel edges; absent when hidden).

use citrus_core::camera::Intrinsics;
use citrus_core::fs::FsError;
use citrus_data::synth::FruitTruth;
use serde::Deserialize;
use std::path::{Path, PathBuf};

use crate::scenes::{FrameError, Renderer};
use citrus_robot::localization::{DepthImage, MAX_DEPTH_MM};
use citrus_robot::perception::Frame;
use citrus_robot::realsense::Recording;

/// The sidecar truth of a recording.
#[derive(Debug, Clone, Deserialize)]
pub struct RecordingTruth {
    /// One entry per colour frame.
    pub frames: Vec<TruthFrame>,
}

/// The fruit of one colour frame.
#[derive(Debug, Clone, Deserialize)]
pub struct TruthFrame {
    /// Its fruit.
    #[serde(default)]
    pub fruits: Vec<TruthFruit>,
}

/// One fruit's truth, colour camera frame.
#[derive(Debug, Clone, Deserialize)]
pub struct TruthFruit {
    /// Centre, mm.
    pub center_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Visible box, pixel edges; `None` when hidden. Read as f64, so that a number beyond
    /// f32's range (1e308) is refused as out of the image, not shown as inf.
    #[serde(default)]
    pub bbox: Option<[f64; 4]>,
}

/// Most fruit one truth frame may hold: far above an orchard photo (a few hundred at most; a
/// detector keeps `max-det`, 300), low enough that the pick order of one frame stays quick
/// (its nearest-neighbour tour is quadratic: 3000 fruit took 9.4 s, 100 000 hours).
pub const MAX_TRUTH_FRUITS: usize = 1000;

/// Why a truth sidecar was refused; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    /// The file could not be read (or is not a regular file, or too large).
    #[error("cannot read truth {}", path.display())]
    Read {
        /// The sidecar.
        path: PathBuf,
        /// The input guard's error.
        #[source]
        source: FsError,
    },
    /// Not JSON of the sidecar's shape (serde's message has the line and column).
    #[error("cannot parse truth {}", path.display())]
    Parse {
        /// The sidecar.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// Not one entry per colour frame.
    #[error(
        "truth {}: {frames} frames but the recording has {color_frames} colour frames",
        path.display()
    )]
    FrameCount {
        /// The sidecar.
        path: PathBuf,
        /// Its entries.
        frames: usize,
        /// The recording's colour frames.
        color_frames: usize,
    },
    /// A fruit's field out of its range: the field, its value and the rule.
    #[error(
        "truth {}: frames[{frame}].fruits[{fruit}].{field} = {value}: {rule}",
        path.display()
    )]
    Fruit {
        /// The sidecar.
        path: PathBuf,
        /// Index of the colour frame.
        frame: usize,
        /// Index of the fruit in the frame.
        fruit: usize,
        /// The field: `center_mm[2]`, `radius_mm`, `bbox[0]`, `bbox`.
        field: String,
        /// Its value, as text (exponent form for large magnitudes).
        value: String,
        /// What it must be.
        rule: String,
    },
    /// A frame with more fruit than [`MAX_TRUTH_FRUITS`].
    #[error(
        "truth {}: frames[{frame}] has {fruits} fruits, over the limit of {MAX_TRUTH_FRUITS} a \
         frame",
        path.display()
    )]
    TooManyFruits {
        /// The sidecar.
        path: PathBuf,
        /// Index of the colour frame.
        frame: usize,
        /// Its fruit.
        fruits: usize,
    },
}

/// `x` for a message: plain for everyday magnitudes, exponent form otherwise (`1e308`, not
/// 309 digits).
fn show(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// The first field of `fr` out of range: (field, value, rule). Centres within
/// [`MAX_DEPTH_MM`] of the camera and in front of it, radii in (0, 1000] mm, boxes inside
/// the `w` x `h` colour image with x1 < x2 and y1 < y2.
fn bad_field(fr: &TruthFruit, w: f64, h: f64) -> Option<(String, String, String)> {
    let c = fr.center_mm;
    for (i, v) in c.iter().enumerate() {
        let ok = if i == 2 {
            *v > 0.0 && *v <= MAX_DEPTH_MM
        } else {
            v.abs() <= MAX_DEPTH_MM
        };
        if !ok {
            let rule = if i == 2 {
                format!("must be in (0, {MAX_DEPTH_MM}] mm (in front of the camera)")
            } else {
                format!("must be in [-{MAX_DEPTH_MM}, {MAX_DEPTH_MM}] mm")
            };
            return Some((format!("center_mm[{i}]"), show(*v), rule));
        }
    }
    let r = fr.radius_mm;
    if !(r > 0.0 && r <= 1000.0) {
        return Some((
            "radius_mm".into(),
            show(r),
            "must be in (0, 1000] mm".into(),
        ));
    }
    let b = fr.bbox?;
    for (i, v) in b.iter().enumerate() {
        let (side, what) = if i % 2 == 0 {
            (w, "width")
        } else {
            (h, "height")
        };
        if !(*v >= 0.0 && *v <= side) {
            return Some((
                format!("bbox[{i}]"),
                show(*v),
                format!("must be in [0, {side}] px (inside the {w}x{h} colour image's {what})"),
            ));
        }
    }
    if !(b[2] > b[0] && b[3] > b[1]) {
        let shown: Vec<String> = b.iter().map(|v| show(*v)).collect();
        return Some((
            "bbox".into(),
            format!("[{}]", shown.join(", ")),
            "must have x1 < x2 and y1 < y2".into(),
        ));
    }
    None
}

/// Loads a truth sidecar and checks it against the recording: one entry per colour frame,
/// at most [`MAX_TRUTH_FRUITS`] a frame, centres in front of the camera within
/// [`MAX_DEPTH_MM`], radii in (0, 1000] mm, boxes inside the image; a refusal names the
/// field and the rule.
pub fn load_truth(path: &Path, rec: &Recording) -> Result<RecordingTruth, TruthError> {
    let p = || path.to_path_buf();
    // The core's input guard: a FIFO given as the truth is refused, not waited on.
    let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
        .map_err(|source| TruthError::Read { path: p(), source })?;
    let t: RecordingTruth =
        serde_json::from_str(&text).map_err(|source| TruthError::Parse { path: p(), source })?;
    if t.frames.len() != rec.color_frames.len() {
        return Err(TruthError::FrameCount {
            path: p(),
            frames: t.frames.len(),
            color_frames: rec.color_frames.len(),
        });
    }
    let (w, h) = (f64::from(rec.color.width), f64::from(rec.color.height));
    for (i, f) in t.frames.iter().enumerate() {
        if f.fruits.len() > MAX_TRUTH_FRUITS {
            return Err(TruthError::TooManyFruits {
                path: p(),
                frame: i,
                fruits: f.fruits.len(),
            });
        }
        for (j, fr) in f.fruits.iter().enumerate() {
            if let Some((field, value, rule)) = bad_field(fr, w, h) {
                return Err(TruthError::Fruit {
                    path: p(),
                    frame: i,
                    fruit: j,
                    field,
                    value,
                    rule,
                });
            }
        }
    }
    Ok(t)
}

/// The colour intrinsics the trial's frames are in: the recording's colour stream with
/// depth in millimetres.
pub fn camera(rec: &Recording) -> Intrinsics {
    Intrinsics {
        depth_scale: 0.001,
        ..rec.color
    }
}

/// Colour frame `pair`'s trial frame: RGB, the paired depth aligned to colour in mm, truth.
pub fn frame(rec: &Recording, pair: usize, truth: &RecordingTruth) -> Result<Frame, FrameError> {
    let (rgb, depth) = pixels(rec, pair)?;
    let ci = rec.pairs()[pair].0;
    let fruits = truth
        .frames
        .get(ci)
        .ok_or(FrameError::NoTruth { frame: ci })?;
    Ok(Frame {
        width: depth.width(),
        height: depth.height(),
        rgb,
        depth,
        truth: fruits
            .fruits
            .iter()
            .map(|f| FruitTruth {
                center_mm: f.center_mm,
                radius_mm: f.radius_mm,
                visible_fraction: if f.bbox.is_some() { 1.0 } else { 0.0 },
                // Inside the image (checked at load): exact enough in f32.
                bbox: f.bbox.map(|b| b.map(|v| v as f32)),
                labelled: f.bbox.is_some(),
            })
            .collect(),
    })
}

/// Colour frame `pair`'s pixels: its RGB bytes (row-major) and the paired depth aligned to
/// colour, in millimetres, of the same size.
pub fn pixels(rec: &Recording, pair: usize) -> Result<(Vec<u8>, DepthImage), FrameError> {
    let pairs = rec.pairs();
    let Some(&(ci, di)) = pairs.get(pair) else {
        return Err(FrameError::NoSuchFrame {
            path: rec.path().to_path_buf(),
            pairs: pairs.len(),
            pair,
        });
    };
    let rgb = rec.color_image(ci)?;
    let aligned = rec.aligned_depth(di)?;
    let mm = rec.depth_units_m * 1000.0;
    // Depth beyond u16 millimetres (65.5 m) is beyond any use here: a hole.
    let data = aligned
        .data()
        .iter()
        .map(|&v| {
            let z = (v as f64 * mm).round();
            if z <= u16::MAX as f64 { z as u16 } else { 0 }
        })
        .collect();
    let depth = DepthImage::new(aligned.width(), aligned.height(), data)?;
    if rgb.len() != depth.data().len() * 3 {
        return Err(FrameError::SizeMismatch {
            rgb_bytes: rgb.len(),
            depth_pixels: depth.data().len(),
        });
    }
    Ok((rgb, depth))
}

/// A trial renderer over the recording's frames in order (scene `i` is frame pair `i`;
/// the seed is unused: a recording is what it is).
pub fn renderer(rec: Recording, truth: RecordingTruth) -> Renderer {
    Box::new(move |i, _| frame(&rec, i, &truth))
}
