//! The `predict` and `deploy simulate --weights` binaries with a tiny random-init checkpoint.

use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_model::{Detector, ModelConfig};
use image::{Rgb, RgbImage};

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
fn predict_writes_json_and_drawings_and_skips_bad_images() {
    let d = tmpdir("predict");
    let w = save_tiny_checkpoint(&d);
    let imgs = d.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    let img = RgbImage::from_fn(120, 90, |x, y| Rgb([(x * 2) as u8, (y * 2) as u8, 80]));
    citrus_data::imageio::save_rgb(&img, &imgs.join("a.png"), 90).unwrap();
    std::fs::write(imgs.join("broken.jpg"), b"not a jpeg").unwrap();
    let out = d.join("out");
    for tiled in [false, true] {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_predict"));
        cmd.args(["--weights"]).arg(&w).arg("--source").arg(&imgs);
        cmd.args([
            "--imgsz", "64", "--conf", "0.01", "--draw", "--names", "orange",
        ]);
        cmd.arg("--save-dir").arg(&out);
        if tiled {
            cmd.args([
                "--tile",
                "64",
                "--overlap",
                "0.2",
                "--merge",
                "nmm",
                "--match",
                "iou",
            ]);
        }
        let o = cmd.output().unwrap();
        let (stdout, stderr) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(o.status.success(), "{stdout}\n{stderr}");
        assert!(
            stderr.contains("skipped") && stderr.contains("broken.jpg"),
            "{stderr}"
        );
        assert!(stdout.contains("1 skipped"), "{stdout}");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("a.json")).unwrap()).unwrap();
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64()),
            (Some(120), Some(90))
        );
        assert_eq!(v["tiles"].as_u64(), Some(if tiled { 6 } else { 1 }));
        for b in v["detections"].as_array().unwrap() {
            assert_eq!(b["name"], "orange");
            let xy: Vec<f64> = b["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert!(
                xy[0] >= 0.0 && xy[2] <= 120.0 && xy[1] >= 0.0 && xy[3] <= 90.0,
                "{xy:?}"
            );
        }
        let drawn = citrus_data::imageio::load_rgb(&out.join("a.png")).unwrap();
        assert_eq!((drawn.width(), drawn.height()), (120, 90));
    }
    // Only bad images: a clear failure.
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .args(["--weights"])
        .arg(&w)
        .arg("--source")
        .arg(imgs.join("broken.jpg"))
        .arg("--save-dir")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("could be read"), "{err}");
    // Wrong names count and a bad merge name are clear errors.
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .args(["--weights"])
        .arg(&w)
        .arg("--source")
        .arg(&imgs)
        .args(["--names", "a,b"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("2 class names"));
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .args([
            "--weights",
            "x",
            "--source",
            "y",
            "--tile",
            "640",
            "--merge",
            "soft",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("greedy-nmm"));
    let _ = std::fs::remove_dir_all(&d);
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
