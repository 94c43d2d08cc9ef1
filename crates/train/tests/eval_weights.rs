//! The `eval` binary's weights mode on a small generated dataset and a tiny random-init
//! checkpoint: whole images and tiled (merged) images both write the full report.

use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_model::{Detector, ModelConfig};
use image::{Rgb, RgbImage};

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-eval-w-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `images/` + `labels/` + `data.yaml` with a test split of three images, one orange
/// square each.
fn dataset(dir: &Path, w: u32, h: u32) -> PathBuf {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    for k in 0..3u32 {
        let (x0, y0, s) = (10 + 20 * k, 15 + 10 * k, 30);
        let img = RgbImage::from_fn(w, h, |x, y| {
            if (x0..x0 + s).contains(&x) && (y0..y0 + s).contains(&y) {
                Rgb([250, 140, 20])
            } else {
                Rgb([30, 90, 40])
            }
        });
        citrus_data::imageio::save_rgb(&img, &dir.join(format!("images/{k}.png")), 90).unwrap();
        let (cx, cy) = (
            (x0 + s / 2) as f32 / w as f32,
            (y0 + s / 2) as f32 / h as f32,
        );
        let row = format!(
            "0 {cx} {cy} {} {}\n",
            s as f32 / w as f32,
            s as f32 / h as f32
        );
        std::fs::write(dir.join(format!("labels/{k}.txt")), row).unwrap();
    }
    let yaml = dir.join("data.yaml");
    std::fs::write(&yaml, "path: .\ntest: images\nnames:\n  0: orange\n").unwrap();
    yaml
}

fn checkpoint(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
    )
    .unwrap();
    let model = Detector::new(&ModelConfig::from_toml(&text).unwrap(), &Default::default());
    let w = dir.join("tiny.safetensors");
    citrus_model::checkpoint::save(&model, &w, &[]).unwrap();
    w
}

