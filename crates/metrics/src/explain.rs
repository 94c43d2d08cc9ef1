//! Why the figure is what it is: the numbers beside mAP50 that explain a low one.
//!
//! On a grove whose labels are drawn looser (or tighter) than the fruit, mAP50 is low
//! while AP at IoU 0.3 is high: the detector finds the fruit, but its boxes disagree with
//! the labels on size. [`Explain`] makes that visible in every report: mAP at IoU 0.3 and
//! 0.4 (the same COCO code path as mAP50, see [`crate::coco::CocoEval::ap_at`]), the
//! label-to-prediction size ratio over the matches at IoU 0.3, and the confident
//! predictions that match no label (fruit the labels miss, or false positives).

use serde::Serialize;

use crate::coco::{self, CocoImage, CocoParams};

/// IoU of the loose matches: `map30`, and the matches [`Explain`]'s ratios and unmatched
/// count are computed on.
pub const MATCH_IOU: f64 = 0.3;

/// IoU of `map40`.
pub const MAP40_IOU: f64 = 0.4;

/// Score from which a prediction is confident: `predict`'s default confidence
/// (`citrus_infer`'s `PredictConfig::conf`).
pub const CONFIDENT_SCORE: f64 = 0.25;

/// The explaining numbers of an evaluation, flattened into the top level of
/// `metrics.json` (JSON names as the fields; `null` for a ratio without matches).
///
/// Matches are COCO's at IoU >= [`MATCH_IOU`]: area "all", the top `max_dets[2]`
/// detections per image and class, greedy by score (each prediction, highest score first,
/// takes the unmatched label of its own class with the highest IoU), one prediction per
/// label; the rule [`crate::coco::evaluate`] uses for AP.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Explain {
    /// COCO mean AP at IoU 0.3 (area all, 100 dets), computed as mAP50 is; 0 when there
    /// is no gt.
    pub map30: f64,
    /// COCO mean AP at IoU 0.4, as `map30`.
    pub map40: f64,
    /// Median over the matches of label side / prediction side, side = `sqrt(w * h)`;
    /// above 1 the labels are drawn larger than the predictions. `None` without matches.
    /// Quantiles interpolate linearly between order statistics (numpy's default, see
    /// [`quantile`]).
    pub box_ratio_median: Option<f64>,
    /// First quartile of the same ratios.
    pub box_ratio_q1: Option<f64>,
    /// Third quartile of the same ratios.
    pub box_ratio_q3: Option<f64>,
    /// Predictions with score >= [`CONFIDENT_SCORE`] that match no label: no label of
    /// their class at IoU >= [`MATCH_IOU`], or only labels a higher-scored prediction
    /// took (duplicates), or beyond the top `max_dets[2]` of their image and class.
    pub unmatched_confident: usize,
    /// Matches at IoU >= [`MATCH_IOU`]: the ratios' sample.
    pub matched30: usize,
}

impl Explain {
    /// The explaining numbers of `images` (categories `0..num_categories`), with `params`
    /// but for the IoU thresholds, which are [`MATCH_IOU`] and [`MAP40_IOU`]: a second
    /// [`coco::evaluate`] beside the one at 0.50:0.95.
    pub fn compute(images: &[CocoImage], num_categories: usize, params: &CocoParams) -> Self {
        let ev = loose_evaluate(images, num_categories, params);
        let matches = ev.matches_at(MATCH_IOU).unwrap_or(&[]);
        let side = |b: &[f64; 4]| (b[2] * b[3]).sqrt();
        let mut ratios: Vec<f64> = matches
            .iter()
            .map(|m| {
                let img = &images[m.image];
                side(&img.gts[m.gt].bbox) / side(&img.dts[m.det].bbox)
            })
            .collect();
        ratios.sort_by(f64::total_cmp);
        let confident = |score: f64| score >= CONFIDENT_SCORE;
        let all_confident: usize = images
            .iter()
            .map(|img| img.dts.iter().filter(|d| confident(d.score)).count())
            .sum();
        let matched_confident = matches
            .iter()
            .filter(|m| confident(images[m.image].dts[m.det].score))
            .count();
        let nonneg = |v: f64| v.max(0.0);
        Self {
            map30: nonneg(ev.ap_at(MATCH_IOU)),
            map40: nonneg(ev.ap_at(MAP40_IOU)),
            box_ratio_median: quantile(&ratios, 0.5),
            box_ratio_q1: quantile(&ratios, 0.25),
            box_ratio_q3: quantile(&ratios, 0.75),
            unmatched_confident: all_confident - matched_confident,
            matched30: matches.len(),
        }
    }

