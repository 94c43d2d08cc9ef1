//! pycocotools' `evaluateImg` (matching per image, category and area range) and
//! `accumulate` (precision / recall over the images), giving a [`CocoEval`].

use rayon::prelude::*;

use super::summary::{CocoStats, mean_defined};
use super::{CocoDt, CocoGt, CocoImage, CocoParams, bbox_iou};

/// Sort key for descending score with numpy's tie semantics: `-0.0 == 0.0`
/// (adding 0.0 maps -0.0 to +0.0) and a total order so `sort_by` cannot panic.
fn desc_score(a: f64, b: f64) -> std::cmp::Ordering {
    (b + 0.0).total_cmp(&(a + 0.0))
}

/// `evaluateImg` result for one (image, category, area range).
#[derive(Clone, Debug)]
struct ImgEval {
    /// Scores of the kept detections, highest first (at most `max(max_dets)`).
    dt_scores: Vec<f64>,
    /// Index of each kept detection in its image's `dts`.
    dt_src: Vec<usize>,
    /// `[t * D + d]`: detection matched at IoU threshold t.
    dt_matched: Vec<bool>,
    /// `[t * D + d]`: detection ignored at threshold t.
    dt_ignore: Vec<bool>,
    /// `[t * D + d]`: index in its image's `gts` of the gt the detection matched at
    /// threshold t (`Some` exactly where `dt_matched` is set).
    dt_gt: Vec<Option<usize>>,
    /// Number of gt that are not ignored (crowd or outside the area range).
    num_gt: usize,
}

/// Evaluate one (image, category) for every area range; `None` when it has
/// neither gt nor detections (pycocotools stores `None` and skips it). Both come
/// with their index in the image's `gts` / `dts`.
fn evaluate_img_cat(
    gts: &[(usize, &CocoGt)],
    dts: &[(usize, &CocoDt)],
    params: &CocoParams,
) -> Option<Vec<ImgEval>> {
    if gts.is_empty() && dts.is_empty() {
        return None;
    }
    let max_det = params.max_dets.iter().copied().max().unwrap_or(0);
    let mut dts: Vec<(usize, &CocoDt)> = dts.to_vec();
    dts.sort_by(|a, b| desc_score(a.1.score, b.1.score));
    dts.truncate(max_det);
    let nd = dts.len();
    let ng = gts.len();
    // ious[d * ng + g] with gt in their original order.
    let mut ious = vec![0.0; nd * ng];
    for (d, (_, dt)) in dts.iter().enumerate() {
        for (g, (_, gt)) in gts.iter().enumerate() {
            ious[d * ng + g] = bbox_iou(&dt.bbox, &gt.bbox, gt.iscrowd);
        }
    }
    let nt = params.iou_thrs.len();
    let out = params
        .area_rngs
        .iter()
        .map(|rng| {
            let out_of_range = |a: f64| a < rng[0] || a > rng[1];
            let ignore_orig: Vec<bool> = gts
                .iter()
                .map(|(_, g)| g.iscrowd || out_of_range(g.area))
                .collect();
            // Stable "not ignored first" order, as np.argsort(kind='mergesort').
            let mut order: Vec<usize> = (0..ng).collect();
            order.sort_by_key(|&g| ignore_orig[g]);
            let gt_ig: Vec<bool> = order.iter().map(|&g| ignore_orig[g]).collect();
            let crowd: Vec<bool> = order.iter().map(|&g| gts[g].1.iscrowd).collect();
            let mut dt_matched = vec![false; nt * nd];
            let mut dt_ignore = vec![false; nt * nd];
            let mut dt_gt = vec![None; nt * nd];
            if nd > 0 && ng > 0 {
                for (t, &thr) in params.iou_thrs.iter().enumerate() {
                    let mut gt_matched = vec![false; ng];
                    for d in 0..nd {
                        let mut best = thr.min(1.0 - 1e-10);
                        let mut m: Option<usize> = None;
                        for j in 0..ng {
                            if gt_matched[j] && !crowd[j] {
                                continue;
                            }
                            if let Some(mj) = m
                                && !gt_ig[mj]
                                && gt_ig[j]
                            {
                                break;
                            }
                            let iou = ious[d * ng + order[j]];
                            if iou < best {
                                continue;
                            }
                            best = iou;
                            m = Some(j);
                        }
                        if let Some(mj) = m {
                            dt_ignore[t * nd + d] = gt_ig[mj];
                            dt_matched[t * nd + d] = true;
                            dt_gt[t * nd + d] = Some(gts[order[mj]].0);
                            gt_matched[mj] = true;
                        }
                    }
                }
            }
            for (d, (_, dt)) in dts.iter().enumerate() {
                if out_of_range(dt.area) {
                    for t in 0..nt {
                        if !dt_matched[t * nd + d] {
                            dt_ignore[t * nd + d] = true;
                        }
                    }
                }
            }
            ImgEval {
                dt_scores: dts.iter().map(|(_, d)| d.score).collect(),
                dt_src: dts.iter().map(|(i, _)| *i).collect(),
                dt_matched,
                dt_ignore,
                dt_gt,
                num_gt: gt_ig.iter().filter(|&&ig| !ig).count(),
            }
        })
        .collect();
    Some(out)
}

