//! pycocotools' `summarize()`: the 12 headline numbers and their printed table.

use serde::{Deserialize, Serialize};

use super::{AREA_LABELS, CocoEval, CocoParams};

/// Keys of the 12 `summarize()` numbers, in pycocotools' order.
pub const STAT_KEYS: [&str; 12] = [
    "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl",
];

/// Statistics of `COCOeval.summarize()`, in its order. -1 means undefined (no gt in
/// that slice). Thresholds, areas and max-dets below are [`CocoParams`]' defaults.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoStats {
    /// AP @[.50:.95], area all, 100 dets: the headline COCO mAP.
    #[serde(rename = "AP")]
    pub ap: f64,
    /// AP @ IoU .50 (area all, 100 dets).
    #[serde(rename = "AP50")]
    pub ap50: f64,
    /// AP @ IoU .75 (area all, 100 dets).
    #[serde(rename = "AP75")]
    pub ap75: f64,
    /// AP for areas below 32^2 px.
    #[serde(rename = "APs")]
    pub ap_small: f64,
    /// AP for areas 32^2 to 96^2 px.
    #[serde(rename = "APm")]
    pub ap_medium: f64,
    /// AP for areas above 96^2 px.
    #[serde(rename = "APl")]
    pub ap_large: f64,
    /// AR @[.50:.95] with 1 detection per image and category.
    #[serde(rename = "AR1")]
    pub ar1: f64,
    /// AR @[.50:.95] with 10 detections per image and category.
    #[serde(rename = "AR10")]
    pub ar10: f64,
    /// AR @[.50:.95] with 100 detections per image and category.
    #[serde(rename = "AR100")]
    pub ar100: f64,
    /// AR for areas below 32^2 px (100 dets).
    #[serde(rename = "ARs")]
    pub ar_small: f64,
    /// AR for areas 32^2 to 96^2 px (100 dets).
    #[serde(rename = "ARm")]
    pub ar_medium: f64,
    /// AR for areas above 96^2 px (100 dets).
    #[serde(rename = "ARl")]
    pub ar_large: f64,
}

impl CocoStats {
    /// From the 12 numbers in [`STAT_KEYS`] order.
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

    /// The 12 numbers in [`STAT_KEYS`] order.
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

impl CocoEval {
    /// The IoU threshold indices `summarize()` averages over: `iou`'s (none if it is
    /// not one of `params.iou_thrs`), or all of them.
    fn thr_indices(&self, iou: Option<f64>) -> Vec<usize> {
        match iou {
            Some(thr) => self.iou_index(thr).into_iter().collect(),
            None => (0..self.params.iou_thrs.len()).collect(),
        }
    }

    /// `summarize()`'s `_summarize(ap=1, ...)`: the mean of the defined interpolated
    /// precisions over the thresholds of `iou` (see [`Self::thr_indices`]), the recall
    /// thresholds and the categories, at area index `a` and max-dets index `m`; -1 if none.
    fn mean_ap(&self, iou: Option<f64>, a: usize, m: usize) -> f64 {
        let (_, nr, nk, _, _) = self.dims();
        let mut vals = Vec::new();
        for t in self.thr_indices(iou) {
            for r in 0..nr {
                for k in 0..nk {
                    vals.push(self.precision(t, r, k, a, m));
                }
            }
        }
        mean_defined(vals.into_iter())
    }

    /// Mean AP at IoU `iou` (area "all", the largest max-dets), computed as
    /// `summarize()` computes AP50 (`stats.ap50` is `ap_at(0.5)`), so other thresholds
    /// of `params.iou_thrs` (0.3, 0.4) get the same matching and interpolation. -1 when no
    /// category has gt, or when `iou` is not one of `params.iou_thrs` (compared exactly).
    pub fn ap_at(&self, iou: f64) -> f64 {
        self.mean_ap(Some(iou), 0, 2)
    }

    pub(super) fn summarize(&self) -> CocoStats {
        let (_, _, nk, _, _) = self.dims();
        let area = |label: &str| AREA_LABELS.iter().position(|&l| l == label).unwrap();
        let ap = |iou: Option<f64>, a: usize, m: usize| self.mean_ap(iou, a, m);
        let ar = |a: usize, m: usize| {
            let mut vals = Vec::new();
            for t in self.thr_indices(None) {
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
pub(super) fn mean_defined(vals: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in vals {
        if v > -1.0 {
            sum += v;
            n += 1;
        }
    }
    if n == 0 { -1.0 } else { sum / n as f64 }
}
