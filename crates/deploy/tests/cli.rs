//! The `deploy` binary's kinematics and error paths, as another tool would call it.

use std::process::Command;

fn deploy(args: &[&str]) -> (bool, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let v = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.success(),
        v,
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [
        a[0].as_f64().unwrap(),
        a[1].as_f64().unwrap(),
        a[2].as_f64().unwrap(),
    ]
}

#[test]
fn fk_at_zero_prints_the_datasheet_flange() {
    let (ok, v, _) = deploy(&["fk", "--joints", "0", "0", "0", "0", "0", "0"]);
    assert!(ok);
    let p = vec3(&v["position"]);
    for (a, b) in p.iter().zip([0.0, -0.2155, 1.0085]) {
        assert!((a - b).abs() < 1e-12, "{p:?}");
    }
    assert_eq!(v["rotation"].as_array().unwrap().len(), 3);
}

#[test]
fn ik_then_fk_round_trips_through_the_cli() {
    let (ok, v, err) = deploy(&[
        "ik",
        "--pose",
        "0.45",
        "-0.12",
        "0.7",
        "0.1",
        "1.4",
        "-0.3",
        "--seed-joints",
        "0",
        "0",
        "1.5",
        "0",
        "1.5",
        "0",
    ]);
    assert!(ok, "{err}");
    let q: Vec<String> = v["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap().to_string())
        .collect();
    let mut args = vec!["fk", "--joints"];
    args.extend(q.iter().map(String::as_str));
    let (ok, f, _) = deploy(&args);
    assert!(ok);
    let p = vec3(&f["position"]);
    for (a, b) in p.iter().zip([0.45, -0.12, 0.7]) {
        assert!((a - b).abs() < 1e-9, "{p:?}");
    }
    let rpy = vec3(&f["rpy"]);
    for (a, b) in rpy.iter().zip([0.1, 1.4, -0.3]) {
        assert!((a - b).abs() < 1e-9, "{rpy:?}");
    }
}

#[test]
fn unreachable_pose_and_weights_are_clear_errors() {
    let (ok, _, err) = deploy(&["ik", "--pose", "1.5", "0", "0.5", "0", "1.57", "0"]);
    assert!(!ok);
    assert!(err.contains("not reachable"), "{err}");
    let (ok, _, err) = deploy(&["simulate", "--weights", "missing-w.safetensors"]);
    assert!(!ok);
    assert!(
        err.contains("cannot open checkpoint missing-w.safetensors"),
        "{err}"
    );
    let (ok, _, err) = deploy(&["fk", "--joints", "0", "0"]);
    assert!(!ok && !err.is_empty());
}

#[test]
fn handeye_synthetic_reports_both_solvers() {
    let (ok, v, err) = deploy(&[
        "handeye",
        "--poses",
        "15",
        "--rot-noise-deg",
        "0.05",
        "--trans-noise-mm",
        "0.5",
    ]);
    assert!(ok, "{err}");
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 2);
    for x in r {
        assert!(x["rotation_error_deg"].as_f64().unwrap() < 0.2);
        assert!(x["translation_error_mm"].as_f64().unwrap() < 3.0);
    }
}

#[test]
fn simulate_writes_the_report() {
    let dir = std::env::temp_dir().join(format!("citrus-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("r.json");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/robot.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args([
            "--robot-config",
            cfg,
            "simulate",
            "--seed",
            "3",
            "--fruits",
            "15",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("87.15%") && text.contains("82.40%"), "{text}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["n_fruits"], 15);
    assert_eq!(v["fruits"].as_array().unwrap().len(), 15);
    let total: u64 = v["outcomes"]
        .as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(total, 15);
    for k in ["positioning_success_rate", "picking_success_rate", "fps"] {
        assert!(v[k].is_number(), "{k}");
    }
    for a in ["x", "y", "z"] {
        assert!(v["localization"]["mae_mm"][a].is_number());
        assert!(v["localization"]["mape_pct"][a].is_number());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