/// A detection's outcome at IoU 0.50 (area "all", up to `max(max_dets)` per
/// image and category), for the confidence curves. Detections matched to crowd
/// gt are left out, as COCO ignores them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetOutcome {
    /// Index of the image in the evaluated slice.
    pub image: usize,
    /// Index of the detection in that image's `dts`.
    pub det: usize,
    /// Category index.
    pub category: usize,
    /// The detection's score.
    pub score: f64,
    /// Matched a (non-crowd) gt at IoU >= 0.5.
    pub tp: bool,
}

/// A detection and the gt it matched at one IoU threshold: area "all", up to
/// `max(max_dets)` detections per image and category, greedy by score (each detection,
/// highest score first, takes the unmatched gt of its category with the highest IoU at
/// or above the threshold), as `evaluateImg` matches. Matches to crowd gt are left out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtMatch {
    /// Index of the image in the evaluated slice.
    pub image: usize,
    /// Index of the detection in that image's `dts`.
    pub det: usize,
    /// Index of the gt in that image's `gts`.
    pub gt: usize,
    /// Category index (of both).
    pub category: usize,
}

/// Accumulated COCO evaluation: pycocotools' `eval['precision']` / `eval['recall']`
/// plus the summary and per-detection outcomes at IoU 0.5.
#[derive(Clone, Debug)]
pub struct CocoEval {
    /// The parameters it was evaluated with.
    pub params: CocoParams,
    /// Categories `0..num_categories` were evaluated.
    pub num_categories: usize,
    /// `[T][R][K][A][M]`, -1 where undefined.
    precision: Vec<f64>,
    /// `[T][K][A][M]`, -1 where undefined.
    recall: Vec<f64>,
    /// `summarize()`'s 12 numbers.
    pub stats: CocoStats,
    /// Non-ignored gt per category at area "all" (crowd excluded).
    pub num_gt: Vec<usize>,
    /// Non-ignored detections at IoU 0.5, area "all", in image order.
    pub outcomes50: Vec<DetOutcome>,
    /// `[t]`: the matches at `params.iou_thrs[t]`, in image, then category, then
    /// descending score order.
    pub matches: Vec<Vec<GtMatch>>,
}

impl CocoEval {
    pub(super) fn dims(&self) -> (usize, usize, usize, usize, usize) {
        (
            self.params.iou_thrs.len(),
            self.params.rec_thrs.len(),
            self.num_categories,
            4,
            3,
        )
    }

    /// Interpolated precision at IoU index `t`, recall index `r`, category `k`,
    /// area index `a` (see [`super::AREA_LABELS`]) and max-dets index `m`.
    pub fn precision(&self, t: usize, r: usize, k: usize, a: usize, m: usize) -> f64 {
        let (_, nr, nk, na, nm) = self.dims();
        self.precision[(((t * nr + r) * nk + k) * na + a) * nm + m]
    }

    /// Recall at IoU index `t`, category `k`, area index `a`, max-dets index `m`.
    pub fn recall(&self, t: usize, k: usize, a: usize, m: usize) -> f64 {
        let (_, _, nk, na, nm) = self.dims();
        self.recall[((t * nk + k) * na + a) * nm + m]
    }

    /// Index of an IoU threshold compared exactly, as `np.where(iouThr == p.iouThrs)`.
    pub fn iou_index(&self, thr: f64) -> Option<usize> {
        self.params.iou_thrs.iter().position(|&t| t == thr)
    }

    /// AP of one category at area "all" and the largest max-dets: mean over all
    /// IoU thresholds, or only `iou` if given; -1 if the category has no gt.
    pub fn category_ap(&self, k: usize, iou: Option<f64>) -> f64 {
        let (nt, nr, _, _, _) = self.dims();
        let ts: Vec<usize> = match iou {
            Some(thr) => self.iou_index(thr).into_iter().collect(),
            None => (0..nt).collect(),
        };
        mean_defined(
            ts.iter()
                .flat_map(|&t| (0..nr).map(move |r| (t, r)))
                .map(|(t, r)| self.precision(t, r, k, 0, 2)),
        )
    }

