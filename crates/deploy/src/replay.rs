//! A recording as the trial's scene source: each colour frame with its paired depth frame
//! aligned to colour (converted to millimetres, as the trial's frames hold), and the fruit
//! truth of a sidecar JSON (a recording has no truth of its own; `make_fixture.py` writes
//! it for the fixtures):
//!
//! `{"frames": [{"fruits": [{"center_mm": [x, y, z], "radius_mm": r, "bbox": [x1, y1, x2, y2]}]}]}`
//!
//! one entry per colour frame, centres in the colour camera frame (mm), `bbox` the fruit's
//! visible colour pixels (pixel edges; absent when hidden).

use anyhow::{Context, Result, bail, ensure};
use citrus_core::camera::Intrinsics;
use citrus_data::synth::FruitTruth;
use serde::Deserialize;
use std::path::Path;

use crate::scenes::Renderer;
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
    /// Visible box, pixel edges; `None` when hidden.
    #[serde(default)]
    pub bbox: Option<[f32; 4]>,
}

/// Loads a truth sidecar and checks it against the recording: one entry per colour frame,
/// finite centres in front of the camera, radii in (0, 1000] mm, boxes inside the image.
pub fn load_truth(path: &Path, rec: &Recording) -> Result<RecordingTruth> {
    // The core's input guard: a FIFO given as the truth is refused, not waited on.
    let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
        .with_context(|| format!("cannot read truth {}", path.display()))?;
    let t: RecordingTruth = serde_json::from_str(&text)
        .with_context(|| format!("cannot parse truth {}", path.display()))?;
    let ctx = |m: String| anyhow::anyhow!("truth {}: {m}", path.display());
    if t.frames.len() != rec.color_frames.len() {
        return Err(ctx(format!(
            "{} frames but the recording has {} colour frames",
            t.frames.len(),
            rec.color_frames.len()
        )));
    }
    let (w, h) = (rec.color.width as f32, rec.color.height as f32);
    for (i, f) in t.frames.iter().enumerate() {
        for (j, fr) in f.fruits.iter().enumerate() {
            let c = fr.center_mm;
            let ok_c = c.iter().all(|x| x.is_finite()) && c[2] > 0.0 && c[2] <= MAX_DEPTH_MM;
            let ok_r = fr.radius_mm.is_finite() && fr.radius_mm > 0.0 && fr.radius_mm <= 1000.0;
            let ok_b = fr.bbox.is_none_or(|b| {
                b.iter().all(|x| x.is_finite())
                    && b[0] >= 0.0
                    && b[1] >= 0.0
                    && b[2] <= w
                    && b[3] <= h
                    && b[2] > b[0]
                    && b[3] > b[1]
            });
            if !(ok_c && ok_r && ok_b) {
                return Err(ctx(format!(
                    "frames[{i}].fruits[{j}]: centre {c:?} (z in (0, {MAX_DEPTH_MM}]), radius {} \
                     (in (0, 1000]) or box {:?} (inside {w}x{h}) out of range",
                    fr.radius_mm, fr.bbox
                )));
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
pub fn frame(rec: &Recording, pair: usize, truth: &RecordingTruth) -> Result<Frame> {
    let pairs = rec.pairs();
    let Some(&(ci, di)) = pairs.get(pair) else {
        bail!(
            "recording {} has {} frames, frame {pair} asked for",
            rec.path().display(),
            pairs.len()
        );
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
    let fruits = truth
        .frames
        .get(ci)
        .with_context(|| format!("truth has no entry for colour frame {ci}"))?;
    ensure!(
        rgb.len() == depth.data().len() * 3,
        "colour and aligned depth sizes differ"
    );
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
                bbox: f.bbox,
                labelled: f.bbox.is_some(),
            })
            .collect(),
    })
}

/// A trial renderer over the recording's frames in order (scene `i` is frame pair `i`;
/// the seed is unused: a recording is what it is).
pub fn renderer(rec: Recording, truth: RecordingTruth) -> Renderer {
    Box::new(move |i, _| frame(&rec, i, &truth))
}
