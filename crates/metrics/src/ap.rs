//! Precision / recall / F1 curves over confidence and the best-F1 operating
//! point, with the semantics of ultralytics' `ap_per_class` (the AP numbers
//! themselves come from [`super::coco`], so there is one AP implementation).
//!
//! Per class: detections sorted by confidence, cumulative TP/FP, recall =
//! tpc / (n_gt + 1e-16), precision = tpc / (tpc + fpc); both interpolated with
//! `np.interp` at 1000 confidences in [0, 1] (recall 0 and precision 1 above the
//! highest score). F1 = 2PR / (P + R + 1e-16). The operating point is the argmax
//! of the class-mean F1 smoothed with ultralytics' box filter (`smooth(f, 0.1)`).

use serde::Serialize;

/// Number of points of the confidence grid (`np.linspace(0, 1, 1000)`).
pub const CONF_GRID: usize = 1000;

/// `np.interp(x, xp, fp, left, right)` for non-decreasing `xp`.
pub fn interp(x: f64, xp: &[f64], fp: &[f64], left: f64, right: f64) -> f64 {
    let n = xp.len();
    if n == 0 {
        return left;
    }
    if x < xp[0] {
        return left;
    }
    if x > xp[n - 1] {
        return right;
    }
    // Last j with xp[j] <= x.
    let j = xp.partition_point(|&v| v <= x) - 1;
    if j == n - 1 {
        return fp[n - 1];
    }
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    slope * (x - xp[j]) + fp[j]
}

/// ultralytics `smooth(y, f)`: box filter of odd width `round(len * f * 2) // 2 + 1`,
/// edges padded with the end values.
pub fn smooth(y: &[f64], f: f64) -> Vec<f64> {
    if y.is_empty() {
        return Vec::new();
    }
    let nf = ((y.len() as f64 * f * 2.0).round() as usize) / 2 + 1;
    let half = nf / 2;
    let (first, last) = (y[0], y[y.len() - 1]);
    let padded: Vec<f64> = std::iter::repeat_n(first, half)
        .chain(y.iter().copied())
        .chain(std::iter::repeat_n(last, half))
        .collect();
    padded
        .windows(nf)
        .map(|w| w.iter().sum::<f64>() / nf as f64)
        .collect()
}

/// One detection's outcome for the curves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoredOutcome {
    /// Predicted class.
    pub class: usize,
    /// Confidence.
    pub score: f64,
    /// Whether it matched a gt (COCO's match at IoU 0.5).
    pub tp: bool,
}

/// Curves over the confidence grid and the best-F1 operating point.
#[derive(Clone, Debug, Serialize)]
pub struct ConfidenceCurves {
    /// The grid, 0..=1 in [`CONF_GRID`] steps.
    pub conf: Vec<f64>,
    /// `[class][grid]`; all zero for classes without gt.
    pub precision: Vec<Vec<f64>>,
    /// `[class][grid]`, as `precision`.
    pub recall: Vec<Vec<f64>>,
    /// `[class][grid]`, as `precision`.
    pub f1: Vec<Vec<f64>>,
    /// Classes that have gt: the ones averaged (ultralytics' `unique_classes`).
    pub classes_with_gt: Vec<usize>,
    /// Grid index of the best smoothed mean F1.
    pub best_index: usize,
}

impl ConfidenceCurves {
    /// Mean over `classes_with_gt` of a per-class curve (zeros if none).
    pub fn mean_curve(&self, curves: &[Vec<f64>]) -> Vec<f64> {
        let n = self.classes_with_gt.len();
        let mut m = vec![0.0; self.conf.len()];
        if n == 0 {
            return m;
        }
        for &c in &self.classes_with_gt {
            for (acc, v) in m.iter_mut().zip(&curves[c]) {
                *acc += v;
            }
        }
        m.iter_mut().for_each(|v| *v /= n as f64);
        m
    }

    /// Confidence at the operating point.
    pub fn best_conf(&self) -> f64 {
        self.conf[self.best_index]
    }
}