    /// The matches at IoU threshold `iou` (compared exactly, as [`Self::iou_index`]);
    /// `None` when it is not one of `params.iou_thrs`.
    pub fn matches_at(&self, iou: f64) -> Option<&[GtMatch]> {
        Some(self.matches[self.iou_index(iou)?].as_slice())
    }

    /// Interpolated precision at each recall threshold for category `k` at IoU
    /// `iou` (area "all", largest max-dets); `None` if undefined.
    pub fn pr_curve(&self, k: usize, iou: f64) -> Option<Vec<f64>> {
        let t = self.iou_index(iou)?;
        let v: Vec<f64> = (0..self.params.rec_thrs.len())
            .map(|r| self.precision(t, r, k, 0, 2))
            .collect();
        if v.iter().any(|&p| p > -1.0) {
            Some(v)
        } else {
            None
        }
    }
}

/// `evaluateImg` results of one image: `[k]` is category k's result for every area
/// range (`None` when the image has neither gt nor detections of that category).
type ImageEvals = Vec<Option<Vec<ImgEval>>>;

/// Run COCO evaluation over `images` (in evaluation order: pycocotools sorts
/// image ids) with categories `0..num_categories`.
///
/// # Panics
/// If a box refers to a category `>= num_categories` or `params.max_dets` is not ascending.
pub fn evaluate(images: &[CocoImage], num_categories: usize, params: &CocoParams) -> CocoEval {
    assert!(
        params.max_dets.windows(2).all(|w| w[0] <= w[1]),
        "max_dets must be ascending"
    );
    let nk = num_categories;
    // per_image[i][k] = evaluateImg results for every area range.
    let per_image: Vec<ImageEvals> = images
        .par_iter()
        .map(|img| evaluate_image(img, nk, params))
        .collect();
    let (precision, recall) = accumulate(&per_image, nk, params);
    let (num_gt, outcomes50) = outcomes_at_50(&per_image, nk, params);
    let matches = matches_area_all(&per_image, params.iou_thrs.len());
    let mut ev = CocoEval {
        params: params.clone(),
        num_categories: nk,
        precision,
        recall,
        stats: CocoStats::from_array([-1.0; 12]),
        num_gt,
        outcomes50,
        matches,
    };
    ev.stats = ev.summarize();
    ev
}

/// `evaluateImg` for every category of one image: its gt and detections split by
/// category (keeping their order), each category evaluated on its own.
fn evaluate_image(img: &CocoImage, nk: usize, params: &CocoParams) -> ImageEvals {
    let mut gts: Vec<Vec<(usize, &CocoGt)>> = vec![Vec::new(); nk];
    let mut dts: Vec<Vec<(usize, &CocoDt)>> = vec![Vec::new(); nk];
    for (i, g) in img.gts.iter().enumerate() {
        assert!(g.category < nk, "gt category {} >= {nk}", g.category);
        gts[g.category].push((i, g));
    }
    for (i, d) in img.dts.iter().enumerate() {
        assert!(d.category < nk, "detection category {} >= {nk}", d.category);
        dts[d.category].push((i, d));
    }
    (0..nk)
        .map(|k| evaluate_img_cat(&gts[k], &dts[k], params))
        .collect()
}

/// pycocotools' `accumulate`: `(precision [T][R][K][A][M], recall [T][K][A][M])`,
/// -1 where a category and area range have no evaluated image or no gt.
fn accumulate(per_image: &[ImageEvals], nk: usize, params: &CocoParams) -> (Vec<f64>, Vec<f64>) {
    let nt = params.iou_thrs.len();
    let nr = params.rec_thrs.len();
    let (na, nm) = (4usize, 3usize);
    let mut precision = vec![-1.0; nt * nr * nk * na * nm];
    let mut recall = vec![-1.0; nt * nk * na * nm];
    for k in 0..nk {
        for a in 0..na {
            let evals: Vec<&ImgEval> = per_image
                .iter()
                .filter_map(|cats| cats[k].as_ref().map(|areas| &areas[a]))
                .collect();
            if evals.is_empty() {
                continue;
            }
            let npig: usize = evals.iter().map(|e| e.num_gt).sum();
            if npig == 0 {
                continue;
            }
            for (m, &max_det) in params.max_dets.iter().enumerate() {
                let cols = sorted_detections(&evals, max_det);
                for t in 0..nt {
                    let (rc, pr) = cumulative_pr(&evals, &cols, t, npig);
                    let nd = cols.len();
                    recall[((t * nk + k) * na + a) * nm + m] =
                        if nd > 0 { rc[nd - 1] } else { 0.0 };
                    let q = interpolated_precision(&rc, pr, &params.rec_thrs);
                    for (r, q) in q.into_iter().enumerate() {
                        precision[(((t * nr + r) * nk + k) * na + a) * nm + m] = q;
                    }
                }
            }
        }
    }
    (precision, recall)
}

