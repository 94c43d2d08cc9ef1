//! COCO bounding-box evaluation with the semantics of pycocotools' `COCOeval`
//! (`evaluate` + `accumulate` + `summarize` for `iouType='bbox'`).
//!
//! This is the single matching/accumulation implementation: the COCO JSON mode
//! ([`super::coco_json`]) and the training-time [`super::Evaluator`] both convert
//! their inputs to [`CocoImage`]s and call [`evaluate`].
//!
//! Details that must match pycocotools bit for bit (they change the numbers):
//! - thresholds come from `np.linspace`, reproduced operation by operation;
//! - detections are sorted by score with a *stable* sort (numpy mergesort), per
//!   image and category, and again across images in image order;
//! - ground truth is reordered "not ignored first" before matching, and a
//!   detection stops scanning once it holds a regular match and reaches ignored gt;
//! - crowd gt use IoU = intersection / detection area and may absorb many detections;
//! - unmatched detections outside the area range are ignored, matched ones take
//!   the ignore flag of their gt;
//! - precision uses the monotone envelope and `searchsorted(rc, recThrs, 'left')`,
//!   ignored detections included in the cumulative arrays;
//! - undefined values are -1 and are left out of the means.
//!
//! One deliberate difference: pycocotools records a match by storing the gt's
//! `id` and tests it against 0, so a gt annotation with `id == 0` counts its
//! matches as false positives. Here a match is a flag, so ids do not matter
//! (the JSON loader warns about id 0, see [`super::coco_json`]).
//!
//! Layout: this file holds the inputs (parameters, boxes, images) and the crowd-aware IoU;
//! [`evaluate`] and the accumulated [`CocoEval`] live in `eval.rs`, `summarize()` and its
//! table ([`CocoStats`]) in `summary.rs`.

mod eval;
mod summary;
#[cfg(test)]
mod tests;

pub use eval::{CocoEval, DetOutcome, GtMatch, evaluate};
pub use summary::{CocoStats, STAT_KEYS};

/// Area-range labels in pycocotools' order.
pub const AREA_LABELS: [&str; 4] = ["all", "small", "medium", "large"];

/// `np.linspace(start, stop, num, endpoint=True)` with numpy's exact float
/// operations (`i * step + start`, last point forced to `stop`), so that
/// thresholds compare equal to pycocotools' (`recall >= 0.29` depends on it).
pub fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return Vec::new();
    }
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

/// Evaluation parameters (pycocotools `Params.setDetParams` by default).
#[derive(Clone, Debug, PartialEq)]
pub struct CocoParams {
    /// IoU thresholds, default .50:.05:.95.
    pub iou_thrs: Vec<f64>,
    /// Recall thresholds for interpolated precision, default 0:.01:1 (101 points).
    pub rec_thrs: Vec<f64>,
    /// Max detections per image and category, ascending; default 1, 10, 100.
    pub max_dets: [usize; 3],
    /// Area ranges `[lo, hi]` (inclusive both ends, as pycocotools) for all/small/medium/large.
    pub area_rngs: [[f64; 2]; 4],
}

impl Default for CocoParams {
    fn default() -> Self {
        Self {
            iou_thrs: linspace(0.5, 0.95, 10),
            rec_thrs: linspace(0.0, 1.0, 101),
            max_dets: [1, 10, 100],
            area_rngs: [
                [0.0, 1e10],
                [0.0, 32.0 * 32.0],
                [32.0 * 32.0, 96.0 * 96.0],
                [96.0 * 96.0, 1e10],
            ],
        }
    }
}

/// One ground-truth box in COCO terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CocoGt {
    /// Category index in `0..num_categories`.
    pub category: usize,
    /// `[x, y, w, h]`.
    pub bbox: [f64; 4],
    /// Area used for the area ranges (the annotation's `area` field in COCO JSON).
    pub area: f64,
    /// A crowd region: ignored, matched by intersection over the detection's area, and
    /// able to absorb many detections.
    pub iscrowd: bool,
}

/// One detection in COCO terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CocoDt {
    /// Category index in `0..num_categories`.
    pub category: usize,
    /// `[x, y, w, h]`.
    pub bbox: [f64; 4],
    /// Area used for the area ranges (`w * h`, as `loadRes` sets it).
    pub area: f64,
    /// Must be finite (callers validate).
    pub score: f64,
}

/// Ground truth and detections of one image, in file / insertion order
/// (the order breaks score ties, as in pycocotools).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CocoImage {
    /// Ground-truth boxes, any category.
    pub gts: Vec<CocoGt>,
    /// Detections, any category.
    pub dts: Vec<CocoDt>,
}

/// IoU of an `[x,y,w,h]` detection and gt as pycocotools' `bbIou` (C, doubles):
/// for a crowd gt the union is the detection's area. Kept apart from
/// `citrus_core::geometry` on purpose: it is pycocotools' arithmetic on its xywh boxes, in
/// its order of operations, so the COCO numbers match pycocotools to the last digit.
pub fn bbox_iou(dt: &[f64; 4], gt: &[f64; 4], gt_crowd: bool) -> f64 {
    let w = (dt[2] + dt[0]).min(gt[2] + gt[0]) - dt[0].max(gt[0]);
    if w <= 0.0 {
        return 0.0;
    }
    let h = (dt[3] + dt[1]).min(gt[3] + gt[1]) - dt[1].max(gt[1]);
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let da = dt[2] * dt[3];
    let u = if gt_crowd { da } else { gt[2] * gt[3] + da - i };
    i / u
}
