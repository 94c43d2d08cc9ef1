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
    // Arm straight up: flange X along base X, flange Z (the approach) along base -Y, so the
    // rotation is RotX(90 deg) and roll/pitch/yaw (pi/2, 0, 0).
    let rows: Vec<[f64; 3]> = v["rotation"].as_array().unwrap().iter().map(vec3).collect();
    let expect = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];
    for (r, e) in rows.iter().zip(expect) {
        for (a, b) in r.iter().zip(e) {
            assert!((a - b).abs() < 1e-12, "{rows:?}");
        }
    }
    let rpy = vec3(&v["rpy"]);
    for (a, b) in rpy.iter().zip([std::f64::consts::FRAC_PI_2, 0.0, 0.0]) {
        assert!((a - b).abs() < 1e-12, "{rpy:?}");
    }
    assert_eq!(
        v["joints"],
        serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    );
    assert_eq!(v["within_limits"], true);
    // Past the datasheet's +-3.04 rad: still the pose, flagged with the joint and limit.
    let (ok, v, _) = deploy(&["fk", "--joints", "0", "0", "3.1", "0", "0", "0"]);
    assert!(ok);
    assert_eq!(v["within_limits"], false);
    assert_eq!(
        v["limit_violation"],
        "joint J3 = 3.1000 rad outside [-3.040, 3.040]"
    );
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
    assert!(
        err.contains("not reachable") && err.contains("(1.500, 0.000, 0.500) m"),
        "{err}"
    );
    let (ok, _, err) = deploy(&["fk", "--joints", "0", "0"]);
    assert!(!ok && err.contains("--joints"), "{err}");
}

#[cfg(feature = "detector")]
#[test]
fn simulate_with_missing_weights_names_the_file() {
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["simulate", "--weights", "missing-w.safetensors"])
        .output()
        .unwrap();
    // A file that is not there is a runtime error (exit 1), not a usage error.
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("error: cannot read checkpoint missing-w.safetensors"),
        "{err}"
    );
}

#[cfg(not(feature = "detector"))]
#[test]
fn simulate_with_weights_needs_the_detector_feature() {
    let out = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["simulate", "--weights", "w.safetensors"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--weights w.safetensors") && err.contains("`detector` feature"),
        "{err}"
    );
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
    let methods: Vec<&str> = r.iter().map(|x| x["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["tsai_lenz", "park_martin"]);
    for x in r {
        // 15 poses with 0.05 deg / 0.5 mm noise: both solvers land within a tenth of a
        // degree and a few mm, and neither is exact.
        let (rot, trans) = (
            x["rotation_error_deg"].as_f64().unwrap(),
            x["translation_error_mm"].as_f64().unwrap(),
        );
        assert!(rot > 0.0 && rot < 0.1, "{rot}");
        assert!(trans > 0.0 && trans < 3.0, "{trans}");
    }
    assert_eq!(v["synthetic"]["poses"], 15);
    assert_eq!(v["synthetic"]["mode"], "eye_to_hand");
    // The session's true mount: 0.85 m up, looking forward.
    let p = vec3(&v["truth"]["position"]);
    for (a, b) in p.iter().zip([-0.15, 0.02, 0.85]) {
        assert!((a - b).abs() < 1e-12, "{p:?}");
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
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // Seed 3 is pinned: the simulator is deterministic, and a change to any of its numbers
    // (scenes, error model, localization, IK, ordering) shows here.
    assert_eq!(v["seed"], 3);
    assert_eq!(v["scenes"], 4);
    assert_eq!(v["n_fruits"], 15);
    assert_eq!(
        v["outcomes"],
        serde_json::json!({"dropped": 1, "grasp_failed": 2, "not_detected": 0, "picked": 11,
            "unlocalizable": 0, "unreachable": 1})
    );
    assert_eq!(v["attempts"], 18);
    assert_eq!(v["false_positives"], 5);
    let fruits = v["fruits"].as_array().unwrap();
    assert_eq!(fruits.len(), 15);
    // The rates and counts are consistent with the per-fruit records.
    let count = |f: &dyn Fn(&serde_json::Value) -> bool| fruits.iter().filter(|x| f(x)).count();
    let picked = count(&|x| x["outcome"] == "picked");
    let positioned = count(&|x| x["positioned"] == true);
    let localized = count(&|x| x.get("estimated_centre_mm").is_some());
    assert_eq!(picked, 11);
    assert_eq!(positioned, 13);
    assert_eq!(v["picking_success_rate"].as_f64(), Some(11.0 / 15.0));
    assert_eq!(v["positioning_success_rate"].as_f64(), Some(13.0 / 15.0));
    assert_eq!(v["localization"]["localized"], localized);
    assert_eq!(localized, 15);
    assert!(
        fruits
            .iter()
            .all(|x| x["outcome"] != "picked" || x["positioned"] == true)
    );
    // The summary prints these same figures beside the paper's.
    assert!(
        text.contains("picking success                   73.33%      82.40%"),
        "{text}"
    );
    assert!(
        text.contains("positioning success               86.67%      87.15%"),
        "{text}"
    );
    for a in ["x", "y", "z"] {
        let mae = v["localization"]["mae_mm"][a].as_f64().unwrap();
        let mape = v["localization"]["mape_pct"][a].as_f64().unwrap();
        assert!(
            mae > 0.0 && mae < 20.0 && mape > 0.0 && mape < 5.0,
            "{a}: {mae} {mape}"
        );
        let line = format!("deviation {} (MAPE){:>21.2}%", a.to_uppercase(), mape);
        assert!(text.contains(&line), "{line:?} in {text}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
