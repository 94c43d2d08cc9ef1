//! citrus-metrics: the detection metrics of the workspace, without Burn.
//!
//! It owns the numbers every report and paper table is made of, so a metrics job (scoring a
//! COCO results file, drawing a report) builds and runs without the model or tensor crates:
//!
//! - [`coco`]: the COCO (pycocotools `COCOeval`) matching and accumulation, the
//!   only AP implementation; [`coco_json`] loads COCO JSON files into it, and
//!   [`coco_files`] is the whole files-to-table job of `coco_eval` and `eval --coco-gt`.
//! - [`ap`]: ultralytics-style P/R/F1 curves over confidence and the best-F1 point.
//! - [`confusion`]: ultralytics-style confusion matrix.
//! - [`explain`]: the numbers that explain a low mAP50 ([`Explain`]: mAP at IoU 0.3 and
//!   0.4, label/prediction size ratios, confident predictions matching no label).
//! - [`Evaluator`]: per-image accumulator for the training loop, giving a [`Summary`].
//! - [`report`]: `metrics.json`, `metrics.txt` and PNG plots; [`plots`]: the plots.
//! - [`sheet`]: the contact sheet, crops of the confident predictions no label matches and
//!   of the labels no prediction matches ([`Evaluator::worst`], [`write_contact_sheet`]).
//! - [`mot`]: tracking metrics on MOT Challenge files: CLEAR MOT as motmetrics, IDF1, HOTA as
//!   TrackEval ([`mot::evaluate_files`] is `eval --mot-gt`'s job).
//! - [`MetricsError`]: why a job failed, naming the file.
//!
//! Boxes here are plain `[f32; 4]` xyxy in pixels of the original image, so
//! this crate does not depend on the model or tensor crates.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod ap;
pub mod coco;
pub mod coco_files;
pub mod coco_json;
pub mod confusion;
mod error;
pub mod explain;
pub mod mot;
pub mod plots;
pub mod report;
pub mod sheet;

use serde::{Deserialize, Serialize};

pub use coco::{CocoParams, CocoStats};
pub use coco_files::evaluate_coco_files;
pub use coco_json::CocoJsonError;
pub use confusion::ConfusionMatrix;
pub use error::MetricsError;
pub use explain::Explain;
pub use report::write_report;
pub use sheet::{Worst, write_contact_sheet};

/// A predicted box, `[x1, y1, x2, y2]` in original-image pixels: the workspace's one
/// detection type, from `citrus_core`.
pub use citrus_core::Detection;

/// A ground-truth box, `[x1, y1, x2, y2]` in original-image pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// `[x1, y1, x2, y2]` in original-image pixels.
    pub bbox: [f32; 4],
    /// Class index in `0..num_classes`.
    pub class: usize,
}

/// Settings of an [`Evaluator`]; the defaults are pycocotools' and ultralytics'.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalConfig {
    /// COCO parameters (IoU/recall thresholds, max dets per image and class, area ranges).
    pub coco: CocoParams,
    /// Confusion matrix: minimum score (strictly greater), default 0.25.
    pub confusion_conf: f64,
    /// Confusion matrix: IoU for a match (strictly greater), default 0.45.
    pub confusion_iou: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            coco: CocoParams::default(),
            confusion_conf: confusion::DEFAULT_CONF,
            confusion_iou: confusion::DEFAULT_IOU,
        }
    }
}

/// Metrics of one class. AP values are -1 when the class has no gt (COCO).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClassMetrics {
    /// Class index.
    pub class: usize,
    /// Class name, as given to the [`Evaluator`].
    pub name: String,
    /// Images that contain at least one gt of this class.
    pub images: usize,
    /// Ground-truth boxes of this class.
    pub instances: usize,
    /// Detections of this class that were evaluated.
    pub predictions: usize,
    /// Precision at the best-F1 confidence of the whole model (not of this class).
    pub precision: f64,
    /// Recall at that same confidence.
    pub recall: f64,
    /// F1 at that same confidence.
    pub f1: f64,
    /// COCO AP at IoU 0.50 (area all, 100 dets).
    pub ap50: f64,
    /// COCO AP at IoU 0.75.
    pub ap75: f64,
    /// COCO AP averaged over IoU 0.50:0.95.
    pub ap50_95: f64,
}

