//! Multi-object tracking metrics on MOT Challenge files: CLEAR MOT (MOTA, MOTP, switches,
//! fragmentations) as motmetrics computes it by default, the ID measures (IDF1, IDP, IDR),
//! and HOTA (with DetA, AssA, LocA) as TrackEval computes it.
//!
//! Why three families: MOTA counts per-frame errors and barely sees identity (a track that
//! swaps fruit costs one switch); IDF1 asks whether each fruit kept one id over its whole
//! life, which is what counting along a row needs; HOTA balances detection and association
//! and is what recent trackers report. Each reproduces its reference tool, so our figures
//! sit beside published ones: `benches/track/reference.py` runs motmetrics 1.4 and TrackEval
//! 1.3 on the fixtures in `crates/metrics/tests/fixtures/mot/`, and `tests/mot_fixtures.rs`
//! checks every value here against theirs to 1e-9.
//!
//! Matching is by box IoU: motmetrics' pairs need `1 - IoU <= 0.5` ([`clear`]); HOTA sweeps
//! IoU thresholds ([`hota`]). All assignment problems go through
//! [`citrus_track::assign::linear_sum_assignment`], which picks scipy's pairs on ties, so
//! exact ties (integer boxes, duplicated predictions) resolve as in the references.
//!
//! [`evaluate_files`] is the whole job for a binary (`eval --mot-gt GT --mot-dt DT`):
//! read both files ([`mod@file`]), evaluate, return a [`MotSummary`] to print or serialize.

pub mod clear;
pub mod file;
pub mod hota;
mod identity;

use std::path::Path;

use serde::Serialize;

pub use file::{MotBox, MotError, MotSequence, Role, parse_mot, read_mot};
pub use hota::HotaCurves;

/// Every metric of one evaluation. Ratios that divide by zero are NaN or infinite as in
/// motmetrics (MOTP with no match is NaN; MOTA with no ground truth is NaN or -inf); serde_json
/// writes those as `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotSummary {
    /// MOTA = 1 - (misses + switches + false positives) / gt boxes.
    pub mota: f64,
    /// MOTP as motmetrics reports it: the mean `1 - IoU` of the matched pairs (lower is
    /// better; 1 - MOTP is the mean IoU).
    pub motp: f64,
    /// IDF1 = 2 IDTP / (gt boxes + predicted boxes).
    pub idf1: f64,
    /// HOTA, the mean over the 19 alphas.
    pub hota: f64,
    /// Identity switches (motmetrics' `num_switches`).
    pub id_switches: u64,
    /// Distinct ground-truth ids (motmetrics' `num_unique_objects`).
    pub num_gt_ids: u64,
    /// Distinct predicted ids.
    pub num_pred_ids: u64,
    /// Frames in either file.
    pub num_frames: u64,
    /// Ground-truth boxes (conf-0 rows left out).
    pub num_objects: u64,
    /// Predicted boxes.
    pub num_predictions: u64,
    /// Matches that are not switches.
    pub num_matches: u64,
    /// Hypotheses taking another object than their last one (motmetrics' `num_transfer`).
    pub num_transfer: u64,
    /// Switches to a hypothesis never seen before.
    pub num_ascend: u64,
    /// Transfers to an object never matched before.
    pub num_migrate: u64,
    /// Predicted boxes matching nothing.
    pub num_false_positives: u64,
    /// Ground-truth boxes matched by nothing.
    pub num_misses: u64,
    /// Tracked -> missed transitions within each object's tracked span.
    pub num_fragmentations: u64,
    /// Objects matched in at least 80 % of their frames.
    pub mostly_tracked: u64,
    /// Objects matched in 20-80 % of their frames.
    pub partially_tracked: u64,
    /// Objects matched in under 20 % of their frames.
    pub mostly_lost: u64,
    /// (matches + switches) / (matches + switches + false positives).
    pub precision: f64,
    /// (matches + switches) / gt boxes.
    pub recall: f64,
    /// IDTP / (IDTP + IDFP).
    pub idp: f64,
    /// IDTP / (IDTP + IDFN).
    pub idr: f64,
    /// Frames the best one-to-one id matching agrees on.
    pub idtp: u64,
    /// Predicted boxes that matching leaves.
    pub idfp: u64,
    /// Ground-truth boxes that matching leaves.
    pub idfn: u64,
    /// Detection accuracy, mean over alphas.
    pub deta: f64,
    /// Association accuracy, mean over alphas.
    pub assa: f64,
    /// Localisation accuracy (mean IoU of the true positives), mean over alphas.
    pub loca: f64,
    /// Detection recall, mean over alphas.
    pub detre: f64,
    /// Detection precision, mean over alphas.
    pub detpr: f64,
    /// Association recall, mean over alphas.
    pub assre: f64,
    /// Association precision, mean over alphas.
    pub asspr: f64,
    /// Open-world tracking accuracy, mean over alphas.
    pub owta: f64,
    /// HOTA at alpha 0.05 (TrackEval's `HOTA(0)`).
    pub hota0: f64,
    /// LocA at alpha 0.05 (`LocA(0)`).
    pub loca0: f64,
    /// `HOTA(0) x LocA(0)`.
    pub hotaloca0: f64,
    /// The HOTA family per alpha.
    pub hota_alpha: HotaCurves,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Evaluates predicted tracks against ground truth.
