//! YOLOv7's OTA assignment (`ComputeLossOTA.build_targets`, SimOTA's dynamic-k matching),
//! image by image:
//!
//! 1. Candidates: the slots YOLOv5's rule gives every box of the image
//!    ([`build_targets`]: anchors within `anchor_t`, the box's cell and its two nearest
//!    neighbours), over all levels; a slot reached from two boxes is two candidates.
//! 2. Each candidate's prediction is decoded to a box in input pixels; `iou[g][j]` is the
//!    plain IoU of box `g` of the image with candidate `j` (any candidate of the image, not
//!    only those box `g` generated, as YOLOv7 does).
//! 3. `k[g] = max(1, floor(sum of the 10 largest iou[g][..]))` (fewer if there are fewer
//!    candidates).
//! 4. `cost[g][j] = sum_c BCE(sqrt(sigmoid(cls_jc) * sigmoid(obj_j)), onehot(class_g)_c) +
//!    3 * -ln(iou[g][j] + 1e-8)`: every box takes its `k[g]` cheapest candidates (ties to
//!    the earlier candidate: Rust's stable sort; torch's topk leaves them unspecified).
//! 5. A candidate taken by more than one box goes to the box of lowest cost among all the
//!    image's boxes (YOLOv7 takes the argmin over every box, not only over those that took
//!    it): each candidate learns at most one box.
//!
//! The loss then runs on the matches as on YOLOv5's assignment, with the matched box's
//! coordinates relative to the candidate's cell. The matching is computed without gradient,
//! in f64 on the CPU, from the detached predictions of the candidates only.

use burn::prelude::*;
use citrus_model::HeadSpec;

use super::{Assigned, Target, build_targets, flatten_map};

/// Candidates per box whose IoUs are summed for its dynamic k (YOLOv7: 10).
pub const TOP_IOUS: usize = 10;
/// Weight of the IoU cost against the class cost (YOLOv7: 3).
pub const IOU_COST_WEIGHT: f64 = 3.0;

/// A slot matched by OTA: the level, the slot with the matched box (`tbox` relative to the
/// slot's cell), and the box's index in the batch's target list.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtaMatch {
    /// Detection level, lowest first.
    pub level: usize,
    /// The slot and the box it learns, in grid units of the level.
    pub slot: Assigned,
    /// Index of the matched box in the targets given.
    pub target: usize,
}

/// One candidate of an image: its slot and the decoded prediction.
struct Candidate {
    level: usize,
    slot: Assigned,
    /// Predicted box, `[x1, y1, x2, y2]` in input pixels.
    xyxy: [f64; 4],
    /// `sqrt(sigmoid(cls_c) * sigmoid(obj))` per class.
    score: Vec<f64>,
}

/// The OTA matches of a batch, per level (lowest first), in image order and, within an
/// image, in candidate order. `maps`: the raw head outputs `[B, A * no, H, W]` (only read,
/// detached); `targets`: normalised boxes.
pub fn assign(
    spec: &HeadSpec,
    maps: &[Tensor<4>],
    targets: &[Target],
    anchor_t: f32,
) -> Vec<Vec<OtaMatch>> {
    let flats: Vec<Tensor<2>> = maps
        .iter()
        .map(|m| flatten_map(m.clone().detach(), spec))
        .collect();
    let grids: Vec<(usize, usize)> = maps.iter().map(|m| (m.dims()[2], m.dims()[3])).collect();
    let batch = maps.first().map_or(0, |m| m.dims()[0]);
    assign_flat(spec, &flats, &grids, batch, targets, anchor_t)
}

/// [`assign`] on the maps flattened to rows `(b, a, gj, gi)` x `no` ([`flatten_map`]).
pub(crate) fn assign_flat(
    spec: &HeadSpec,
    flats: &[Tensor<2>],
    grids: &[(usize, usize)],
    batch: usize,
    targets: &[Target],
    anchor_t: f32,
) -> Vec<Vec<OtaMatch>> {
    let nl = grids.len();
    let mut out = vec![Vec::new(); nl];
    if targets.is_empty() || nl == 0 {
        return out;
    }
    let cands = build_targets(targets, spec, grids, anchor_t);
    let preds = gather(spec, flats, grids, &cands);
    // Input size in pixels, from the lowest level.
    let (img_h, img_w) = (
        (grids[0].0 * spec.strides[0]) as f64,
        (grids[0].1 * spec.strides[0]) as f64,
    );
    for b in 0..batch {
        let gts: Vec<usize> = (0..targets.len())
            .filter(|&t| targets[t].batch_index == b)
            .collect();
        if gts.is_empty() {
            continue;
        }
        let image: Vec<Candidate> = (0..nl)
            .flat_map(|i| {
                let (cands, preds) = (&cands[i], &preds[i]);
                (0..cands.len())
                    .filter(move |&k| cands[k].batch == b)
                    .map(move |k| decode(spec, i, cands[k], &preds[k]))
            })
            .collect();
        if image.is_empty() {
            continue;
        }
        let boxes: Vec<&Target> = gts.iter().map(|&t| &targets[t]).collect();
        for (j, g) in match_image(&boxes, &image, img_w, img_h) {
            let c = &image[j];
            let t = boxes[g];
            let (h, w) = grids[c.level];
            let (gx, gy) = (t.cx * w as f32, t.cy * h as f32);
            let mut slot = c.slot;
            slot.tbox = [
                gx - slot.gi as f32,
                gy - slot.gj as f32,
                t.w * w as f32,
                t.h * h as f32,
            ];
            slot.class = t.class;
            out[c.level].push(OtaMatch {
                level: c.level,
                slot,
                target: gts[g],
            });
        }
    }
    out
}

