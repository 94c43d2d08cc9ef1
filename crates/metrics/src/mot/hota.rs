//! HOTA (Luiten et al., IJCV 2021) as TrackEval's `HOTA.eval_sequence` computes it.
//!
//! First over all frames, a global alignment score per (gt id, predicted id): the pair's
//! summed per-frame "IoU of IoUs" (its box IoU over the IoU mass both boxes have with
//! everything in the frame) over its frames together. Then per frame the boxes are matched
//! once by maximum total of alignment x IoU (scipy's pairs, through
//! [`linear_sum_assignment`]), and for each alpha in 0.05, 0.10, ..., 0.95 the matched pairs
//! of IoU at least alpha are true positives. Per alpha: DetA = TP / (TP + FN + FP), AssA the
//! TP-weighted mean over matched pairs of the pair's TPA / (TPA + FNA + FPA), LocA the mean
//! IoU of the TPs, HOTA = sqrt(DetA x AssA). The reported HOTA, DetA, AssA, LocA are the
//! means over the 19 alphas.
//!
//! The per-pair counts are kept only for pairs that ever share a frame, so the work and
//! memory follow the boxes, not (gt ids x predicted ids).

use std::collections::{BTreeSet, HashMap};

use citrus_core::geometry;
use citrus_track::assign::linear_sum_assignment;
use serde::Serialize;

use super::clear::check_matrix;
use super::file::{MotBox, MotError, MotSequence};

/// numpy's `np.finfo(float).eps`, TrackEval's tolerance.
const EPS: f64 = f64::EPSILON;

/// Number of alphas (TrackEval's `np.arange(0.05, 0.99, 0.05)`).
pub const NUM_ALPHAS: usize = 19;

/// The alpha thresholds, bit for bit as numpy's `arange(0.05, 0.99, 0.05)`.
pub fn alphas() -> [f64; NUM_ALPHAS] {
    std::array::from_fn(|i| 0.05 + i as f64 * 0.05)
}

/// The HOTA family per alpha (TrackEval's arrays).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HotaCurves {
    /// The thresholds.
    pub alpha: Vec<f64>,
    /// HOTA = sqrt(DetA x AssA).
    pub hota: Vec<f64>,
    /// Detection accuracy TP / (TP + FN + FP).
    pub deta: Vec<f64>,
    /// Association accuracy.
    pub assa: Vec<f64>,
    /// Detection recall TP / (TP + FN).
    pub detre: Vec<f64>,
    /// Detection precision TP / (TP + FP).
    pub detpr: Vec<f64>,
    /// Association recall.
    pub assre: Vec<f64>,
    /// Association precision.
    pub asspr: Vec<f64>,
    /// Localisation accuracy: mean IoU of the TPs (1 with none).
    pub loca: Vec<f64>,
    /// Open-world tracking accuracy sqrt(DetRe x AssA).
    pub owta: Vec<f64>,
    /// True positives.
    pub tp: Vec<f64>,
    /// False negatives (`fn` in JSON).
    #[serde(rename = "fn")]
    pub fn_: Vec<f64>,
    /// False positives.
    pub fp: Vec<f64>,
}

/// TrackEval's box IoU (`_calculate_box_ious`): 0 where either box or the union has no
/// area (at most `eps`).
fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let inter = geometry::intersection(a, b);
    let (aa, ab) = (geometry::area(a), geometry::area(b));
    let union = aa + ab - inter;
    if aa <= EPS || ab <= EPS || union <= EPS {
        0.0
    } else {
        inter / union
    }
}

fn per_alpha(f: impl Fn(usize) -> f64) -> Vec<f64> {
    (0..NUM_ALPHAS).map(f).collect()
}

/// The boxes of frame `f` of `seq` (none where the frame is absent).
fn boxes<'a>(seq: &'a MotSequence, f: &u64) -> &'a [MotBox] {
    seq.frames.get(f).map_or(&[], Vec::as_slice)
}

/// Ids as dense indices, in sorted order (as TrackEval renumbers them).
fn id_index(seq: &MotSequence) -> HashMap<i64, usize> {
    let ids: BTreeSet<i64> = seq.frames.values().flatten().map(|b| b.id).collect();
    ids.into_iter().enumerate().map(|(k, id)| (id, k)).collect()
}

/// Both sequences, the union of their frames and each side's dense id indices.
struct Sides<'a> {
    gt: &'a MotSequence,
    pred: &'a MotSequence,
    frames: BTreeSet<u64>,
    gix: HashMap<i64, usize>,
    pix: HashMap<i64, usize>,
}

/// What the first pass over the frames gathers.
struct Alignment {
    /// Per frame (in `Sides::frames` order), the gt x pred IoU matrix, row-major.
    sims: Vec<Vec<f64>>,
    /// Boxes per gt id.
    gt_count: Vec<f64>,
    /// Boxes per predicted id.
    pr_count: Vec<f64>,
    /// Global alignment score per (gt id, predicted id) that ever share a frame.
    gas: HashMap<(usize, usize), f64>,
}