/// Curves for the report plots.
#[derive(Clone, Debug, Serialize)]
pub struct Curves {
    /// P/R/F1 over confidence (ultralytics `ap_per_class`).
    pub confidence: ap::ConfidenceCurves,
    /// COCO recall thresholds (x of the PR curve).
    pub recall_thrs: Vec<f64>,
    /// Per class, COCO interpolated precision at IoU 0.5 for each recall
    /// threshold; `None` for classes without gt.
    pub pr50: Vec<Option<Vec<f64>>>,
}

/// Result of an evaluation.
///
/// P/R/F1 and the confidence curves use the COCO matches at IoU 0.5 (area
/// "all", the top `max_dets[2]` = 100 detections per image and class, crowd
/// matches left out), so they count the same true positives as AP50.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Class names, index = class.
    pub names: Vec<String>,
    /// Images evaluated.
    pub images: usize,
    /// Ground-truth boxes.
    pub instances: usize,
    /// Mean over classes with gt of precision at the best-F1 confidence.
    pub precision: f64,
    /// Mean over classes with gt of recall at that confidence.
    pub recall: f64,
    /// Mean over classes with gt of F1 at that confidence.
    pub f1: f64,
    /// The confidence of that operating point.
    pub best_conf: f64,
    /// COCO AP@0.5; 0 when there is no gt at all (`coco` keeps pycocotools' -1), so
    /// model selection never sees a negative score.
    pub map50: f64,
    /// COCO AP@0.75, 0 when there is no gt.
    pub map75: f64,
    /// COCO AP@[.5:.95], 0 when there is no gt.
    pub map50_95: f64,
    /// What explains the figure: `map30`, `map40`, the box ratios, `unmatched_confident`
    /// and `matched30`, at the top level of `metrics.json`.
    #[serde(flatten)]
    pub explain: Explain,
    /// The 12 numbers of pycocotools' `summarize()`.
    pub coco: CocoStats,
    /// One entry per class, index = class.
    pub per_class: Vec<ClassMetrics>,
    /// Detections dropped because their score or box was not finite.
    pub invalid_detections: usize,
    /// Confusion matrix at [`EvalConfig`]'s confidence and IoU.
    pub confusion: ConfusionMatrix,
    /// Data of the report plots (left out of `metrics.json`).
    #[serde(skip)]
    pub curves: Curves,
}

impl Summary {
    /// Model-selection score, as ultralytics: `0.1 * mAP50 + 0.9 * mAP50-95`.
    pub fn fitness(&self) -> f64 {
        0.1 * self.map50 + 0.9 * self.map50_95
    }
}

/// Accumulates detections and ground truth image by image (the validation
/// loop calls [`Evaluator::add_image`] once per image) and computes a [`Summary`].
#[derive(Clone, Debug)]
pub struct Evaluator {
    names: Vec<String>,
    config: EvalConfig,
    images: Vec<coco::CocoImage>,
    confusion: ConfusionMatrix,
    invalid_detections: usize,
}

fn xyxy_to_xywh(b: &[f32; 4]) -> [f64; 4] {
    let [x1, y1, x2, y2] = b.map(f64::from);
    // A degenerate (inverted) box has no area rather than a negative one.
    [x1, y1, (x2 - x1).max(0.0), (y2 - y1).max(0.0)]
}

impl Evaluator {
    /// An evaluator for classes `0..class_names.len()` with default settings.
    pub fn new(class_names: Vec<String>) -> Self {
        Self::with_config(class_names, EvalConfig::default())
    }

    /// An evaluator for classes `0..class_names.len()` with explicit settings.
    pub fn with_config(class_names: Vec<String>, config: EvalConfig) -> Self {
        let nc = class_names.len();
        Self {
            confusion: ConfusionMatrix::with_thresholds(
                nc,
                config.confusion_conf,
                config.confusion_iou,
            ),
            names: class_names,
            config,
            images: Vec::new(),
            invalid_detections: 0,
        }
    }

    /// Images added so far.
    pub fn num_images(&self) -> usize {
        self.images.len()
    }

