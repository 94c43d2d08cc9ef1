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

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Area-range labels in pycocotools' order.
pub const AREA_LABELS: [&str; 4] = ["all", "small", "medium", "large"];

/// Keys of the 12 `summarize()` numbers, in pycocotools' order.
pub const STAT_KEYS: [&str; 12] = [
    "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl",
];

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
    pub gts: Vec<CocoGt>,
    pub dts: Vec<CocoDt>,
}

/// IoU of an `[x,y,w,h]` detection and gt as pycocotools' `bbIou` (C, doubles):
/// for a crowd gt the union is the detection's area.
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
    /// Number of gt that are not ignored (crowd or outside the area range).
    num_gt: usize,
}

/// Evaluate one (image, category) for every area range; `None` when it has
/// neither gt nor detections (pycocotools stores `None` and skips it).
fn evaluate_img_cat(
    gts: &[&CocoGt],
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
        for (g, gt) in gts.iter().enumerate() {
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
                .map(|g| g.iscrowd || out_of_range(g.area))
                .collect();
            // Stable "not ignored first" order, as np.argsort(kind='mergesort').
            let mut order: Vec<usize> = (0..ng).collect();
            order.sort_by_key(|&g| ignore_orig[g]);
            let gt_ig: Vec<bool> = order.iter().map(|&g| ignore_orig[g]).collect();
            let crowd: Vec<bool> = order.iter().map(|&g| gts[g].iscrowd).collect();
            let mut dt_matched = vec![false; nt * nd];
            let mut dt_ignore = vec![false; nt * nd];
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
    pub category: usize,
    pub score: f64,
    /// Matched a (non-crowd) gt at IoU >= 0.5.
    pub tp: bool,
}

/// Statistics of `COCOeval.summarize()`, in its order. -1 means undefined.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoStats {
    #[serde(rename = "AP")]
    pub ap: f64,
    #[serde(rename = "AP50")]
    pub ap50: f64,
    #[serde(rename = "AP75")]
    pub ap75: f64,
    #[serde(rename = "APs")]
    pub ap_small: f64,
    #[serde(rename = "APm")]
    pub ap_medium: f64,
    #[serde(rename = "APl")]
    pub ap_large: f64,
    #[serde(rename = "AR1")]
    pub ar1: f64,
    #[serde(rename = "AR10")]
    pub ar10: f64,
    #[serde(rename = "AR100")]
    pub ar100: f64,
    #[serde(rename = "ARs")]
    pub ar_small: f64,
    #[serde(rename = "ARm")]
    pub ar_medium: f64,
    #[serde(rename = "ARl")]
    pub ar_large: f64,
}

impl CocoStats {
    pub fn from_array(s: [f64; 12]) -> Self {
        Self {
            ap: s[0],
            ap50: s[1],
            ap75: s[2],
            ap_small: s[3],
            ap_medium: s[4],
            ap_large: s[5],
            ar1: s[6],
            ar10: s[7],
            ar100: s[8],
            ar_small: s[9],
            ar_medium: s[10],
            ar_large: s[11],
        }
    }

    pub fn to_array(&self) -> [f64; 12] {
        [
            self.ap,
            self.ap50,
            self.ap75,
            self.ap_small,
            self.ap_medium,
            self.ap_large,
            self.ar1,
            self.ar10,
            self.ar100,
            self.ar_small,
            self.ar_medium,
            self.ar_large,
        ]
    }