/// What the second pass (the per-frame matching) counts, per alpha.
struct Matching {
    tp: [f64; NUM_ALPHAS],
    fn_: [f64; NUM_ALPHAS],
    fp: [f64; NUM_ALPHAS],
    /// Summed IoU of the true positives.
    loca_sum: [f64; NUM_ALPHAS],
    /// Per alpha, the frames in which each (gt id, predicted id) pair was a true positive.
    matches: Vec<HashMap<(usize, usize), f64>>,
}

/// Computes the curves over every frame of either sequence.
pub(crate) fn hota(gt: &MotSequence, pred: &MotSequence) -> Result<HotaCurves, MotError> {
    let alpha = alphas();
    let (n_gt, n_pr) = (gt.num_boxes(), pred.num_boxes());
    if n_pr == 0 || n_gt == 0 {
        return Ok(empty_curves(&alpha, n_gt, n_pr));
    }
    let sides = Sides {
        gt,
        pred,
        frames: gt
            .frames
            .keys()
            .chain(pred.frames.keys())
            .copied()
            .collect(),
        gix: id_index(gt),
        pix: id_index(pred),
    };
    let align = align(&sides)?;
    let matching = match_frames(&sides, &align, &alpha);
    Ok(scores(&alpha, &align, &matching))
}

/// TrackEval's early return with no boxes on a side: only the counts and LocA = 1.
fn empty_curves(alpha: &[f64; NUM_ALPHAS], n_gt: usize, n_pr: usize) -> HotaCurves {
    // Every ratio stays 0.
    let (f_n, f_p) = if n_pr == 0 {
        (n_gt as f64, 0.0)
    } else {
        (0.0, n_pr as f64)
    };
    HotaCurves {
        alpha: alpha.to_vec(),
        hota: vec![0.0; NUM_ALPHAS],
        deta: vec![0.0; NUM_ALPHAS],
        assa: vec![0.0; NUM_ALPHAS],
        detre: vec![0.0; NUM_ALPHAS],
        detpr: vec![0.0; NUM_ALPHAS],
        assre: vec![0.0; NUM_ALPHAS],
        asspr: vec![0.0; NUM_ALPHAS],
        loca: vec![1.0; NUM_ALPHAS],
        owta: vec![0.0; NUM_ALPHAS],
        tp: vec![0.0; NUM_ALPHAS],
        fn_: vec![f_n; NUM_ALPHAS],
        fp: vec![f_p; NUM_ALPHAS],
    }
}

/// The `n x m` row-major IoU matrix of one frame's gt boxes `g` against its predictions `p`.
fn frame_similarity(g: &[MotBox], p: &[MotBox]) -> Vec<f64> {
    let m = p.len();
    let mut sim = vec![0.0f64; g.len() * m];
    for (i, a) in g.iter().enumerate() {
        let ab = a.xyxy();
        for (j, b) in p.iter().enumerate() {
            sim[i * m + j] = iou(&ab, &b.xyxy());
        }
    }
    sim
}

/// First pass: per-frame IoUs, per-id box counts and the global alignment score per pair.
fn align(sides: &Sides) -> Result<Alignment, MotError> {
    let (gix, pix) = (&sides.gix, &sides.pix);
    let mut gt_count = vec![0.0f64; gix.len()];
    let mut pr_count = vec![0.0f64; pix.len()];
    let mut potential: HashMap<(usize, usize), f64> = HashMap::new();
    let mut sims: Vec<Vec<f64>> = Vec::with_capacity(sides.frames.len());
    for f in &sides.frames {
        let g = boxes(sides.gt, f);
        let p = boxes(sides.pred, f);
        check_matrix("HOTA frame similarity matrix", g.len(), p.len())?;
        let (n, m) = (g.len(), p.len());
        let sim = frame_similarity(g, p);
        let row_sum: Vec<f64> = (0..n)
            .map(|i| sim[i * m..(i + 1) * m].iter().sum())
            .collect();
        let col_sum: Vec<f64> = (0..m)
            .map(|j| (0..n).map(|i| sim[i * m + j]).sum())
            .collect();
        for i in 0..n {
            for j in 0..m {
                let s = sim[i * m + j];
                let denom = col_sum[j] + row_sum[i] - s;
                if denom > EPS && s != 0.0 {
                    *potential
                        .entry((gix[&g[i].id], pix[&p[j].id]))
                        .or_insert(0.0) += s / denom;
                }
            }
        }
        for a in g {
            gt_count[gix[&a.id]] += 1.0;
        }
        for b in p {
            pr_count[pix[&b.id]] += 1.0;
        }
        sims.push(sim);
    }
    let gas: HashMap<(usize, usize), f64> = potential
        .iter()
        .map(|(&(gi, pi), &pm)| ((gi, pi), pm / (gt_count[gi] + pr_count[pi] - pm)))
        .collect();
    Ok(Alignment {
        sims,
        gt_count,
        pr_count,
        gas,
    })
}