    /// Add the detections (after NMS, any confidence) and gt of one image.
    /// Detections with a non-finite score or box are dropped and counted in
    /// [`Summary::invalid_detections`] (a diverging model must not abort validation).
    ///
    /// # Panics
    /// If a class is `>= class_names.len()`.
    pub fn add_image(&mut self, dets: &[Detection], gts: &[GroundTruth]) {
        let nc = self.names.len();
        for d in dets {
            assert!(d.class < nc, "detection class {} >= {nc} classes", d.class);
        }
        for g in gts {
            assert!(
                g.class < nc,
                "ground-truth class {} >= {nc} classes",
                g.class
            );
        }
        let valid: Vec<Detection> = dets
            .iter()
            .filter(|d| d.score.is_finite() && d.bbox.iter().all(|v| v.is_finite()))
            .copied()
            .collect();
        self.invalid_detections += dets.len() - valid.len();
        self.confusion.process_image(&valid, gts);
        let image = coco::CocoImage {
            gts: gts
                .iter()
                .map(|g| {
                    let bbox = xyxy_to_xywh(&g.bbox);
                    coco::CocoGt {
                        category: g.class,
                        bbox,
                        area: bbox[2] * bbox[3],
                        iscrowd: false,
                    }
                })
                .collect(),
            dts: valid
                .iter()
                .map(|d| {
                    let bbox = xyxy_to_xywh(&d.bbox);
                    coco::CocoDt {
                        category: d.class,
                        bbox,
                        area: bbox[2] * bbox[3],
                        score: f64::from(d.score),
                    }
                })
                .collect(),
        };
        self.images.push(image);
    }

    /// The boxes of the contact sheet over the images added so far: the top `n` confident
    /// predictions no label matches and the top `n` labels no prediction matches, at the
    /// loose matching of [`Summary::explain`] (see [`sheet::worst`]). Image indices are the
    /// order of the [`Evaluator::add_image`] calls; draw it with [`write_contact_sheet`].
    pub fn worst(&self, n: usize) -> Worst {
        sheet::worst(&self.images, self.names.len(), &self.config.coco, n)
    }