    /// pycocotools' 12-line table, e.g.
    /// ` Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = 0.361`.
    pub fn table(&self, params: &CocoParams) -> String {
        let iou_all = format!(
            "{:.2}:{:.2}",
            params.iou_thrs.first().copied().unwrap_or(0.5),
            params.iou_thrs.last().copied().unwrap_or(0.95)
        );
        let md = params.max_dets;
        let rows: [(bool, String, &str, usize); 12] = [
            (true, iou_all.clone(), "all", md[2]),
            (true, "0.50".into(), "all", md[2]),
            (true, "0.75".into(), "all", md[2]),
            (true, iou_all.clone(), "small", md[2]),
            (true, iou_all.clone(), "medium", md[2]),
            (true, iou_all.clone(), "large", md[2]),
            (false, iou_all.clone(), "all", md[0]),
            (false, iou_all.clone(), "all", md[1]),
            (false, iou_all.clone(), "all", md[2]),
            (false, iou_all.clone(), "small", md[2]),
            (false, iou_all.clone(), "medium", md[2]),
            (false, iou_all, "large", md[2]),
        ];
        let vals = self.to_array();
        let mut s = String::new();
        for ((ap, iou, area, maxd), v) in rows.iter().zip(vals) {
            let (title, ty) = if *ap {
                ("Average Precision", "(AP)")
            } else {
                ("Average Recall", "(AR)")
            };
            s.push_str(&format!(
                " {title:<18} {ty} @[ IoU={iou:<9} | area={area:>6} | maxDets={maxd:>3} ] = {v:0.3}\n"
            ));
        }
        s
    }
}

/// Accumulated COCO evaluation: pycocotools' `eval['precision']` / `eval['recall']`
/// plus the summary and per-detection outcomes at IoU 0.5.
#[derive(Clone, Debug)]
pub struct CocoEval {
    pub params: CocoParams,
    pub num_categories: usize,
    /// `[T][R][K][A][M]`, -1 where undefined.
    precision: Vec<f64>,
    /// `[T][K][A][M]`, -1 where undefined.
    recall: Vec<f64>,
    pub stats: CocoStats,
    /// Non-ignored gt per category at area "all" (crowd excluded).
    pub num_gt: Vec<usize>,
    /// Non-ignored detections at IoU 0.5, area "all", in image order.
    pub outcomes50: Vec<DetOutcome>,
}

impl CocoEval {
    fn dims(&self) -> (usize, usize, usize, usize, usize) {
        (
            self.params.iou_thrs.len(),
            self.params.rec_thrs.len(),
            self.num_categories,
            4,
            3,
        )
    }

    /// Interpolated precision at IoU index `t`, recall index `r`, category `k`,
    /// area index `a` (see [`AREA_LABELS`]) and max-dets index `m`.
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

    fn summarize(&self) -> CocoStats {
        let (nt, nr, nk, _, _) = self.dims();
        let area = |label: &str| AREA_LABELS.iter().position(|&l| l == label).unwrap();
        let ts = |iou: Option<f64>| -> Vec<usize> {
            match iou {
                Some(thr) => self.iou_index(thr).into_iter().collect(),
                None => (0..nt).collect(),
            }
        };
        let ap = |iou: Option<f64>, a: usize, m: usize| {
            let mut vals = Vec::new();
            for t in ts(iou) {
                for r in 0..nr {
                    for k in 0..nk {
                        vals.push(self.precision(t, r, k, a, m));
                    }
                }
            }
            mean_defined(vals.into_iter())
        };
        let ar = |a: usize, m: usize| {
            let mut vals = Vec::new();
            for t in ts(None) {
                for k in 0..nk {
                    vals.push(self.recall(t, k, a, m));
                }
            }
            mean_defined(vals.into_iter())
        };
        CocoStats::from_array([
            ap(None, 0, 2),
            ap(Some(0.5), 0, 2),
            ap(Some(0.75), 0, 2),
            ap(None, area("small"), 2),
            ap(None, area("medium"), 2),
            ap(None, area("large"), 2),
            ar(0, 0),
            ar(0, 1),
            ar(0, 2),
            ar(area("small"), 2),
            ar(area("medium"), 2),
            ar(area("large"), 2),
        ])
    }
}

