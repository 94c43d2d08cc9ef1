//! The `eval` binary's COCO mode, run as a user would.

use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_metrics::CocoStats;

/// The pycocotools fixtures live with the metrics crate (crates/metrics/tests/fixtures/coco).
fn fixture(name: &str) -> PathBuf {
    fixture_in("coco", name)
}

/// A fixture of the metrics crate's `tests/fixtures/<kind>` (coco: pycocotools; mot:
/// motmetrics and TrackEval).
fn fixture_in(kind: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../metrics/tests/fixtures")
        .join(kind)
        .join(name)
}

fn tmp_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-eval-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn coco_mode_writes_pycocotools_numbers() {
    let out = tmp_dir().join("sub/metrics.json");
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .arg("--coco-dt")
        .arg(fixture("case00_dt.json"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8(o.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 12);
    assert!(
        stdout.starts_with(
            " Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = "
        )
    );
    let text = std::fs::read_to_string(&out).unwrap();
    // Keys in pycocotools' order.
    let keys: Vec<&str> = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix('"')?.split('"').next())
        .collect();
    assert_eq!(
        keys,
        [
            "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl"
        ]
    );
    let ours: CocoStats = serde_json::from_str(&text).unwrap();
    let theirs: CocoStats =
        serde_json::from_str(&std::fs::read_to_string(fixture("case00_expected.json")).unwrap())
            .unwrap();
    for (a, b) in ours.to_array().iter().zip(theirs.to_array()) {
        assert!((a - b).abs() <= 1e-12, "{a} vs {b}");
    }
    // The printed table is pycocotools' to the digit: each line ends in ` = %0.3f`.
    for (line, want) in stdout.lines().zip(theirs.to_array()) {
        let got = line.rsplit(" = ").next().unwrap();
        assert_eq!(got, format!("{want:.3}"), "{line}");
    }
}

#[test]
fn coco_mode_errors_name_the_file() {
    let dir = tmp_dir();
    let bad = dir.join("bad_dt.json");
    std::fs::write(
        &bad,
        r#"[{"image_id": 123456, "category_id": 1, "bbox": [0,0,1,1], "score": 0.5}]"#,
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .arg("--coco-dt")
        .arg(&bad)
        .output()
        .unwrap();
    // A bad input file is a runtime error (exit 1), not a usage error.
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad_dt.json") && err.contains("123456"),
        "{err}"
    );

    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--coco-gt")
        .arg(dir.join("missing.json"))
        .arg("--coco-dt")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.json"));

    // --coco-gt alone is a usage error.
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--coco-gt")
        .arg(fixture("case00_gt.json"))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--coco-dt"));
}

/// MOT mode: `eval --mot-gt --mot-dt --json` writes the issue's keys with motmetrics' and
/// TrackEval's values (the metrics crate's committed fixture, reference to 1e-9), and an
/// output equal to an input is refused.
#[test]
fn mot_mode_writes_the_reference_tracking_metrics() {
    let mot = |name: &str| fixture_in("mot", name);
    // The crowded fixture scored by the binary, its JSON written to `json`.
    let eval_crowded = |json: &Path| {
        Command::new(env!("CARGO_BIN_EXE_eval"))
            .arg("--mot-gt")
            .arg(mot("crowded_gt.txt"))
            .arg("--mot-dt")
            .arg(mot("crowded_dt.txt"))
            .arg("--json")
            .arg(json)
            .output()
            .unwrap()
    };
    let out = tmp_dir().join("mot/crowded.json");
    let o = eval_crowded(&out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("MOTA "));
    let ours: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let theirs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mot("crowded_expected.json")).unwrap())
            .unwrap();
    for key in [
        "mota",
        "motp",
        "idf1",
        "hota",
        "id_switches",
        "num_gt_ids",
        "num_pred_ids",
    ] {
        let (a, b) = (ours[key].as_f64().unwrap(), theirs[key].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-9, "{key}: {a} vs {b}");
    }
    // The output may not be one of the inputs.
    let o = eval_crowded(&mot("crowded_gt.txt"));
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // --mot-gt without --mot-dt is a usage error.
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--mot-gt")
        .arg(mot("crowded_gt.txt"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}