#[test]
fn weights_mode_writes_the_report_whole_and_tiled() {
    let d = tmp_dir("report");
    let yaml = dataset(&d.join("ds"), 160, 120);
    let w = checkpoint(&d);
    for (name, tiled) in [("whole", false), ("tiled", true)] {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_eval"));
        cmd.arg("--weights").arg(&w).arg("--data").arg(&yaml);
        cmd.args(["--split", "test", "--imgsz", "64", "--name", name]);
        cmd.arg("--project").arg(d.join("runs"));
        if tiled {
            cmd.args(["--tile", "64", "--overlap", "0.2", "--full-pass"]);
        }
        let o = cmd.output().unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            stdout.contains("mAP50-95") && stdout.contains("parameters"),
            "{stdout}"
        );
        let dir = d.join("runs").join(name);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap())
                .unwrap();
        assert_eq!(v["images"], 3);
        assert_eq!(v["instances"], 3);
        for k in [
            "precision",
            "recall",
            "f1",
            "best_conf",
            "map50",
            "map75",
            "map50_95",
        ] {
            assert!(v[k].is_number(), "{k}");
        }
        for k in ["APs", "APm", "APl", "ARs", "ARm", "ARl"] {
            assert!(v["coco"][k].is_number(), "{k}");
        }
        assert!(v["per_class"][0]["ap50"].is_number());
        // The random-init weights' figures are not known, but how they relate is: one class,
        // so its AP is the mean AP; COCO's AP50/AP are mAP50 and mAP50-95; F1 is P and R's.
        let f = |x: &serde_json::Value| x.as_f64().unwrap();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(f(&v["per_class"][0]["ap50"]), f(&v["map50"])), "{v}");
        assert!(close(f(&v["coco"]["AP50"]).max(0.0), f(&v["map50"])), "{v}");
        assert!(
            close(f(&v["coco"]["AP"]).max(0.0), f(&v["map50_95"])),
            "{v}"
        );
        let (p, r) = (f(&v["precision"]), f(&v["recall"]));
        assert!(
            (f(&v["f1"]) - 2.0 * p * r / (p + r + 1e-16)).abs() < 1e-9,
            "{v}"
        );
        assert!((0.0..=1.0).contains(&f(&v["best_conf"])));
        assert!(v["model"]["params"].as_u64().unwrap() > 1000);
        assert!(v["model"]["weights_mb"].as_f64().unwrap() > 0.0);
        assert!(v["timings_per_image"]["inference_ms"].as_f64().unwrap() > 0.0);
        assert_eq!(v["tiling"].is_null(), !tiled);
        if tiled {
            // 160x120 in tiles of 64 with step 51: x 0, 51, 96; y 0, 51, 56.
            assert_eq!(v["timings_per_image"]["tiles_per_image"], 9.0);
        }
        for f in [
            "metrics.txt",
            "PR_curve.png",
            "F1_curve.png",
            "confusion_matrix.png",
            "contact_sheet.png",
        ] {
            assert!(dir.join(f).exists(), "{f}");
        }
        // The sheet is a real PNG (a random model gives both kinds of misses to show).
        let sheet = citrus_data::imageio::load_rgb(&dir.join("contact_sheet.png")).unwrap();
        assert!(sheet.width() >= 640 && sheet.height() >= 80);
    }
    // A folder of images/ and labels/ without a data.yaml.
    std::fs::remove_file(&yaml).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--weights")
        .arg(&w)
        .arg("--data")
        .arg(d.join("ds"))
        .args(["--imgsz", "64", "--name", "folder"])
        .arg("--project")
        .arg(d.join("runs"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = std::fs::read_to_string(d.join("runs/folder/metrics.json")).unwrap();
    assert!(m.contains("\"class0\""), "{m}");
    let yaml = dataset(&d.join("ds"), 160, 120);
    // Errors name what is wrong.
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--weights")
        .arg(&w)
        .arg("--data")
        .arg(&yaml)
        .args(["--split", "val"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no split `val`"), "{err}");
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--weights")
        .arg(d.join("missing.safetensors"))
        .arg("--data")
        .arg(&yaml)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.safetensors"));
    let _ = std::fs::remove_dir_all(&d);
}

/// mAP after merging, with a detector that is exact on every tile (it reads the fruit's
/// colours): the merged whole-image boxes score mAP 1, the raw tile boxes (duplicates and
/// cut parts) do not.
#[test]
fn merged_tile_boxes_score_full_map_and_raw_tile_boxes_do_not() {
    use citrus_infer::{TileConfig, detect_tiled};
    use citrus_metrics::{Evaluator, GroundTruth};

    let fruits: [[u32; 4]; 4] = [
        [100, 100, 160, 170],
        [610, 200, 680, 260],
        [500, 480, 560, 540],
        [450, 900, 700, 1000],
    ];
    let mut img = RgbImage::new(1400, 1100);
    for (k, f) in fruits.iter().enumerate() {
        for y in f[1]..f[3] {
            for x in f[0]..f[2] {
                img.put_pixel(x, y, Rgb([60 + 40 * k as u8, 200, 100]));
            }
        }
    }
    let mut colour_boxes = |tile: &RgbImage| -> anyhow::Result<Vec<citrus_core::Detection>> {
        let mut boxes = std::collections::BTreeMap::<[u8; 3], [u32; 4]>::new();
        for (x, y, p) in tile.enumerate_pixels() {
            if p.0 != [0, 0, 0] {
                let b = boxes.entry(p.0).or_insert([x, y, x, y]);
                *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
            }
        }
        Ok(boxes
            .values()
            .map(|b| {
                let area = ((b[2] + 1 - b[0]) * (b[3] + 1 - b[1])) as f32;
                citrus_core::Detection {
                    bbox: [
                        b[0] as f32,
                        b[1] as f32,
                        (b[2] + 1) as f32,
                        (b[3] + 1) as f32,
                    ],
                    score: area / (area + 1000.0),
                    class: 0,
                }
            })
            .collect())
    };
    let r = detect_tiled(&mut colour_boxes, &img, &TileConfig::new(640, 0.2)).unwrap();
    let gts: Vec<GroundTruth> = fruits
        .iter()
        .map(|f| GroundTruth {
            bbox: f.map(|v| v as f32),
            class: 0,
        })
        .collect();
    let map = |ds: &[citrus_core::Detection]| {
        let mut ev = Evaluator::new(vec!["orange".into()]);
        ev.add_image(ds, &gts);
        ev.summary()
    };
    let merged = map(&r.detections);
    assert!((merged.map50_95 - 1.0).abs() < 1e-9, "{}", merged.map50_95);
    assert!((merged.precision - 1.0).abs() < 1e-9 && (merged.recall - 1.0).abs() < 1e-9);
    let raw = map(&r.raw);
    assert!(raw.map50_95 < 0.9, "{}", raw.map50_95);
}