/// Build the curves for `num_classes` classes from detection outcomes and gt counts.
pub fn confidence_curves(
    outcomes: &[ScoredOutcome],
    num_gt: &[usize],
    num_classes: usize,
) -> ConfidenceCurves {
    let eps = 1e-16;
    let conf = super::coco::linspace(0.0, 1.0, CONF_GRID);
    let mut precision = vec![vec![0.0; CONF_GRID]; num_classes];
    let mut recall = vec![vec![0.0; CONF_GRID]; num_classes];
    let mut f1 = vec![vec![0.0; CONF_GRID]; num_classes];
    let classes_with_gt: Vec<usize> = (0..num_classes)
        .filter(|&c| num_gt.get(c).copied().unwrap_or(0) > 0)
        .collect();
    for &c in &classes_with_gt {
        let mut dets: Vec<&ScoredOutcome> = outcomes.iter().filter(|o| o.class == c).collect();
        if dets.is_empty() {
            continue;
        }
        dets.sort_by(|a, b| (b.score + 0.0).total_cmp(&(a.score + 0.0)));
        // np.interp needs increasing xp: use -score, as ultralytics does.
        let xp: Vec<f64> = dets.iter().map(|d| -d.score).collect();
        let (mut tpc, mut fpc) = (0.0, 0.0);
        let mut rec = Vec::with_capacity(dets.len());
        let mut pre = Vec::with_capacity(dets.len());
        for d in &dets {
            if d.tp {
                tpc += 1.0;
            } else {
                fpc += 1.0;
            }
            rec.push(tpc / (num_gt[c] as f64 + eps));
            pre.push(tpc / (tpc + fpc));
        }
        let (r_last, p_last) = (rec[rec.len() - 1], pre[pre.len() - 1]);
        for (g, &x) in conf.iter().enumerate() {
            let r = interp(-x, &xp, &rec, 0.0, r_last);
            let p = interp(-x, &xp, &pre, 1.0, p_last);
            recall[c][g] = r;
            precision[c][g] = p;
            f1[c][g] = 2.0 * p * r / (p + r + eps);
        }
    }
    let mut curves = ConfidenceCurves {
        conf,
        precision,
        recall,
        f1,
        classes_with_gt,
        best_index: 0,
    };
    let smoothed = smooth(&curves.mean_curve(&curves.f1), 0.1);
    // First maximum, as np.argmax.
    let mut best = 0;
    for (i, &v) in smoothed.iter().enumerate() {
        if v > smoothed[best] {
            best = i;
        }
    }
    curves.best_index = best;
    curves
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp_matches_numpy_semantics() {
        let xp = [0.0, 1.0, 1.0, 2.0];
        let fp = [0.0, 10.0, 20.0, 40.0];
        assert_eq!(interp(-1.0, &xp, &fp, -5.0, 99.0), -5.0);
        assert_eq!(interp(3.0, &xp, &fp, -5.0, 99.0), 99.0);
        assert_eq!(interp(0.5, &xp, &fp, -5.0, 99.0), 5.0);
        // At a repeated xp numpy takes the last of the run.
        assert_eq!(interp(1.0, &xp, &fp, -5.0, 99.0), 20.0);
        assert_eq!(interp(1.5, &xp, &fp, -5.0, 99.0), 30.0);
        assert_eq!(interp(2.0, &xp, &fp, -5.0, 99.0), 40.0);
    }

    #[test]
    fn smooth_box_filter() {
        // ultralytics uses len 1000 and f 0.1: width 101, 50 on each side.
        let y: Vec<f64> = (0..1000)
            .map(|i| if i == 500 { 101.0 } else { 0.0 })
            .collect();
        let s = smooth(&y, 0.1);
        assert_eq!(s.len(), 1000);
        assert!((s[450] - 1.0).abs() < 1e-12 && (s[550] - 1.0).abs() < 1e-12);
        assert_eq!(s[449], 0.0);
        assert_eq!(s[551], 0.0);
        // Edges padded with end values: constant stays constant.
        let c = smooth(&vec![0.3; 1000], 0.1);
        assert!(c.iter().all(|v| (v - 0.3).abs() < 1e-12));
    }

    /// One class, 2 gt, detections 0.9 TP, 0.6 FP, 0.3 TP. Between scores the
    /// curves interpolate linearly in confidence.
    #[test]
    fn curves_and_operating_point() {
        let o = |score, tp| ScoredOutcome {
            class: 0,
            score,
            tp,
        };
        let outs = [o(0.9, true), o(0.6, false), o(0.3, true)];
        let c = confidence_curves(&outs, &[2, 0], 2);
        assert_eq!(c.classes_with_gt, vec![0]);
        let at = |conf: f64| ((conf * 999.0).round()) as usize;
        // Above the top score: recall 0, precision 1.
        assert_eq!(c.recall[0][at(0.95)], 0.0);
        assert_eq!(c.precision[0][at(0.95)], 1.0);
        // Below the lowest score: final values, recall 1, precision 2/3.
        assert!((c.recall[0][at(0.1)] - 1.0).abs() < 1e-12);
        assert!((c.precision[0][at(0.1)] - 2.0 / 3.0).abs() < 1e-12);
        // At conf 0.75, halfway between 0.9 (r .5, p 1) and 0.6 (r .5, p .5).
        let g = &c.conf;
        let i = at(0.75);
        let frac = (0.9 - g[i]) / 0.3;
        assert!((c.precision[0][i] - (1.0 - 0.5 * frac)).abs() < 1e-9);
        assert!((c.recall[0][i] - 0.5).abs() < 1e-12);
        // Class 1 has no gt: all zero, not averaged.
        assert!(c.f1[1].iter().all(|&v| v == 0.0));
        // F1 is 0.8 below 0.3 (p 2/3, r 1) and 2/3 at 0.9..0.6 (p 1, r .5); the best
        // smoothed mean is in the low-confidence plateau.
        assert!(c.best_conf() < 0.3, "{}", c.best_conf());
        assert!((c.f1[0][c.best_index] - 0.8).abs() < 1e-9);
    }
}