    /// The `metrics.txt` block: the numbers and one line of reading aid; `map50` is the
    /// figure being explained.
    pub fn text(&self, map50: f64) -> String {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let mut s = format!(
            "Why the figure is what it is (matches at IoU >= {MATCH_IOU}, same class, greedy by score):\n\
             \x20 mAP30 {:.3}, mAP40 {:.3}, mAP50 {map50:.3}\n\
             \x20 label side / prediction side over {} matches: median {} (q1 {}, q3 {})\n\
             \x20 {} predictions with score >= {CONFIDENT_SCORE} match no label\n",
            self.map30,
            self.map40,
            self.matched30,
            f(self.box_ratio_median),
            f(self.box_ratio_q1),
            f(self.box_ratio_q3),
            self.unmatched_confident,
        );
        let sizes = match self.box_ratio_median {
            Some(r) => format!("labels are drawn {r:.2}x the side of the predictions (median)"),
            None => format!("no prediction matches a label at IoU {MATCH_IOU}"),
        };
        s.push_str(&format!(
            "  reading: {sizes}; {} confident predictions match no label: fruit the labels \
             miss, or false positives\n",
            self.unmatched_confident
        ));
        s
    }
}

/// The second [`coco::evaluate`] of [`Explain`]: `params` with the IoU thresholds
/// [`MATCH_IOU`] and [`MAP40_IOU`]. Its `matches_at(MATCH_IOU)` are the loose matches that
/// [`Explain`] counts and [`crate::sheet::worst`] shows, so the two always agree.
pub(crate) fn loose_evaluate(
    images: &[CocoImage],
    num_categories: usize,
    params: &CocoParams,
) -> coco::CocoEval {
    let params = CocoParams {
        iou_thrs: vec![MATCH_IOU, MAP40_IOU],
        ..params.clone()
    };
    coco::evaluate(images, num_categories, &params)
}

/// The `q`-quantile (`0 <= q <= 1`) of ascending `sorted`, interpolated linearly between
/// order statistics as numpy's default (`np.quantile(x, q)`, method "linear"): at
/// position `h = (n - 1) q`, `x[floor h] + (h - floor h) (x[floor h + 1] - x[floor h])`.
/// `None` when empty.
pub fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_is_numpy_linear() {
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[2.0], 0.25), Some(2.0));
        let x = [1.0, 2.0, 3.0, 4.0];
        // np.quantile([1, 2, 3, 4], [.25, .5, .75]) = 1.75, 2.5, 3.25
        assert_eq!(quantile(&x, 0.25), Some(1.75));
        assert_eq!(quantile(&x, 0.5), Some(2.5));
        assert_eq!(quantile(&x, 0.75), Some(3.25));
        assert_eq!(quantile(&x, 1.0), Some(4.0));
        // Odd count: the median is the middle value; q1 of [1, 2, 4, 8, 16] is x[1].
        let y = [1.0, 2.0, 4.0, 8.0, 16.0];
        assert_eq!(quantile(&y, 0.5), Some(4.0));
        assert_eq!(quantile(&y, 0.25), Some(2.0));
        assert_eq!(quantile(&y, 0.75), Some(8.0));
    }
}
