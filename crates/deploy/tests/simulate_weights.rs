//! `deploy simulate --weights`: the trained-model detector on rendered frames, with a tiny
//! random-init checkpoint (`predict`'s own tests are citrus-infer's `tests/predict_cli.rs`).

use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_model::{Detector, ModelConfig};

fn tiny_model() -> Detector {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap();
    Detector::new(&ModelConfig::from_toml(&text).unwrap(), &Default::default())
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-detect-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn save_tiny_checkpoint(dir: &Path) -> PathBuf {
    let w = dir.join("tiny.safetensors");
    citrus_model::checkpoint::save(&tiny_model(), &w, &[]).unwrap();
    w
}

#[test]
fn simulate_runs_the_trained_model_on_rendered_frames() {
    let d = tmpdir("simulate");
    let w = save_tiny_checkpoint(&d);
    let json = d.join("r.json");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/robot.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args([
            "--robot-config",
            cfg,
            "simulate",
            "--seed",
            "1",
            "--fruits",
            "3",
        ])
        .args(["--max-scenes", "2", "--imgsz", "64", "--weights"])
        .arg(&w)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let text = serde_json::to_string(&v).unwrap();
    assert!(
        text.contains("tiny.safetensors"),
        "the report names the model detector"
    );
    let _ = std::fs::remove_dir_all(&d);
}