pub fn evaluate(gt: &MotSequence, pred: &MotSequence) -> Result<MotSummary, MotError> {
    let c = clear::accumulate(gt, pred)?;
    let idtp = identity::idtp(&c.pairable)?;
    let h = hota::hota(gt, pred)?;
    let detections = (c.num_matches + c.num_switches) as f64;
    let objects = c.num_objects as f64;
    let predictions = c.num_predictions as f64;
    let idfn = c.num_objects - idtp;
    let idfp = c.num_predictions - idtp;
    let t = idtp as f64;
    Ok(MotSummary {
        mota: 1.0 - (c.num_misses + c.num_switches + c.num_false_positives) as f64 / objects,
        motp: c.dist_sum / detections,
        idf1: 2.0 * t / (objects + predictions),
        hota: mean(&h.hota),
        id_switches: c.num_switches,
        num_gt_ids: c.num_gt_ids,
        num_pred_ids: c.num_pred_ids,
        num_frames: c.num_frames,
        num_objects: c.num_objects,
        num_predictions: c.num_predictions,
        num_matches: c.num_matches,
        num_transfer: c.num_transfer,
        num_ascend: c.num_ascend,
        num_migrate: c.num_migrate,
        num_false_positives: c.num_false_positives,
        num_misses: c.num_misses,
        num_fragmentations: c.num_fragmentations,
        mostly_tracked: c.mostly_tracked,
        partially_tracked: c.partially_tracked,
        mostly_lost: c.mostly_lost,
        precision: detections / (c.num_false_positives as f64 + detections),
        recall: detections / objects,
        idp: t / (t + idfp as f64),
        idr: t / (t + idfn as f64),
        idtp,
        idfp,
        idfn,
        deta: mean(&h.deta),
        assa: mean(&h.assa),
        loca: mean(&h.loca),
        detre: mean(&h.detre),
        detpr: mean(&h.detpr),
        assre: mean(&h.assre),
        asspr: mean(&h.asspr),
        owta: mean(&h.owta),
        hota0: h.hota[0],
        loca0: h.loca[0],
        hotaloca0: h.hota[0] * h.loca[0],
        hota_alpha: h,
    })
}

/// Reads a ground-truth and a predicted-tracks MOT file and evaluates them: the function a
/// binary calls.
pub fn evaluate_files(gt: &Path, dt: &Path) -> Result<MotSummary, MotError> {
    let g = read_mot(gt, Role::Gt)?;
    let d = read_mot(dt, Role::Pred)?;
    evaluate(&g, &d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(text: &str, role: Role) -> MotSequence {
        parse_mot(text, Path::new("t.txt"), role).unwrap()
    }

    /// Two fruit, the tracker swaps their ids after frame 2: hand-counted CLEAR and ID.
    #[test]
    fn hand_counted_swap() {
        let gt = seq(
            "1,1,0,0,10,10,1\n1,2,100,0,10,10,1\n2,1,0,0,10,10,1\n2,2,100,0,10,10,1\n\
             3,1,0,0,10,10,1\n3,2,100,0,10,10,1\n",
            Role::Gt,
        );
        let dt = seq(
            "1,7,0,0,10,10,0.9\n1,8,100,0,10,10,0.9\n2,7,0,0,10,10,0.9\n2,8,100,0,10,10,0.9\n\
             3,8,0,0,10,10,0.9\n3,7,100,0,10,10,0.9\n",
            Role::Pred,
        );
        let s = evaluate(&gt, &dt).unwrap();
        assert_eq!((s.id_switches, s.num_matches, s.num_misses), (2, 4, 0));
        assert_eq!(s.mota, 1.0 - 2.0 / 6.0);
        assert_eq!(s.motp, 0.0);
        assert_eq!((s.idtp, s.idfp, s.idfn), (4, 2, 2));
        assert_eq!(s.idf1, 8.0 / 12.0);
        assert_eq!((s.num_gt_ids, s.num_pred_ids), (2, 2));
        // Exact boxes: DetA 1 at every alpha; AssA: each matched pair (1,7), (2,8) has 2
        // TPA of 3 + 3 - 2 = 4 -> 0.5, the swapped (1,8), (2,7) 1 of 5 -> 0.2, weighted by
        // their TPs: (2*0.5*2 + 1*0.2*2) / 6 = 0.4.
        assert!((s.deta - 1.0).abs() < 1e-12);
        assert!((s.assa - 0.4).abs() < 1e-12, "{}", s.assa);
        assert!((s.hota - 0.4f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.loca, 1.0);
        let json = serde_json::to_value(&s).unwrap();
        for key in [
            "mota",
            "motp",
            "idf1",
            "hota",
            "id_switches",
            "num_gt_ids",
            "num_pred_ids",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
    }

    #[test]
    fn empty_inputs_do_not_panic() {
        let none = MotSequence::default();
        let one = seq("1,1,0,0,10,10,1\n", Role::Gt);
        let s = evaluate(&none, &none).unwrap();
        assert!(s.mota.is_nan() && s.motp.is_nan() && s.idf1.is_nan());
        assert_eq!(s.hota, 0.0);
        let s = evaluate(&none, &one).unwrap();
        assert_eq!(s.mota, f64::NEG_INFINITY);
        assert_eq!(s.num_false_positives, 1);
        let s = evaluate(&one, &none).unwrap();
        assert_eq!((s.mota, s.num_misses, s.idfn), (0.0, 1, 1));
        // Non-finite values serialize as null, never as invalid JSON.
        assert!(serde_json::to_string(&evaluate(&none, &none).unwrap()).is_ok());
    }
}
