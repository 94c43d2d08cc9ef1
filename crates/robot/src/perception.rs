//! What the robot sees: a camera [`Frame`] with its truth, the [`FruitDetector`] trait
//! (a trained model, or [`GroundTruthDetector`] from the renderer's true boxes), and the
//! matching of detections to the true fruit that the report scores against.

use citrus_core::camera::FruitTruth;
use citrus_core::geometry::iou;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::SimulationConfig;
use crate::localization::DepthImage;
use crate::noise::gaussian;

/// One camera frame and its truth.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Interleaved RGB8, row-major (may be empty for depth-only tests).
    pub rgb: Vec<u8>,
    /// Aligned depth map of the same size.
    pub depth: DepthImage,
    /// The renderer's true fruit, camera frame (mm); `bbox` is the visible part, px.
    pub truth: Vec<FruitTruth>,
}

impl Frame {
    /// The visible box of true fruit `t` in f64 pixels, `None` if fully hidden.
    pub fn true_box(&self, t: usize) -> Option<[f64; 4]> {
        truth_box(&self.truth[t])
    }
}

/// A fruit's visible box as the robot's f64 pixels.
pub(super) fn truth_box(f: &FruitTruth) -> Option<[f64; 4]> {
    f.bbox.map(|b| b.map(f64::from))
}

/// One detected fruit in the frame: box `[x1, y1, x2, y2]`, px, and score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FruitBox {
    /// xyxy box, pixels.
    pub bbox: [f64; 4],
    /// Confidence in 0..=1.
    pub score: f64,
}

/// Why a [`FruitDetector`] found no boxes for a frame.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The frame has no image of its size (a depth-only frame given to a detector that
    /// looks at the pixels).
    #[error(
        "frame is {width}x{height} but holds {bytes} RGB bytes (a neural detector needs the \
         rendered image)"
    )]
    NoImage {
        /// Frame width, px.
        width: u32,
        /// Frame height, px.
        height: u32,
        /// RGB bytes the frame holds.
        bytes: usize,
    },
    /// The implementation's own failure, as its own error. Detectors live in other crates
    /// (the trained model is `citrus-deploy`'s, behind `citrus-infer`, which this crate may
    /// not import), so their error types cannot be named here; the box keeps the error and
    /// its causes unchanged (`{e}` and the source chain read as the implementation's).
    #[error(transparent)]
    Other(Box<dyn std::error::Error + Send + Sync>),
}

impl DetectError {
    /// An implementation's error as a [`DetectError::Other`].
    pub fn other(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        DetectError::Other(e.into())
    }
}

/// A fruit detector as the trial drives it. Neural detectors use `frame.rgb`; the
/// ground-truth one reads `frame.truth`.
pub trait FruitDetector {
    /// Name shown in the trial report.
    fn name(&self) -> String;
    /// The fruit boxes of one frame.
    fn detect(&mut self, frame: &Frame) -> Result<Vec<FruitBox>, DetectError>;
}

/// Detections from the true visible boxes, with misses (more for occluded fruit) and jitter.
pub struct GroundTruthDetector {
    /// Chance of missing a visible fruit.
    pub miss_rate: f64,
    /// Chance of missing a fruit whose visible fraction is below `occlusion_threshold`.
    pub miss_rate_occluded: f64,
    /// Visible fraction below which a fruit counts as occluded.
    pub occlusion_threshold: f64,
    /// Fruit less visible than this are never detected.
    pub min_visible_fraction: f64,
    /// Standard deviation of the Gaussian jitter on each box edge, px.
    pub box_jitter_px: f64,
    rng: ChaCha8Rng,
}

