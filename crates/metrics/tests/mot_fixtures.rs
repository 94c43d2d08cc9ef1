//! `citrus_metrics::mot` against motmetrics (CLEAR MOT, ID measures) and TrackEval (HOTA) on
//! the MOT fixtures in tests/fixtures/mot (made by benches/track/make_mot_fixtures.py, the
//! expected values by benches/track/reference.py; this test needs no Python). Every value of
//! every CASE_expected.json, the per-alpha HOTA arrays included, must equal ours to 1e-9,
//! and every metric we report must be in the file.

use std::path::{Path, PathBuf};

use citrus_metrics::mot::{MotSummary, evaluate_files};
use serde_json::Value;

const TOL: f64 = 1e-9;

fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mot")
}

fn cases() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(fixtures_dir())
        .expect("fixtures/mot exists")
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_suffix("_expected.json").map(str::to_string)
        })
        .collect();
    names.sort();
    names
}

/// The fields that may be NaN or infinite (serialized as null), read from the struct.
fn non_finite(s: &MotSummary, key: &str) -> Option<f64> {
    Some(match key {
        "mota" => s.mota,
        "motp" => s.motp,
        "idf1" => s.idf1,
        "idp" => s.idp,
        "idr" => s.idr,
        "precision" => s.precision,
        "recall" => s.recall,
        _ => return None,
    })
}

/// Compares one expected value with ours; returns how many numbers were compared.
fn compare(
    case: &str,
    key: &str,
    want: &Value,
    got: &Value,
    s: &MotSummary,
    failures: &mut Vec<String>,
) -> usize {
    match (want, got) {
        (Value::Array(w), Value::Array(g)) => {
            if w.len() != g.len() {
                failures.push(format!(
                    "{case} {key}: {} values, ours {}",
                    w.len(),
                    g.len()
                ));
                return 0;
            }
            (0..w.len())
                .map(|i| compare(case, &format!("{key}[{i}]"), &w[i], &g[i], s, failures))
                .sum()
        }
        (Value::String(w), _) => {
            let want = match w.as_str() {
                "nan" => f64::NAN,
                "inf" => f64::INFINITY,
                "-inf" => f64::NEG_INFINITY,
                _ => {
                    failures.push(format!("{case} {key}: unexpected string {w:?}"));
                    return 0;
                }
            };
            let ours = non_finite(s, key);
            let same = ours.is_some_and(|o| (o.is_nan() && want.is_nan()) || o == want);
            if !same {
                failures.push(format!("{case} {key}: ours {ours:?}, reference {w}"));
            }
            1
        }
        (Value::Number(w), Value::Number(g)) => {
            let (w, g) = (w.as_f64().unwrap(), g.as_f64().unwrap());
            if (w - g).abs() > TOL {
                failures.push(format!("{case} {key}: ours {g}, reference {w}"));
            }
            1
        }
        _ => {
            failures.push(format!("{case} {key}: ours {got}, reference {want}"));
            0
        }
    }
}

#[test]
fn matches_motmetrics_and_trackeval_on_every_fixture() {
    let cases = cases();
    assert!(
        cases.len() >= 10,
        "expected >= 10 fixtures, found {}",
        cases.len()
    );
    let dir = fixtures_dir();
    let mut failures = Vec::new();
    let mut compared = 0;
    for case in &cases {
        let text = std::fs::read_to_string(dir.join(format!("{case}_expected.json"))).unwrap();
        let Value::Object(mut want) = serde_json::from_str::<Value>(&text).unwrap() else {
            panic!("{case}: expected a JSON object");
        };
        want.remove("_reference");
        let s = evaluate_files(
            &dir.join(format!("{case}_gt.txt")),
            &dir.join(format!("{case}_dt.txt")),
        )
        .unwrap_or_else(|e| panic!("{case}: {e}"));
        let Value::Object(mut got) = serde_json::to_value(&s).unwrap() else {
            unreachable!("MotSummary serializes as an object");
        };
        let Some(Value::Object(want_alpha)) = want.remove("hota_alpha") else {
            panic!("{case}: no hota_alpha");
        };
        let Some(Value::Object(got_alpha)) = got.remove("hota_alpha") else {
            unreachable!("MotSummary has hota_alpha");
        };
        for (w, g, prefix) in [(&want, &got, ""), (&want_alpha, &got_alpha, "hota_alpha.")] {
            for key in g.keys() {
                if !w.contains_key(key) {
                    failures.push(format!("{case} {prefix}{key}: not in the reference"));
                }
            }
            for (key, wv) in w {
                match g.get(key) {
                    None => failures.push(format!("{case} {prefix}{key}: we do not report it")),
                    Some(gv) => compared += compare(case, key, wv, gv, &s, &mut failures),
                }
            }
        }
    }
    println!("{} fixtures, {compared} values compared", cases.len());
    assert!(
        failures.is_empty(),
        "{} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
