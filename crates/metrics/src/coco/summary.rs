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
    pub(super) fn summarize(&self) -> CocoStats {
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