/// The first `max_det` detections of each of `evals` as `(score, eval index,
/// det index)`, concatenated in image order, then stable-sorted by descending
/// score so cross-image ties keep image order.
fn sorted_detections(evals: &[&ImgEval], max_det: usize) -> Vec<(f64, usize, usize)> {
    let mut cols: Vec<(f64, usize, usize)> = Vec::new();
    for (ei, e) in evals.iter().enumerate() {
        let n = e.dt_scores.len().min(max_det);
        cols.extend((0..n).map(|d| (e.dt_scores[d], ei, d)));
    }
    cols.sort_by(|x, y| desc_score(x.0, y.0));
    cols
}

/// Cumulative recall and precision after each detection of `cols` at IoU index
/// `t` (`npig` non-ignored gt); ignored detections add a point without counting.
fn cumulative_pr(
    evals: &[&ImgEval],
    cols: &[(f64, usize, usize)],
    t: usize,
    npig: usize,
) -> (Vec<f64>, Vec<f64>) {
    let nd = cols.len();
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut rc = Vec::with_capacity(nd);
    let mut pr = Vec::with_capacity(nd);
    for &(_, ei, d) in cols {
        let e = evals[ei];
        let n = e.dt_scores.len();
        if !e.dt_ignore[t * n + d] {
            if e.dt_matched[t * n + d] {
                tp += 1;
            } else {
                fp += 1;
            }
        }
        let (tpf, fpf) = (tp as f64, fp as f64);
        rc.push(tpf / npig as f64);
        pr.push(tpf / (fpf + tpf + f64::EPSILON));
    }
    (rc, pr)
}

/// Interpolated precision at each of `rec_thrs`: the monotone envelope of `pr`,
/// read at `searchsorted(rc, thr, side='left')`.
fn interpolated_precision(rc: &[f64], mut pr: Vec<f64>, rec_thrs: &[f64]) -> Vec<f64> {
    let nd = pr.len();
    for i in (1..nd).rev() {
        if pr[i] > pr[i - 1] {
            pr[i - 1] = pr[i];
        }
    }
    rec_thrs
        .iter()
        .map(|&thr| {
            // Past the end the remaining thresholds stay 0, as pycocotools' try/except.
            let pi = rc.partition_point(|&x| x < thr);
            if pi < nd { pr[pi] } else { 0.0 }
        })
        .collect()
}

/// Non-ignored gt per category at area "all", and the outcome at IoU 0.5 of
/// every non-ignored detection at area "all" in image then category order
/// (none when 0.5 is not an IoU threshold).
fn outcomes_at_50(
    per_image: &[ImageEvals],
    nk: usize,
    params: &CocoParams,
) -> (Vec<usize>, Vec<DetOutcome>) {
    let mut num_gt = vec![0usize; nk];
    let mut outcomes50 = Vec::new();
    let t50 = params.iou_thrs.iter().position(|&t| t == 0.5);
    for (i, cats) in per_image.iter().enumerate() {
        for (k, areas) in cats.iter().enumerate() {
            let Some(areas) = areas else { continue };
            let e = &areas[0];
            num_gt[k] += e.num_gt;
            let Some(t) = t50 else { continue };
            let n = e.dt_scores.len();
            for d in 0..n {
                if e.dt_ignore[t * n + d] {
                    continue;
                }
                outcomes50.push(DetOutcome {
                    image: i,
                    det: e.dt_src[d],
                    category: k,
                    score: e.dt_scores[d],
                    tp: e.dt_matched[t * n + d],
                });
            }
        }
    }
    (num_gt, outcomes50)
}

/// The non-ignored matches at area "all" at each of the `nt` IoU thresholds (see
/// [`CocoEval::matches`]).
fn matches_area_all(per_image: &[ImageEvals], nt: usize) -> Vec<Vec<GtMatch>> {
    let mut matches = vec![Vec::new(); nt];
    for (i, cats) in per_image.iter().enumerate() {
        for (k, areas) in cats.iter().enumerate() {
            let Some(areas) = areas else { continue };
            let e = &areas[0];
            let n = e.dt_scores.len();
            for (t, at) in matches.iter_mut().enumerate() {
                for d in 0..n {
                    if e.dt_ignore[t * n + d] {
                        continue;
                    }
                    if let Some(gt) = e.dt_gt[t * n + d] {
                        at.push(GtMatch {
                            image: i,
                            det: e.dt_src[d],
                            gt,
                            category: k,
                        });
                    }
                }
            }
        }
    }
    matches
}