/// The raw outputs of every candidate row, per level (`no` values each).
fn gather(
    spec: &HeadSpec,
    flats: &[Tensor<2>],
    grids: &[(usize, usize)],
    cands: &[Vec<Assigned>],
) -> Vec<Vec<Vec<f32>>> {
    let na = spec.anchors_per_level();
    let no = spec.outputs_per_anchor();
    cands
        .iter()
        .enumerate()
        .map(|(i, asg)| {
            if asg.is_empty() {
                return Vec::new();
            }
            let (h, w) = grids[i];
            let rows: Vec<i64> = asg
                .iter()
                .map(|a| (((a.batch * na + a.anchor) * h + a.gj) * w + a.gi) as i64)
                .collect();
            let device = flats[i].device();
            let idx = Tensor::<1, Int>::from_data(TensorData::new(rows, [asg.len()]), &device);
            let v: Vec<f32> = flats[i].clone().select(0, idx).into_data().iter().collect();
            v.chunks(no).map(|c| c.to_vec()).collect()
        })
        .collect()
}

fn sig(x: f32) -> f64 {
    1.0 / (1.0 + (-(x as f64)).exp())
}

/// A candidate's prediction as YOLOv7 decodes it for the matching: centre
/// `(2 sigmoid - 0.5 + cell) * stride`, size `(2 sigmoid)^2 * anchor`, in input pixels.
fn decode(spec: &HeadSpec, level: usize, slot: Assigned, p: &[f32]) -> Candidate {
    let s = spec.strides[level] as f64;
    let cx = (sig(p[0]) * 2.0 - 0.5 + slot.gi as f64) * s;
    let cy = (sig(p[1]) * 2.0 - 0.5 + slot.gj as f64) * s;
    let w = (sig(p[2]) * 2.0).powi(2) * slot.anchor_wh[0] as f64 * s;
    let h = (sig(p[3]) * 2.0).powi(2) * slot.anchor_wh[1] as f64 * s;
    let obj = sig(p[4]);
    Candidate {
        level,
        slot,
        xyxy: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
        score: p[5..].iter().map(|&c| (sig(c) * obj).sqrt()).collect(),
    }
}

/// Plain IoU of two xyxy boxes (YOLOv7's `box_iou`: no epsilon; a predicted box always
/// has an area).
fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// `BCE(y, t) = -(t ln y + (1 - t) ln(1 - y))`, `y` kept off 0 and 1 so a saturated score
/// costs a large finite amount (YOLOv7 goes through logits and would reach infinity).
fn bce(y: f64, t: f64) -> f64 {
    let y = y.clamp(1e-12, 1.0 - 1e-12);
    -(t * y.ln() + (1.0 - t) * (1.0 - y).ln())
}

