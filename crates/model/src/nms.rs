//! Class-aware non-maximum suppression, shared by validation, `predict` and the robot.
//! Built on burn's NMS (`burn::vision::Nms`): boxes of different classes are shifted apart by
//! `class * offset` so one class-agnostic pass never lets classes suppress each other.

use burn::prelude::*;
use burn::vision::{Nms, NmsOptions};

use citrus_core::Detection;

/// Candidates kept (best scores first) before suppression: NMS is quadratic, and an
/// untrained model at validation's conf 0.001 proposes nearly every cell.
pub const MAX_CANDIDATES: usize = 3000;

/// Keeps the highest-scoring boxes with IoU at most `iou` to any kept box of the same class,
/// at most `max_det`, sorted by descending score.
pub fn nms(dets: &[Detection], iou: f32, max_det: usize) -> Vec<Detection> {
    if dets.is_empty() {
        return vec![];
    }
    let mut top;
    let dets = if dets.len() > MAX_CANDIDATES {
        top = dets.to_vec();
        top.select_nth_unstable_by(MAX_CANDIDATES, |a, b| b.score.total_cmp(&a.score));
        top.truncate(MAX_CANDIDATES);
        &top[..]
    } else {
        dets
    };
    let device = Device::default();
    // Larger than any coordinate, so shifted classes never overlap.
    let offset = dets
        .iter()
        .flat_map(|d| d.bbox.iter().map(|v| v.abs()))
        .fold(1.0f32, f32::max)
        * 4.0;
    let boxes: Vec<f32> = dets
        .iter()
        .flat_map(|d| {
            let o = d.class as f32 * offset;
            [d.bbox[0] + o, d.bbox[1] + o, d.bbox[2] + o, d.bbox[3] + o]
        })
        .collect();
    let scores: Vec<f32> = dets.iter().map(|d| d.score).collect();
    let n = dets.len();
    let boxes = Tensor::<2>::from_data(TensorData::new(boxes, [n, 4]), &device);
    let scores = Tensor::<1>::from_data(TensorData::new(scores, [n]), &device);
    let keep = boxes.nms(
        scores,
        NmsOptions {
            iou_threshold: iou,
            score_threshold: 0.0,
            max_output_boxes: max_det,
        },
    );
    let keep: Vec<i64> = keep.into_data().try_into_vec_as::<i64>().unwrap();
    keep.into_iter().map(|i| dets[i as usize]).collect()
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

    #[test]
    fn suppresses_within_a_class_only() {
        let d = vec![
            det([0.0, 0.0, 10.0, 10.0], 0.9, 0),
            det([1.0, 1.0, 11.0, 11.0], 0.8, 0), // IoU 0.68 with the first: suppressed
            det([1.0, 1.0, 11.0, 11.0], 0.7, 1), // same box, other class: kept
            det([20.0, 20.0, 30.0, 30.0], 0.6, 0), // disjoint: kept
        ];
        let k = nms(&d, 0.5, 100);
        assert_eq!(k.len(), 3);
        assert_eq!(k[0].score, 0.9);
        assert!(k.iter().any(|x| x.class == 1));
        assert!(!k.iter().any(|x| x.score == 0.8));
        // A looser threshold keeps the overlapping pair.
        assert_eq!(nms(&d, 0.7, 100).len(), 4);
        assert_eq!(nms(&d, 0.5, 2).len(), 2);
    }
}