/// Mean of the values > -1, or -1 if there are none (`np.mean(s[s>-1])`).
fn mean_defined(vals: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in vals {
        if v > -1.0 {
            sum += v;
            n += 1;
        }
    }
    if n == 0 { -1.0 } else { sum / n as f64 }
}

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
    let nt = params.iou_thrs.len();
    let nr = params.rec_thrs.len();
    let (na, nm) = (4usize, 3usize);

    // per_image[i][k] = evaluateImg results for every area range.
    let per_image: Vec<Vec<Option<Vec<ImgEval>>>> = images
        .par_iter()
        .map(|img| {
            let mut gts: Vec<Vec<&CocoGt>> = vec![Vec::new(); nk];
            let mut dts: Vec<Vec<(usize, &CocoDt)>> = vec![Vec::new(); nk];
            for g in &img.gts {
                assert!(g.category < nk, "gt category {} >= {nk}", g.category);
                gts[g.category].push(g);
            }
            for (i, d) in img.dts.iter().enumerate() {
                assert!(d.category < nk, "detection category {} >= {nk}", d.category);
                dts[d.category].push((i, d));
            }
            (0..nk)
                .map(|k| evaluate_img_cat(&gts[k], &dts[k], params))
                .collect()
        })
        .collect();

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
                // (score, eval index, det index) concatenated in image order, then
                // stable-sorted so cross-image ties keep image order.
                let mut cols: Vec<(f64, usize, usize)> = Vec::new();
                for (ei, e) in evals.iter().enumerate() {
                    let n = e.dt_scores.len().min(max_det);
                    cols.extend((0..n).map(|d| (e.dt_scores[d], ei, d)));
                }
                cols.sort_by(|x, y| desc_score(x.0, y.0));
                let nd = cols.len();
                for t in 0..nt {
                    let (mut tp, mut fp) = (0usize, 0usize);
                    let mut rc = Vec::with_capacity(nd);
                    let mut pr = Vec::with_capacity(nd);
                    for &(_, ei, d) in &cols {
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
                    recall[((t * nk + k) * na + a) * nm + m] =
                        if nd > 0 { rc[nd - 1] } else { 0.0 };
                    for i in (1..nd).rev() {
                        if pr[i] > pr[i - 1] {
                            pr[i - 1] = pr[i];
                        }
                    }
                    for (r, &thr) in params.rec_thrs.iter().enumerate() {
                        // searchsorted(rc, thr, side='left'); past the end the
                        // remaining thresholds stay 0, as pycocotools' try/except.
                        let pi = rc.partition_point(|&x| x < thr);
                        let q = if pi < nd { pr[pi] } else { 0.0 };
                        precision[(((t * nr + r) * nk + k) * na + a) * nm + m] = q;
                    }
                }
            }
        }
    }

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

    let mut ev = CocoEval {
        params: params.clone(),
        num_categories: nk,
        precision,
        recall,
        stats: CocoStats::from_array([-1.0; 12]),
        num_gt,
        outcomes50,
    };
    ev.stats = ev.summarize();
    ev
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(x: f64, y: f64, w: f64, h: f64) -> CocoGt {
        CocoGt {
            category: 0,
            bbox: [x, y, w, h],
            area: w * h,
            iscrowd: false,
        }
    }
    fn dt(x: f64, y: f64, w: f64, h: f64, score: f64) -> CocoDt {
        CocoDt {
            category: 0,
            bbox: [x, y, w, h],
            area: w * h,
            score,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn linspace_matches_numpy_values() {
        let p = CocoParams::default();
        assert_eq!(p.iou_thrs.len(), 10);
        assert_eq!(p.iou_thrs[5], 0.75);
        // numpy gives 0.8999999999999999 here, not 0.9.
        assert_eq!(p.iou_thrs[8], 0.8999999999999999);
        assert_eq!(p.rec_thrs.len(), 101);
        assert_eq!(p.rec_thrs[57], 0.5700000000000001);
        assert_eq!(p.rec_thrs[100], 1.0);
    }

    #[test]
    fn iou_regular_and_crowd() {
        let a = [0.0, 0.0, 10.0, 10.0];
        let b = [5.0, 0.0, 10.0, 10.0];
        assert!((bbox_iou(&a, &b, false) - 50.0 / 150.0).abs() < 1e-12);
        // Crowd: intersection over the detection's area.
        assert!((bbox_iou(&a, &b, true) - 0.5).abs() < 1e-12);
        assert_eq!(bbox_iou(&a, &[10.0, 0.0, 5.0, 5.0], false), 0.0);
    }

    /// One class, 3 gt, 4 detections ranked TP, FP, TP, TP (IoU 1 for the TPs,
    /// 0 for the FP). rc = 1/3, 1/3, 2/3, 1; pr = 1, 1/2, 2/3, 3/4; envelope
    /// 1, 3/4, 3/4, 3/4. Recall thresholds 0..=0.33 (34 of them) take 1, the
    /// other 67 take 3/4, so AP = (34 + 67 * 0.75) / 101 at every IoU threshold.
    #[test]
    fn hand_computed_101_point_ap() {
        let img = CocoImage {
            gts: vec![
                gt(0.0, 0.0, 50.0, 50.0),
                gt(100.0, 0.0, 50.0, 50.0),
                gt(200.0, 0.0, 50.0, 50.0),
            ],
            dts: vec![
                dt(0.0, 0.0, 50.0, 50.0, 0.9),
                dt(400.0, 400.0, 50.0, 50.0, 0.8),
                dt(100.0, 0.0, 50.0, 50.0, 0.7),
                dt(200.0, 0.0, 50.0, 50.0, 0.6),
            ],
        };
        let ev = evaluate(&[img], 1, &CocoParams::default());
        let expect = (34.0 + 67.0 * 0.75) / 101.0;
        assert!((ev.stats.ap - expect).abs() < 1e-12, "{}", ev.stats.ap);
        assert!((ev.stats.ap50 - expect).abs() < 1e-12);
        assert!((ev.stats.ap75 - expect).abs() < 1e-12);
        // All boxes are 2500 px^2: medium. Small/large have no gt -> -1.
        assert!((ev.stats.ap_medium - expect).abs() < 1e-12);
        assert_eq!(ev.stats.ap_small, -1.0);
        assert_eq!(ev.stats.ap_large, -1.0);
        // AR@1: only the top detection (a TP) counts -> 1/3.
        assert!((ev.stats.ar1 - 1.0 / 3.0).abs() < 1e-12);
        assert!((ev.stats.ar10 - 1.0).abs() < 1e-12);
        assert_eq!(ev.num_gt, vec![3]);
        let tps: Vec<bool> = ev.outcomes50.iter().map(|o| o.tp).collect();
        assert_eq!(tps, vec![true, false, true, true]);
    }

    /// Partial overlaps make AP depend on the IoU threshold: a detection with
    /// IoU 0.6 is a TP at 0.50/0.55/0.60 only.
    #[test]
    fn iou_threshold_dependence() {
        // gt [0,0,100,100]; det shifted to IoU = 0.6: overlap w*100 / (2e4 - w*100) = 0.6 -> w = 75.
        let img = CocoImage {
            gts: vec![gt(0.0, 0.0, 100.0, 100.0)],
            dts: vec![dt(25.0, 0.0, 100.0, 100.0, 0.5)],
        };
        let ev = evaluate(&[img], 1, &CocoParams::default());
        assert!(
            (bbox_iou(&[25.0, 0.0, 100.0, 100.0], &[0.0, 0.0, 100.0, 100.0], false) - 0.6).abs()
                < 1e-12
        );
        assert!(close(ev.stats.ap50, 1.0));
        assert_eq!(ev.stats.ap75, 0.0);
        // TP at thresholds 0.50, 0.55, 0.60 (0.6 >= 0.6): 3 of 10.
        assert!((ev.stats.ap - 0.3).abs() < 1e-12);
        assert!((ev.stats.ar100 - 0.3).abs() < 1e-12);
    }

    /// Area ranges: a small gt matched by a small detection, a large gt missed,
    /// a large false positive. Small AP = 1, large AP = 0, the FP is not counted
    /// in the small range (unmatched and outside it).
    #[test]
    fn area_range_filtering() {
        let img = CocoImage {
            gts: vec![gt(0.0, 0.0, 20.0, 20.0), gt(500.0, 500.0, 200.0, 200.0)],
            dts: vec![
                dt(0.0, 0.0, 20.0, 20.0, 0.5),
                dt(100.0, 100.0, 150.0, 150.0, 0.9),
            ],
        };
        let ev = evaluate(&[img], 1, &CocoParams::default());
        assert!(close(ev.stats.ap_small, 1.0));
        assert!(close(ev.stats.ar_small, 1.0));
        assert_eq!(ev.stats.ap_large, 0.0);
        assert_eq!(ev.stats.ar_large, 0.0);
        assert_eq!(ev.stats.ap_medium, -1.0);
        // "all": ranks FP(0.9), TP(0.5): rc 0, 1/2; pr 0, 1/2 -> envelope 1/2 for r <= 0.5.
        assert!((ev.stats.ap - 51.0 * 0.5 / 101.0).abs() < 1e-12);
    }

    /// A crowd gt absorbs any number of detections (ignored), never counts as gt,
    /// and uses intersection over detection area.
    #[test]
    fn crowd_is_ignored() {
        let mut crowd = gt(0.0, 0.0, 300.0, 300.0);
        crowd.iscrowd = true;
        let img = CocoImage {
            gts: vec![crowd, gt(400.0, 0.0, 50.0, 50.0)],
            dts: vec![
                dt(10.0, 10.0, 40.0, 40.0, 0.95),
                dt(60.0, 60.0, 40.0, 40.0, 0.9),
                dt(400.0, 0.0, 50.0, 50.0, 0.8),
            ],
        };
        let ev = evaluate(&[img], 1, &CocoParams::default());
        assert!(close(ev.stats.ap, 1.0));
        assert_eq!(ev.num_gt, vec![1]);
        assert_eq!(ev.outcomes50.len(), 1);
    }

    /// No gt anywhere: every number is -1; categories without gt are skipped.
    #[test]
    fn undefined_is_minus_one() {
        let img = CocoImage {
            gts: vec![],
            dts: vec![dt(0.0, 0.0, 10.0, 10.0, 0.5)],
        };
        let ev = evaluate(&[img], 2, &CocoParams::default());
        assert_eq!(ev.stats.to_array(), [-1.0; 12]);
        assert_eq!(ev.category_ap(0, None), -1.0);
        assert!(ev.pr_curve(0, 0.5).is_none());
    }

    #[test]
    fn max_dets_truncates_per_image() {
        // 3 gt; detections in score order FP, TP, TP, TP. With maxDets=1 only the FP counts.
        let img = CocoImage {
            gts: vec![
                gt(0.0, 0.0, 10.0, 10.0),
                gt(20.0, 0.0, 10.0, 10.0),
                gt(40.0, 0.0, 10.0, 10.0),
            ],
            dts: vec![
                dt(0.0, 0.0, 10.0, 10.0, 0.5),
                dt(20.0, 0.0, 10.0, 10.0, 0.4),
                dt(40.0, 0.0, 10.0, 10.0, 0.3),
                dt(90.0, 90.0, 10.0, 10.0, 0.9),
            ],
        };
        let ev = evaluate(&[img], 1, &CocoParams::default());
        assert_eq!(ev.stats.ar1, 0.0);
        assert!(close(ev.stats.ar10, 1.0));
    }

    #[test]
    fn table_format_matches_pycocotools() {
        let s = CocoStats::from_array([0.361; 12]).table(&CocoParams::default());
        let first = s.lines().next().unwrap();
        assert_eq!(
            first,
            " Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = 0.361"
        );
        let seventh = s.lines().nth(6).unwrap();
        assert_eq!(
            seventh,
            " Average Recall     (AR) @[ IoU=0.50:0.95 | area=   all | maxDets=  1 ] = 0.361"
        );
        assert_eq!(
            s.lines().nth(1).unwrap(),
            " Average Precision  (AP) @[ IoU=0.50      | area=   all | maxDets=100 ] = 0.361"
        );
    }
}
