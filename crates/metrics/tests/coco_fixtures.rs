//! Our COCO evaluation against pycocotools' `COCOeval.summarize()` on the cases
//! in tests/fixtures/coco (made by tests/pycocotools/make_fixtures.py; this test
//! needs no Python).

use std::path::{Path, PathBuf};

use citrus_metrics::coco::STAT_KEYS;
use citrus_metrics::coco_json::evaluate_files;
use citrus_metrics::{CocoParams, CocoStats};

fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/coco")
}

fn cases() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(fixtures_dir())
        .expect("fixtures/coco exists")
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_suffix("_expected.json").map(str::to_string)
        })
        .collect();
    names.sort();
    names
}

#[test]
fn matches_pycocotools_on_every_fixture() {
    let cases = cases();
    assert!(
        cases.len() >= 20,
        "expected >= 20 fixtures, found {}",
        cases.len()
    );
    let dir = fixtures_dir();
    let mut max_diff = 0.0f64;
    let mut failures = Vec::new();
    for case in &cases {
        let expected: CocoStats = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{case}_expected.json"))).unwrap(),
        )
        .unwrap();
        let ev = evaluate_files(
            &dir.join(format!("{case}_gt.json")),
            &dir.join(format!("{case}_dt.json")),
        )
        .unwrap_or_else(|e| panic!("{case}: {e}"));
        for ((key, ours), theirs) in STAT_KEYS
            .iter()
            .zip(ev.stats.to_array())
            .zip(expected.to_array())
        {
            let d = (ours - theirs).abs();
            max_diff = max_diff.max(d);
            if d > 1e-12 {
                failures.push(format!("{case} {key}: ours {ours} pycocotools {theirs}"));
            }
        }
    }
    println!(
        "{} fixtures, max |ours - pycocotools| = {max_diff:e}",
        cases.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The fixtures exercise what they claim to (so the comparison above is not
/// vacuous): -1 values, crowd annotations, >100 detections in an image, ties.
#[test]
fn fixtures_cover_the_special_cases() {
    let dir = fixtures_dir();
    let (mut minus_one, mut crowd, mut over_100, mut ties) = (false, false, false, false);
    for case in cases() {
        let text = std::fs::read_to_string(dir.join(format!("{case}_expected.json"))).unwrap();
        let s: CocoStats = serde_json::from_str(&text).unwrap();
        minus_one |= s.to_array().contains(&-1.0);
        let gt: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{case}_gt.json"))).unwrap(),
        )
        .unwrap();
        crowd |= gt["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["iscrowd"] == 1);
        let dt: Vec<serde_json::Value> = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{case}_dt.json"))).unwrap(),
        )
        .unwrap();
        let mut per_image = std::collections::HashMap::new();
        let mut scores = std::collections::HashSet::new();
        for d in &dt {
            *per_image
                .entry(d["image_id"].as_i64().unwrap())
                .or_insert(0) += 1;
            ties |= !scores.insert(d["score"].to_string());
        }
        over_100 |= per_image.values().any(|&n| n > 100);
    }
    assert!(minus_one && crowd && over_100 && ties);
    // The table prints like pycocotools.
    let t = CocoStats::from_array([0.5; 12]).table(&CocoParams::default());
    assert_eq!(t.lines().count(), 12);
}