/// Second pass: per frame, the maximum alignment x IoU matching, counted per alpha.
fn match_frames(sides: &Sides, align: &Alignment, alpha: &[f64; NUM_ALPHAS]) -> Matching {
    let (gix, pix, gas) = (&sides.gix, &sides.pix, &align.gas);
    let mut out = Matching {
        tp: [0.0; NUM_ALPHAS],
        fn_: [0.0; NUM_ALPHAS],
        fp: [0.0; NUM_ALPHAS],
        loca_sum: [0.0; NUM_ALPHAS],
        matches: vec![HashMap::new(); NUM_ALPHAS],
    };
    for (f, sim) in sides.frames.iter().zip(&align.sims) {
        let g = boxes(sides.gt, f);
        let p = boxes(sides.pred, f);
        let (n, m) = (g.len(), p.len());
        if n == 0 || m == 0 {
            for a in 0..NUM_ALPHAS {
                out.fn_[a] += n as f64;
                out.fp[a] += m as f64;
            }
            continue;
        }
        let gi: Vec<usize> = g.iter().map(|b| gix[&b.id]).collect();
        let pi: Vec<usize> = p.iter().map(|b| pix[&b.id]).collect();
        let neg_score: Vec<f64> = (0..n * m)
            .map(|k| {
                let s = gas.get(&(gi[k / m], pi[k % m])).copied().unwrap_or(0.0);
                -(s * sim[k])
            })
            .collect();
        let pairs = linear_sum_assignment(&neg_score, n, m)
            .expect("finite costs: every assignment is feasible");
        for a in 0..NUM_ALPHAS {
            let mut count = 0usize;
            let mut loc = 0.0f64;
            for &(i, j) in &pairs {
                let s = sim[i * m + j];
                if s >= alpha[a] - EPS {
                    count += 1;
                    loc += s;
                    *out.matches[a].entry((gi[i], pi[j])).or_insert(0.0) += 1.0;
                }
            }
            out.tp[a] += count as f64;
            out.fn_[a] += (n - count) as f64;
            out.fp[a] += (m - count) as f64;
            if count > 0 {
                out.loca_sum[a] += loc;
            }
        }
    }
    out
}

/// Per alpha, the association, detection and localisation scores from the counts.
fn scores(alpha: &[f64; NUM_ALPHAS], align: &Alignment, matching: &Matching) -> HotaCurves {
    let Matching {
        tp,
        fn_,
        fp,
        loca_sum,
        matches,
    } = matching;
    let mut assa = [0.0f64; NUM_ALPHAS];
    let mut assre = [0.0f64; NUM_ALPHAS];
    let mut asspr = [0.0f64; NUM_ALPHAS];
    for a in 0..NUM_ALPHAS {
        let (mut sa, mut sr, mut sp) = (0.0f64, 0.0f64, 0.0f64);
        for (&(gi, pi), &mc) in &matches[a] {
            let (gc, pc) = (align.gt_count[gi], align.pr_count[pi]);
            sa += mc * (mc / (gc + pc - mc).max(1.0));
            sr += mc * (mc / gc.max(1.0));
            sp += mc * (mc / pc.max(1.0));
        }
        let t = tp[a].max(1.0);
        assa[a] = sa / t;
        assre[a] = sr / t;
        asspr[a] = sp / t;
    }
    let loca = per_alpha(|a| loca_sum[a].max(1e-10) / tp[a].max(1e-10));
    let detre = per_alpha(|a| tp[a] / (tp[a] + fn_[a]).max(1.0));
    let detpr = per_alpha(|a| tp[a] / (tp[a] + fp[a]).max(1.0));
    let deta = per_alpha(|a| tp[a] / (tp[a] + fn_[a] + fp[a]).max(1.0));
    HotaCurves {
        alpha: alpha.to_vec(),
        hota: per_alpha(|a| (deta[a] * assa[a]).sqrt()),
        owta: per_alpha(|a| (detre[a] * assa[a]).sqrt()),
        deta,
        assa: assa.to_vec(),
        detre,
        detpr,
        assre: assre.to_vec(),
        asspr: asspr.to_vec(),
        loca,
        tp: tp.to_vec(),
        fn_: fn_.to_vec(),
        fp: fp.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alphas_are_numpys() {
        let a = alphas();
        assert_eq!(a[0], 0.05);
        assert_eq!(a[2], 0.15000000000000002);
        assert_eq!(a[18], 0.9500000000000001);
    }

    #[test]
    fn trackeval_iou_zeroes_empty_boxes() {
        assert_eq!(iou(&[0.0, 0.0, 0.0, 5.0], &[0.0, 0.0, 5.0, 5.0]), 0.0);
        assert_eq!(
            iou(&[0.0, 0.0, 4.0, 4.0], &[2.0, 0.0, 6.0, 4.0]),
            8.0 / 24.0
        );
    }
}
