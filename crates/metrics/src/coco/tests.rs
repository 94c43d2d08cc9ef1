//! pycocotools semantics checked on hand-computed cases.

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

/// Matches name the gt by its index in the image's `gts` (across categories and the
/// "not ignored first" reordering), are greedy by score, and leave crowd matches out.
#[test]
fn matches_name_image_gt_indices() {
    let mut crowd = gt(0.0, 0.0, 300.0, 300.0);
    crowd.iscrowd = true;
    let mut other = gt(400.0, 0.0, 50.0, 50.0);
    other.category = 1;
    let img = CocoImage {
        // 0: crowd, 1: class 1, 2: class 0 (IoU 1 with dts[1], 0.36 with dts[0]).
        gts: vec![crowd, other, gt(500.0, 0.0, 100.0, 100.0)],
        dts: vec![
            // Inside the crowd region only.
            dt(10.0, 10.0, 40.0, 40.0, 0.95),
            // The lower score takes nothing: the 0.9 one took the gt first.
            dt(500.0, 0.0, 100.0, 100.0, 0.5),
            dt(520.0, 20.0, 60.0, 60.0, 0.9),
        ],
    };
    let params = CocoParams {
        iou_thrs: vec![0.3, 0.4],
        ..CocoParams::default()
    };
    let ev = evaluate(&[img], 2, &params);
    let at30 = ev.matches_at(0.3).unwrap();
    assert_eq!(
        at30,
        &[GtMatch {
            image: 0,
            det: 2,
            gt: 2,
            category: 0,
        }]
    );
    // At 0.4 the 0.9 detection (IoU 0.36) matches nothing, so the 0.5 one takes the gt.
    let at40 = ev.matches_at(0.4).unwrap();
    assert_eq!(at40.len(), 1);
    assert_eq!((at40[0].det, at40[0].gt), (1, 2));
    assert!(ev.matches_at(0.5).is_none());
    // ap_at is summarize()'s AP at that threshold: at 0.3 ranks TP(.9) FP(.5) -> AP 1
    // (class 1 has gt but no detections: 0 at every recall, so the mean is 1/2).
    assert!(close(ev.ap_at(0.3), 0.5));
    assert_eq!(ev.ap_at(0.5), -1.0);
}

/// `ap_at(0.5)` is `stats.ap50`, whatever the other thresholds.
#[test]
fn ap_at_is_summarize_ap50() {
    let img = CocoImage {
        gts: vec![gt(0.0, 0.0, 100.0, 100.0), gt(200.0, 0.0, 50.0, 50.0)],
        dts: vec![
            dt(25.0, 0.0, 100.0, 100.0, 0.5),
            dt(200.0, 10.0, 50.0, 50.0, 0.7),
            dt(400.0, 0.0, 50.0, 50.0, 0.6),
        ],
    };
    let ev = evaluate(std::slice::from_ref(&img), 1, &CocoParams::default());
    assert_eq!(ev.ap_at(0.5), ev.stats.ap50);
    assert_eq!(ev.ap_at(0.75), ev.stats.ap75);
    let three = CocoParams {
        iou_thrs: vec![0.3, 0.4, 0.5],
        ..CocoParams::default()
    };
    assert_eq!(evaluate(&[img], 1, &three).ap_at(0.5), ev.stats.ap50);
}
