//! The explaining numbers of every report (`map30`, `map40`, box ratios,
//! `unmatched_confident`, `matched30`) on closed-form cases, through the Evaluator and
//! `write_report`.

use std::path::PathBuf;

use citrus_metrics::explain::CONFIDENT_SCORE;
use citrus_metrics::{Detection, Evaluator, GroundTruth, Summary, write_report};

fn det(b: [f32; 4], score: f32, class: usize) -> Detection {
    Detection {
        bbox: b,
        score,
        class,
    }
}
fn gt(b: [f32; 4], class: usize) -> GroundTruth {
    GroundTruth { bbox: b, class }
}
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

/// A square of side `side` centred on (`cx`, `cy`).
fn square(cx: f32, cy: f32, side: f32) -> [f32; 4] {
    let h = side / 2.0;
    [cx - h, cy - h, cx + h, cy + h]
}

fn one_image(dets: &[Detection], gts: &[GroundTruth], classes: usize) -> Summary {
    let names = (0..classes).map(|c| format!("class{c}")).collect();
    let mut ev = Evaluator::new(names);
    ev.add_image(dets, gts);
    ev.summary()
}

fn temp_dir(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("citrus-explain-{name}-{}", std::process::id()))
}

/// A prediction of 0.6 the label's side on the same centre: IoU 0.36, a match at 0.3 but
/// not at 0.4 or 0.5. map30 1, map40 and map50 0, ratio 1 / 0.6.
#[test]
fn loose_label_is_found_at_iou_30_only() {
    let s = one_image(
        &[det(square(200.0, 200.0, 60.0), 0.9, 0)],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        1,
    );
    let e = &s.explain;
    assert!(close(e.map30, 1.0), "{}", e.map30);
    assert_eq!(e.map40, 0.0);
    assert_eq!(s.map50, 0.0);
    assert_eq!(e.matched30, 1);
    for q in [e.box_ratio_median, e.box_ratio_q1, e.box_ratio_q3] {
        let q = q.unwrap();
        assert!((q - 1.0 / 0.6).abs() < 1e-6, "{q}");
    }
    assert_eq!(e.unmatched_confident, 0);
    let txt = citrus_metrics::report::format_table(&s);
    assert!(txt.contains("Why the figure is what it is"), "{txt}");
    assert!(
        txt.contains("mAP30 1.000, mAP40 0.000, mAP50 0.000"),
        "{txt}"
    );
    assert!(
        txt.contains("labels are drawn 1.67x the side of the predictions (median)"),
        "{txt}"
    );
}

/// Confident predictions far from any label count; one below the confidence does not;
/// one at exactly the confidence does.
#[test]
fn confident_far_predictions_are_unmatched() {
    let s = one_image(
        &[
            det(square(200.0, 200.0, 100.0), 0.9, 0),
            det(square(600.0, 600.0, 50.0), 0.8, 0),
            det(square(800.0, 100.0, 50.0), 0.1, 0),
        ],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        1,
    );
    assert_eq!(s.explain.unmatched_confident, 1);
    assert_eq!(s.explain.matched30, 1);
    assert_eq!(s.explain.box_ratio_median, Some(1.0));
    let at = one_image(
        &[det(square(600.0, 600.0, 50.0), CONFIDENT_SCORE as f32, 0)],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        1,
    );
    assert_eq!(at.explain.unmatched_confident, 1);
}

/// Greedy by score, one prediction per label: the higher-scored, looser prediction takes
/// the label, the exact one below it is a duplicate that matches nothing.
#[test]
fn greedy_by_score_one_prediction_per_label() {
    let s = one_image(
        &[
            det(square(200.0, 200.0, 100.0), 0.5, 0),
            det(square(200.0, 200.0, 60.0), 0.9, 0),
        ],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        1,
    );
    assert_eq!(s.explain.matched30, 1);
    assert!((s.explain.box_ratio_median.unwrap() - 1.0 / 0.6).abs() < 1e-6);
    assert_eq!(s.explain.unmatched_confident, 1);
}