impl GroundTruthDetector {
    /// The detector of the configured error model, drawing from `seed`.
    pub fn new(sim: &SimulationConfig, seed: u64) -> Self {
        GroundTruthDetector {
            miss_rate: sim.miss_rate,
            miss_rate_occluded: sim.miss_rate_occluded,
            occlusion_threshold: sim.occlusion_threshold,
            min_visible_fraction: sim.min_visible_fraction,
            box_jitter_px: sim.box_jitter_px,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl FruitDetector for GroundTruthDetector {
    fn name(&self) -> String {
        format!(
            "ground_truth(miss {:.2}, occluded miss {:.2})",
            self.miss_rate, self.miss_rate_occluded
        )
    }

    fn detect(&mut self, frame: &Frame) -> Result<Vec<FruitBox>, DetectError> {
        let mut out = Vec::new();
        for f in &frame.truth {
            let Some(b) = truth_box(f) else { continue };
            if f.visible_fraction < self.min_visible_fraction {
                continue;
            }
            let miss = if f.visible_fraction < self.occlusion_threshold {
                self.miss_rate_occluded
            } else {
                self.miss_rate
            };
            if self.rng.random::<f64>() < miss {
                continue;
            }
            let mut j = [0.0; 4];
            for (k, v) in j.iter_mut().enumerate() {
                *v = b[k] + self.box_jitter_px * gaussian(&mut self.rng);
            }
            let (w, h) = (frame.width as f64, frame.height as f64);
            let bbox = [
                j[0].clamp(0.0, w),
                j[1].clamp(0.0, h),
                j[2].clamp(0.0, w),
                j[3].clamp(0.0, h),
            ];
            if bbox[2] > bbox[0] + 1.0 && bbox[3] > bbox[1] + 1.0 {
                out.push(FruitBox {
                    bbox,
                    score: 0.5 + 0.5 * f.visible_fraction,
                });
            }
        }
        Ok(out)
    }
}

/// Greedy one-to-one matching by IoU >= `thr` against the target fruit:
/// `result[det] = Some(truth index)`.
pub fn match_detections(
    dets: &[FruitBox],
    truth: &[FruitTruth],
    targets: &[bool],
    thr: f64,
) -> Vec<Option<usize>> {
    let mut pairs = Vec::new();
    for (d, det) in dets.iter().enumerate() {
        for (t, tf) in truth.iter().enumerate() {
            if let Some(b) = truth_box(tf) {
                let v = iou(&det.bbox, &b);
                if v >= thr && targets[t] {
                    pairs.push((v, d, t));
                }
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out = vec![None; dets.len()];
    let mut used = vec![false; truth.len()];
    for (_, d, t) in pairs {
        if out[d].is_none() && !used[t] {
            out[d] = Some(t);
            used[t] = true;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(b: [f32; 4]) -> FruitTruth {
        FruitTruth {
            center_mm: [0.0; 3],
            radius_mm: 30.0,
            visible_fraction: 1.0,
            bbox: Some(b),
            labelled: true,
        }
    }

    #[test]
    fn matching_is_one_to_one() {
        let truth = vec![truth([0.0, 0.0, 10.0, 10.0]), truth([5.0, 0.0, 15.0, 10.0])];
        let det = |bbox| FruitBox { bbox, score: 0.9 };
        let dets = vec![
            det([5.0, 0.0, 15.0, 10.0]),
            det([0.5, 0.0, 10.5, 10.0]),
            det([100.0, 0.0, 110.0, 10.0]),
        ];
        assert_eq!(
            match_detections(&dets, &truth, &[true, true], 0.5),
            vec![Some(1), Some(0), None]
        );
        // A non-target fruit is never matched, so its detection counts as a false positive.
        assert_eq!(
            match_detections(&dets, &truth, &[true, false], 0.5),
            vec![None, Some(0), None]
        );
    }

    #[test]
    fn ground_truth_detector_without_errors_returns_the_true_boxes() {
        let sim = SimulationConfig {
            miss_rate: 0.0,
            miss_rate_occluded: 0.0,
            box_jitter_px: 0.0,
            ..SimulationConfig::default()
        };
        let mut det = GroundTruthDetector::new(&sim, 1);
        let mut hidden = truth([0.0; 4]);
        hidden.bbox = None;
        let mut faint = truth([50.0, 50.0, 60.0, 60.0]);
        faint.visible_fraction = 0.1;
        let frame = Frame {
            width: 100,
            height: 100,
            rgb: Vec::new(),
            depth: DepthImage::new(100, 100, vec![0; 10_000]).unwrap(),
            truth: vec![truth([10.0, 20.0, 40.0, 45.5]), hidden, faint],
        };
        let boxes = det.detect(&frame).unwrap();
        assert_eq!(
            boxes,
            vec![FruitBox {
                bbox: [10.0, 20.0, 40.0, 45.5],
                score: 1.0
            }]
        );
        assert_eq!(frame.true_box(0), Some([10.0, 20.0, 40.0, 45.5]));
    }
}