/// The matching of one image: `(candidate, box)` pairs in candidate order. Boxes' sizes are
/// normalised by the input side `img_w` x `img_h`.
fn match_image(
    boxes: &[&Target],
    cands: &[Candidate],
    img_w: f64,
    img_h: f64,
) -> Vec<(usize, usize)> {
    let (ng, nc) = (boxes.len(), cands.len());
    let mut cost = vec![vec![0.0f64; nc]; ng];
    let mut k = vec![1usize; ng];
    for (g, t) in boxes.iter().enumerate() {
        let (cx, cy) = (t.cx as f64 * img_w, t.cy as f64 * img_h);
        let (w, h) = (t.w as f64 * img_w, t.h as f64 * img_h);
        let gt = [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0];
        let ious: Vec<f64> = cands.iter().map(|c| iou(&gt, &c.xyxy)).collect();
        let mut top = ious.clone();
        top.sort_by(|a, b| b.total_cmp(a));
        let sum: f64 = top.iter().take(TOP_IOUS).sum();
        // YOLOv7 truncates the sum to an integer (`.int()`), at least 1.
        k[g] = (sum.floor() as usize).max(1);
        for (j, c) in cands.iter().enumerate() {
            let cls: f64 = c
                .score
                .iter()
                .enumerate()
                .map(|(cl, &y)| bce(y, if cl == t.class { 1.0 } else { 0.0 }))
                .sum();
            cost[g][j] = cls + IOU_COST_WEIGHT * -(ious[j] + 1e-8).ln();
        }
    }
    // Each box takes its k cheapest candidates.
    let mut taken_by: Vec<Vec<usize>> = vec![Vec::new(); nc];
    for g in 0..ng {
        let mut order: Vec<usize> = (0..nc).collect();
        order.sort_by(|&a, &b| cost[g][a].total_cmp(&cost[g][b]));
        for &j in order.iter().take(k[g].min(nc)) {
            taken_by[j].push(g);
        }
    }
    // A candidate taken twice goes to the box of lowest cost among all boxes.
    taken_by
        .iter()
        .enumerate()
        .filter_map(|(j, by)| match by.len() {
            0 => None,
            1 => Some((j, by[0])),
            _ => {
                let best = (0..ng)
                    .min_by(|&a, &b| cost[a][j].total_cmp(&cost[b][j]))
                    .unwrap_or(by[0]);
                Some((j, best))
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target(batch_index: usize, class: usize, c: [f32; 4]) -> Target {
        Target {
            batch_index,
            class,
            cx: c[0],
            cy: c[1],
            w: c[2],
            h: c[3],
        }
    }

    fn cand(xyxy: [f64; 4], score: Vec<f64>) -> Candidate {
        Candidate {
            level: 0,
            slot: Assigned {
                batch: 0,
                anchor: 0,
                gj: 0,
                gi: 0,
                tbox: [0.0; 4],
                anchor_wh: [1.0, 1.0],
                class: 0,
            },
            xyxy,
            score,
        }
    }

    /// Two boxes on a 100x100 input and four candidates, by hand. Box A = [10, 10, 30, 30],
    /// box B = [20, 20, 40, 40]. Candidate 0 = A exactly (IoU with A 1, with B 1/7),
    /// 1 = [12, 12, 32, 32] (A 324/476 = 0.681, B 144/656 = 0.220), 2 = B exactly,
    /// 3 = [50, 50, 60, 60] (no overlap). k: A's IoUs sum to 1.824 -> 1, B's to 1.362 -> 1.
    /// Class scores all 0.5: the cost is the IoU's alone. A takes 0, B takes 2.
    /// A near copy of A (candidate 4, IoU with A 400/444.4 = 0.9, with B 0.169) raises A's
    /// sum to 2.724 -> k 2: A takes 0 and 4, B still 2.
    #[test]
    fn dynamic_k_and_lowest_cost() {
        let a = target(0, 0, [0.2, 0.2, 0.2, 0.2]);
        let b = target(0, 0, [0.3, 0.3, 0.2, 0.2]);
        let s = || vec![0.5];
        let mut cands = vec![
            cand([10.0, 10.0, 30.0, 30.0], s()),
            cand([12.0, 12.0, 32.0, 32.0], s()),
            cand([20.0, 20.0, 40.0, 40.0], s()),
            cand([50.0, 50.0, 60.0, 60.0], s()),
        ];
        let m = match_image(&[&a, &b], &cands, 100.0, 100.0);
        assert_eq!(m, vec![(0, 0), (2, 1)]);
        // [10, 10, 30, 30] vs [10, 10, 30, 32.22]: IoU 400 / 444.4 = 0.9.
        cands.push(cand([10.0, 10.0, 30.0, 30.0 + 20.0 / 9.0], s()));
        let m = match_image(&[&a, &b], &cands, 100.0, 100.0);
        assert_eq!(m, vec![(0, 0), (2, 1), (4, 0)]);
    }

    /// A candidate both boxes take goes to the cheaper box, and the class cost counts: two
    /// boxes of classes 0 and 1 over the same place, one candidate sure of class 1.
    #[test]
    fn shared_candidate_goes_to_the_cheaper_box() {
        let a = target(0, 0, [0.2, 0.2, 0.2, 0.2]);
        let b = target(0, 1, [0.21, 0.2, 0.2, 0.2]);
        let cands = vec![cand([11.0, 10.0, 31.0, 30.0], vec![0.1, 0.9])];
        let m = match_image(&[&a, &b], &cands, 100.0, 100.0);
        assert_eq!(m, vec![(0, 1)]);
        let cands = vec![cand([11.0, 10.0, 31.0, 30.0], vec![0.9, 0.1])];
        assert_eq!(match_image(&[&a, &b], &cands, 100.0, 100.0), vec![(0, 0)]);
    }
}