/// No predictions: ratios null in metrics.json, nothing unmatched, map30 0.
#[test]
fn no_predictions_give_null_ratios() {
    let s = one_image(&[], &[gt(square(200.0, 200.0, 100.0), 0)], 1);
    let e = &s.explain;
    assert_eq!(
        (e.box_ratio_median, e.box_ratio_q1, e.box_ratio_q3),
        (None, None, None)
    );
    assert_eq!((e.unmatched_confident, e.matched30), (0, 0));
    assert_eq!((e.map30, e.map40), (0.0, 0.0));
    let dir = temp_dir("empty");
    write_report(&dir, &s, &serde_json::Value::Null).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    for k in ["box_ratio_median", "box_ratio_q1", "box_ratio_q3"] {
        assert!(json[k].is_null(), "{k}: {json}");
    }
    assert_eq!(json["unmatched_confident"], 0);
    assert_eq!(json["matched30"], 0);
    assert_eq!(json["map30"], 0.0);
    let txt = std::fs::read_to_string(dir.join("metrics.txt")).unwrap();
    assert!(
        txt.contains("no prediction matches a label at IoU 0.3"),
        "{txt}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A prediction on the label's box but of another class matches nothing.
#[test]
fn match_across_classes_does_not_count() {
    let s = one_image(
        &[det(square(200.0, 200.0, 100.0), 0.9, 1)],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        2,
    );
    let e = &s.explain;
    assert_eq!(e.matched30, 0);
    assert_eq!(e.box_ratio_median, None);
    assert_eq!(e.unmatched_confident, 1);
    assert_eq!(e.map30, 0.0);
    // With a same-class prediction too, only that one matches (class 1 has no gt).
    let s = one_image(
        &[
            det(square(200.0, 200.0, 100.0), 0.9, 1),
            det(square(200.0, 200.0, 80.0), 0.8, 0),
        ],
        &[gt(square(200.0, 200.0, 100.0), 0)],
        2,
    );
    assert_eq!(s.explain.matched30, 1);
    assert!((s.explain.box_ratio_median.unwrap() - 1.25).abs() < 1e-6);
    assert_eq!(s.explain.unmatched_confident, 1);
    assert!(close(s.explain.map30, 1.0));
}

/// Labels of side 100, 120, 140, 160, each with a prediction of side 100 on its centre
/// (IoU 1, 0.69, 0.51, 0.39): ratios 1.0, 1.2, 1.4, 1.6, numpy-linear quartiles 1.15,
/// 1.3, 1.45.
#[test]
fn quartiles_over_several_matches() {
    let mut dets = Vec::new();
    let mut gts = Vec::new();
    for (i, side) in [140.0, 100.0, 160.0, 120.0].into_iter().enumerate() {
        let cx = 100.0 + 300.0 * i as f32;
        gts.push(gt(square(cx, 200.0, side), 0));
        dets.push(det(square(cx, 200.0, 100.0), 0.9 - 0.1 * i as f32, 0));
    }
    let s = one_image(&dets, &gts, 1);
    let e = &s.explain;
    assert_eq!(e.matched30, 4);
    let near = |v: Option<f64>, want: f64| (v.unwrap() - want).abs() < 1e-6;
    assert!(near(e.box_ratio_q1, 1.15), "{:?}", e.box_ratio_q1);
    assert!(near(e.box_ratio_median, 1.3), "{:?}", e.box_ratio_median);
    assert!(near(e.box_ratio_q3, 1.45), "{:?}", e.box_ratio_q3);
    assert!(close(e.map30, 1.0));
    // At 0.4 and at 0.5 the 160 one (IoU 0.39) misses: the same three matches.
    assert!(e.map40 < 1.0);
    assert_eq!(e.map40, s.map50);
}

/// On a synthetic set: the new keys sit at the top level of metrics.json beside mAP50,
/// and AP at 0.3 is not below AP at 0.5 there.
#[test]
fn report_has_the_keys() {
    let mut ev = Evaluator::new(vec!["orange".into()]);
    for i in 0..10 {
        let cx = 100.0 + 10.0 * i as f32;
        // Labels 1.3x the prediction's side: IoU 0.59 at 0.5, all matched at 0.3.
        ev.add_image(
            &[
                det(square(cx, 100.0, 50.0), 0.5 + 0.04 * i as f32, 0),
                det(square(cx + 300.0, 300.0, 40.0), 0.3, 0),
            ],
            &[gt(square(cx, 100.0, 65.0), 0)],
        );
    }
    let s = ev.summary();
    assert!(s.explain.map30 >= s.map50);
    assert_eq!(s.explain.matched30, 10);
    assert_eq!(s.explain.unmatched_confident, 10);
    assert!((s.explain.box_ratio_median.unwrap() - 1.3).abs() < 1e-6);
    let dir = temp_dir("keys");
    write_report(&dir, &s, &serde_json::json!({"weights": "w"})).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    for k in [
        "map30",
        "map40",
        "box_ratio_median",
        "box_ratio_q1",
        "box_ratio_q3",
        "unmatched_confident",
        "matched30",
    ] {
        assert!(!json[k].is_null(), "{k}: {json}");
    }
    assert!(json.get("explain").is_none());
    assert_eq!(json["matched30"], 10);
    assert_eq!(json["map30"].as_f64().unwrap(), s.explain.map30);
    // An extra field may not shadow them.
    assert!(write_report(&dir, &s, &serde_json::json!({"map30": 1})).is_err());
    let txt = std::fs::read_to_string(dir.join("metrics.txt")).unwrap();
    assert!(
        txt.contains("10 confident predictions match no label: fruit the labels miss"),
        "{txt}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