    /// Compute all metrics over the images added so far.
    pub fn summary(&self) -> Summary {
        let nc = self.names.len();
        let ev = coco::evaluate(&self.images, nc, &self.config.coco);
        let outcomes: Vec<ap::ScoredOutcome> = ev
            .outcomes50
            .iter()
            .map(|o| ap::ScoredOutcome {
                class: o.category,
                score: o.score,
                tp: o.tp,
            })
            .collect();
        let conf_curves = ap::confidence_curves(&outcomes, &ev.num_gt, nc);
        let bi = conf_curves.best_index;

        let mut images_with = vec![0usize; nc];
        for img in &self.images {
            let mut seen = vec![false; nc];
            for g in &img.gts {
                seen[g.category] = true;
            }
            for (c, s) in seen.iter().enumerate() {
                images_with[c] += usize::from(*s);
            }
        }
        let mut predictions = vec![0usize; nc];
        for o in &ev.outcomes50 {
            predictions[o.category] += 1;
        }
        let per_class: Vec<ClassMetrics> = (0..nc)
            .map(|c| ClassMetrics {
                class: c,
                name: self.names[c].clone(),
                images: images_with[c],
                instances: ev.num_gt[c],
                predictions: predictions[c],
                precision: conf_curves.precision[c][bi],
                recall: conf_curves.recall[c][bi],
                f1: conf_curves.f1[c][bi],
                ap50: ev.category_ap(c, Some(0.5)),
                ap75: ev.category_ap(c, Some(0.75)),
                ap50_95: ev.category_ap(c, None),
            })
            .collect();
        let with_gt = &conf_curves.classes_with_gt;
        let mean_at = |curves: &[Vec<f64>]| {
            if with_gt.is_empty() {
                0.0
            } else {
                with_gt.iter().map(|&c| curves[c][bi]).sum::<f64>() / with_gt.len() as f64
            }
        };
        let nonneg = |v: f64| v.max(0.0);
        Summary {
            names: self.names.clone(),
            images: self.images.len(),
            instances: ev.num_gt.iter().sum(),
            precision: mean_at(&conf_curves.precision),
            recall: mean_at(&conf_curves.recall),
            f1: mean_at(&conf_curves.f1),
            best_conf: conf_curves.best_conf(),
            map50: nonneg(ev.stats.ap50),
            map75: nonneg(ev.stats.ap75),
            map50_95: nonneg(ev.stats.ap),
            explain: Explain::compute(&self.images, nc, &self.config.coco),
            coco: ev.stats,
            per_class,
            invalid_detections: self.invalid_detections,
            confusion: self.confusion.clone(),
            curves: Curves {
                recall_thrs: ev.params.rec_thrs.clone(),
                pr50: (0..nc).map(|c| ev.pr_curve(c, 0.5)).collect(),
                confidence: conf_curves,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(b: [f32; 4], score: f32, class: usize) -> Detection {
        Detection {
            bbox: b,
            score,
            class,
        }
    }
    fn gt(b: [f32; 4], class: usize) -> GroundTruth {
        GroundTruth { bbox: b, class }
    }

    /// The evaluator gives the same COCO numbers as the core on the same boxes,
    /// converted from xyxy, and fills per-class values.
    #[test]
    fn evaluator_matches_hand_computed_case() {
        let mut ev = Evaluator::new(vec!["orange".into(), "lemon".into()]);
        // Same as coco::tests::hand_computed_101_point_ap, split over two images.
        ev.add_image(
            &[
                det([0.0, 0.0, 50.0, 50.0], 0.9, 0),
                det([400.0, 400.0, 450.0, 450.0], 0.8, 0),
            ],
            &[
                gt([0.0, 0.0, 50.0, 50.0], 0),
                gt([100.0, 0.0, 150.0, 50.0], 0),
            ],
        );
        ev.add_image(
            &[
                det([0.0, 0.0, 50.0, 50.0], 0.7, 0),
                det([f32::NAN, 0.0, 1.0, 1.0], 0.95, 0),
            ],
            &[gt([0.0, 0.0, 50.0, 50.0], 0)],
        );
        ev.add_image(&[det([100.0, 0.0, 150.0, 50.0], 0.6, 0)], &[]);
        let s = ev.summary();
        assert_eq!(s.images, 3);
        assert_eq!(s.instances, 3);
        assert_eq!(s.invalid_detections, 1);
        // Ranks TP(.9) FP(.8) TP(.7) FP(.6: its gt is in image 1, it is in image 3).
        // rc 1/3 1/3 2/3 2/3; pr 1 .5 .667 .5 -> envelope 1 .667 .667 .5.
        // r <= 1/3: 34 thresholds at 1; 1/3 < r <= 2/3 (0.34..0.66): 33 at 2/3; rest 0.
        let expect = (34.0 + 33.0 * (2.0 / 3.0)) / 101.0;
        assert!((s.map50 - expect).abs() < 1e-9, "{}", s.map50);
        assert!((s.map50_95 - expect).abs() < 1e-9);
        assert!((s.fitness() - expect).abs() < 1e-9);
        assert_eq!(s.per_class[0].instances, 3);
        assert_eq!(s.per_class[0].images, 2);
        assert_eq!(s.per_class[0].predictions, 4);
        assert_eq!(s.per_class[1].ap50, -1.0);
        assert!(s.curves.pr50[1].is_none());
        // F1 over confidence: 0.4-0.67 above 0.7, 2/3 at 0.7 (p = r = 2/3), 0.57
        // below 0.6 (p 1/2, r 2/3). The smoothed peak lies where recall is 2/3.
        assert!(s.best_conf > 0.6 && s.best_conf < 0.7, "{}", s.best_conf);
        assert!((s.recall - 2.0 / 3.0).abs() < 1e-9, "{}", s.recall);
        assert!(
            s.precision > 0.5 && s.precision < 2.0 / 3.0,
            "{}",
            s.precision
        );
        // Confusion (score > .25, IoU > .45): image 1 gt A matched, gt B missed,
        // far det a false positive; image 2 matched; image 3 a false positive.
        assert_eq!(s.confusion.matrix[0][0], 2);
        assert_eq!(s.confusion.matrix[2][0], 1);
        assert_eq!(s.confusion.matrix[0][2], 2);
    }

    #[test]
    fn no_ground_truth_gives_zero_not_minus_one() {
        let mut ev = Evaluator::new(vec!["orange".into()]);
        ev.add_image(&[det([0.0, 0.0, 5.0, 5.0], 0.5, 0)], &[]);
        let s = ev.summary();
        assert_eq!(s.coco.ap, -1.0);
        assert_eq!(s.map50_95, 0.0);
        assert_eq!(s.fitness(), 0.0);
        assert_eq!(s.precision, 0.0);
    }

    #[test]
    #[should_panic(expected = "detection class 3")]
    fn class_out_of_range_panics() {
        let mut ev = Evaluator::new(vec!["orange".into()]);
        ev.add_image(&[det([0.0, 0.0, 5.0, 5.0], 0.5, 3)], &[]);
    }
}
