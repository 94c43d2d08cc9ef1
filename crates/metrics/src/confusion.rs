//! Detection confusion matrix with ultralytics' `ConfusionMatrix` semantics:
//! detections with score > `conf` (0.25) are matched to gt class-agnostically at
//! IoU > `iou_thres` (0.45), one-to-one by descending IoU; the matrix is
//! `[predicted][true]` with an extra background row (missed gt) and column
//! (false positives).

use citrus_core::geometry;
use serde::Serialize;

use super::{Detection, GroundTruth};

/// ultralytics' default minimum score (strictly greater) for a detection to count.
pub const DEFAULT_CONF: f64 = 0.25;
/// ultralytics' default IoU (strictly greater) for a detection-gt match.
pub const DEFAULT_IOU: f64 = 0.45;

/// IoU of two xyxy boxes as ultralytics `box_iou` (in f64, eps 1e-7 in the union), so the
/// matrix matches ultralytics' to the last count.
fn iou_xyxy(a: &[f32; 4], b: &[f32; 4]) -> f64 {
    geometry::iou_eps(&a.map(f64::from), &b.map(f64::from), 1e-7)
}

/// Counts of predicted class against true class over the images processed so far.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfusionMatrix {
    /// Classes, background excluded.
    pub num_classes: usize,
    /// Minimum score (strictly greater) of a counted detection.
    pub conf: f64,
    /// Minimum IoU (strictly greater) of a match.
    pub iou_thres: f64,
    /// `(num_classes + 1) x (num_classes + 1)`, `matrix[pred][true]`; index
    /// `num_classes` is background.
    pub matrix: Vec<Vec<u64>>,
}

impl ConfusionMatrix {
    /// An empty matrix with ultralytics' thresholds.
    pub fn new(num_classes: usize) -> Self {
        Self::with_thresholds(num_classes, DEFAULT_CONF, DEFAULT_IOU)
    }

    /// An empty matrix with explicit thresholds.
    pub fn with_thresholds(num_classes: usize, conf: f64, iou_thres: f64) -> Self {
        Self {
            num_classes,
            conf,
            iou_thres,
            matrix: vec![vec![0; num_classes + 1]; num_classes + 1],
        }
    }

    /// Add one image. Classes must be `< num_classes`.
    pub fn process_image(&mut self, dets: &[Detection], gts: &[GroundTruth]) {
        let bg = self.num_classes;
        let dets: Vec<&Detection> = dets
            .iter()
            .filter(|d| f64::from(d.score) > self.conf)
            .collect();
        // (gt, det, iou) above the threshold.
        let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
        for (g, gt) in gts.iter().enumerate() {
            for (d, det) in dets.iter().enumerate() {
                let iou = iou_xyxy(&gt.bbox, &det.bbox);
                if iou > self.iou_thres {
                    pairs.push((g, d, iou));
                }
            }
        }
        // ultralytics: sort by IoU, keep the best pair per detection, re-sort,
        // keep the best pair per gt. A detection whose best gt went to another
        // detection is not re-matched.
        pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
        let mut seen_det = vec![false; dets.len()];
        pairs.retain(|p| !std::mem::replace(&mut seen_det[p.1], true));
        let mut seen_gt = vec![false; gts.len()];
        pairs.retain(|p| !std::mem::replace(&mut seen_gt[p.0], true));

        let mut det_matched = vec![false; dets.len()];
        let mut gt_match: Vec<Option<usize>> = vec![None; gts.len()];
        for &(g, d, _) in &pairs {
            gt_match[g] = Some(d);
            det_matched[d] = true;
        }
        for (g, gt) in gts.iter().enumerate() {
            match gt_match[g] {
                Some(d) => self.matrix[dets[d].class][gt.class] += 1,
                None => self.matrix[bg][gt.class] += 1,
            }
        }
        for (d, det) in dets.iter().enumerate() {
            if !det_matched[d] {
                self.matrix[det.class][bg] += 1;
            }
        }
    }

    /// Each column (true class) divided by its sum, as ultralytics' normalized plot.
    pub fn normalized(&self) -> Vec<Vec<f64>> {
        let n = self.num_classes + 1;
        let col_sums: Vec<f64> = (0..n)
            .map(|t| self.matrix.iter().map(|row| row[t] as f64).sum())
            .collect();
        self.matrix
            .iter()
            .map(|row| {
                row.iter()
                    .zip(&col_sums)
                    .map(|(&v, &s)| v as f64 / (s + 1e-9))
                    .collect()
            })
            .collect()
    }

    /// Per class (background excluded): true positives (diagonal) and false
    /// positives (row sum minus diagonal), as ultralytics' `tp_fp`.
    pub fn tp_fp(&self) -> (Vec<u64>, Vec<u64>) {
        let nc = self.num_classes;
        let tp: Vec<u64> = (0..nc).map(|c| self.matrix[c][c]).collect();
        let fp: Vec<u64> = (0..nc)
            .map(|c| self.matrix[c].iter().sum::<u64>() - self.matrix[c][c])
            .collect();
        (tp, fp)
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

    /// Two classes. gt: A class 0, B class 1, C class 1.
    /// dets: on A class 0 (correct), on B class 0 (confused), on C but score 0.2
    /// (dropped -> C missed), a far class-1 box (false positive), and a second
    /// class-0 box on A with lower IoU (loses A -> false positive).
    #[test]
    fn small_case() {
        let a = [0.0, 0.0, 10.0, 10.0];
        let b = [20.0, 0.0, 30.0, 10.0];
        let c = [40.0, 0.0, 50.0, 10.0];
        let gts = [gt(a, 0), gt(b, 1), gt(c, 1)];
        let dets = [
            det(a, 0.9, 0),
            det(b, 0.8, 0),
            det(c, 0.2, 1),
            det([100.0, 100.0, 110.0, 110.0], 0.7, 1),
            det([0.0, 0.0, 10.0, 8.0], 0.6, 0),
        ];
        let mut cm = ConfusionMatrix::new(2);
        cm.process_image(&dets, &gts);
        // rows: predicted 0, 1, background; columns: true 0, 1, background.
        assert_eq!(cm.matrix, vec![vec![1, 1, 1], vec![0, 0, 1], vec![0, 1, 0]]);
        // Image without gt: confident detections are background false positives.
        cm.process_image(&[det(a, 0.3, 1), det(a, 0.25, 1)], &[]);
        assert_eq!(cm.matrix[1][2], 2);
        // Image without detections: all gt missed.
        cm.process_image(&[], &[gt(a, 0)]);
        assert_eq!(cm.matrix[2][0], 1);
        let (tp, fp) = cm.tp_fp();
        assert_eq!(tp, vec![1, 0]);
        assert_eq!(fp, vec![2, 2]);
        let n = cm.normalized();
        assert!((n[0][0] - 0.5).abs() < 1e-6 && (n[2][0] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn iou_xyxy_values() {
        let v = iou_xyxy(&[0.0, 0.0, 10.0, 10.0], &[5.0, 0.0, 15.0, 10.0]);
        assert!((v - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(iou_xyxy(&[0.0, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
    }
}
