//! Evaluator + write_report end to end on a synthetic two-class validation set.

use std::path::PathBuf;

use citrus_metrics::{Detection, Evaluator, GroundTruth, write_report};

/// Small deterministic generator (no dependency on rand's stream stability).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn synthetic() -> Evaluator {
    let mut rng = Lcg(7);
    let mut ev = Evaluator::new(vec!["orange".into(), "lemon".into()]);
    for _ in 0..40 {
        let mut gts = Vec::new();
        let mut dets = Vec::new();
        for _ in 0..(rng.next() * 6.0) as usize {
            let class = usize::from(rng.next() < 0.4);
            let s = 10.0 + rng.next() * 150.0;
            let (x, y) = (rng.next() * 500.0, rng.next() * 400.0);
            let b = [x, y, x + s, y + s * (0.8 + 0.4 * rng.next())];
            gts.push(GroundTruth {
                bbox: b.map(|v| v as f32),
                class,
            });
            if rng.next() < 0.85 {
                let j = s * 0.15 * (rng.next() - 0.5);
                let dclass = if rng.next() < 0.95 { class } else { 1 - class };
                dets.push(Detection {
                    bbox: [b[0] + j, b[1] - j, b[2] + j, b[3]].map(|v| v as f32),
                    score: (0.3 + 0.7 * rng.next()) as f32,
                    class: dclass,
                });
            }
        }
        for _ in 0..(rng.next() * 3.0) as usize {
            let (x, y) = (rng.next() * 500.0, rng.next() * 400.0);
            dets.push(Detection {
                bbox: [x, y, x + 40.0, y + 40.0].map(|v| v as f32),
                score: (0.6 * rng.next()) as f32,
                class: usize::from(rng.next() < 0.5),
            });
        }
        ev.add_image(&dets, &gts);
    }
    ev
}

#[test]
fn report_files_are_written_and_consistent() {
    let summary = synthetic().summary();
    assert_eq!(summary.images, 40);
    assert_eq!(summary.instances, 115);
    // pycocotools' COCOeval on the same boxes (tests/pycocotools/report_synthetic.py).
    let pycocotools = [
        0.536941476900333,
        0.6739659519373539,
        0.6739659519373539,
        0.6012729844413012,
        0.550875934675736,
        0.5605851785889643,
        0.30890175219023785,
        0.6430851063829788,
        0.6430851063829788,
        0.6312499999999999,
        0.6881381381381381,
        0.6080086580086579,
    ];
    for (k, (ours, theirs)) in summary.coco.to_array().iter().zip(pycocotools).enumerate() {
        assert!(
            (ours - theirs).abs() < 1e-12,
            "stat {k}: ours {ours} pycocotools {theirs}"
        );
    }
    assert_eq!(summary.map50, summary.coco.ap50);
    assert_eq!(summary.map50_95, summary.coco.ap);
    // Per-class AP50 (COCOeval's precision array at IoU 0.5, area all, 100 dets).
    for (c, want) in [0.719953282882771, 0.6279786209919369].iter().enumerate() {
        let got = summary.per_class[c].ap50;
        assert!((got - want).abs() < 1e-12, "class {c} AP50 {got} vs {want}");
    }
    let mean_ap50 = summary.per_class.iter().map(|c| c.ap50).sum::<f64>() / 2.0;
    assert!((mean_ap50 - summary.map50).abs() < 1e-12);
    // P/R/F1 at the best smoothed-F1 confidence, by ultralytics' `ap_per_class` rules on
    // COCOeval's IoU-0.5 matches (the same script).
    let (p, r, f1, conf) = (
        0.7494305599284103,
        0.7620463078848561,
        0.7556832429733511,
        0.2882882882882883,
    );
    assert!(
        (summary.precision - p).abs() < 1e-9,
        "P {}",
        summary.precision
    );
    assert!((summary.recall - r).abs() < 1e-9, "R {}", summary.recall);
    assert!((summary.f1 - f1).abs() < 1e-9, "F1 {}", summary.f1);
    assert!(
        (summary.best_conf - conf).abs() < 1e-12,
        "conf {}",
        summary.best_conf
    );

    let dir = std::env::var_os("CITRUS_REPORT_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            std::env::temp_dir().join(format!("citrus-report-{}", std::process::id()))
        });
    write_report(
        &dir,
        &summary,
        &serde_json::json!({"weights": "best.safetensors", "epochs": 3}),
    )
    .unwrap();
    for f in [
        "metrics.json",
        "metrics.txt",
        "PR_curve.png",
        "F1_curve.png",
        "P_curve.png",
        "R_curve.png",
        "confusion_matrix.png",
    ] {
        let p = dir.join(f);
        assert!(
            p.metadata().map(|m| m.len() > 100).unwrap_or(false),
            "{f} missing"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(json["weights"], "best.safetensors");
    assert_eq!(json["epochs"], 3);
    assert_eq!(json["coco"]["AP50"].as_f64().unwrap(), summary.coco.ap50);
    assert!((json["fitness"].as_f64().unwrap() - summary.fitness()).abs() < 1e-12);
    assert_eq!(json["per_class"][1]["name"], "lemon");
    let txt = std::fs::read_to_string(dir.join("metrics.txt")).unwrap();
    assert!(txt.contains("orange") && txt.contains("mAP50-95") && txt.contains("Average Recall"));
    // Keys keep the Summary's field order (pycocotools' order inside "coco").
    let text = std::fs::read_to_string(dir.join("metrics.json")).unwrap();
    let pos = |k: &str| text.find(&format!("\"{k}\"")).unwrap();
    assert!(pos("names") < pos("precision") && pos("AP") < pos("AP50") && pos("AP50") < pos("APs"));
    assert!(pos("fitness") < pos("weights"));
    // Extra fields must be an object and must not shadow a metric.
    assert!(write_report(&dir, &summary, &serde_json::json!([1, 2])).is_err());
    assert!(write_report(&dir, &summary, &serde_json::json!({"map50": 1})).is_err());
}
