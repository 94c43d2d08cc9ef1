//! The `predict` binary with a tiny random-init checkpoint (`deploy simulate --weights` is
//! citrus-deploy's `tests/simulate_weights.rs`).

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

/// Runs `predict` with `args` after `--weights W`; returns (exit code, stderr).
fn predict(w: &Path, args: &[&str]) -> (i32, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .arg("--weights")
        .arg(w)
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Issue 16's hostile sizes and sources through `predict`: each a one-line error with the
/// bound, the right exit code, no panic and no runaway allocation.
#[test]
fn predict_refuses_hostile_sizes_and_sources() {
    let d = tmpdir("hostile");
    let w = save_tiny_checkpoint(&d);
    let img = d.join("a.png");
    citrus_data::imageio::save_rgb(&RgbImage::new(40, 30), &img, 90).unwrap();
    let src = img.to_str().unwrap();
    // Sizes: capacity overflow (exit 101) and OOM aborts (134) before; usage errors now.
    for imgsz in ["4294967280", "1000000", "65536"] {
        let (code, err) = predict(&w, &["--source", src, "--imgsz", imgsz]);
        assert_eq!(code, 2, "--imgsz {imgsz}: {err}");
        assert!(
            err.contains(&format!("imgsz = {imgsz} is outside 1..=8192")),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let (code, err) = predict(&w, &["--source", src, "--imgsz", "100"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("multiple of the model's stride 16"), "{err}");
    let (code, err) = predict(&w, &["--source", src, "--imgsz", "64", "--conf", "NaN"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("conf = NaN is not a finite number"), "{err}");
    let (code, err) = predict(&w, &["--source", src, "--imgsz", "64", "--max-det", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("max_det = 0 is outside 1..=100000"), "{err}");
    let (code, err) = predict(&w, &["--source", src, "--tile", "8"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("tile = 8 is outside 32..=8192"), "{err}");
    // One line, no Debug dump, no backtrace even when asked for.
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .env("RUST_BACKTRACE", "1")
        .arg("--weights")
        .arg(d.join("missing.safetensors"))
        .args(["--source", src])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error: ") && err.contains("missing.safetensors"),
        "{err}"
    );
    assert!(!err.contains("stack backtrace"), "{err}");
    // A `.jpg` that is a link to /dev/zero: refused at once, not read forever.
    #[cfg(unix)]
    {
        let dev = d.join("zero.jpg");
        std::os::unix::fs::symlink("/dev/zero", &dev).unwrap();
        let t0 = std::time::Instant::now();
        let (code, err) = predict(&w, &["--source", dev.to_str().unwrap(), "--imgsz", "64"]);
        assert!(t0.elapsed().as_secs() < 30, "took {:?}", t0.elapsed());
        assert_eq!(code, 1, "{err}");
        assert!(
            err.contains("zero.jpg") && err.contains("regular file"),
            "{err}"
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// `--tile auto` cuts a photo as the checkpoint's `citrus.tiling` says (the report's tile
/// count follows it), and a checkpoint without one is a usage error naming it.
#[test]
fn tile_auto_reads_the_checkpoints_tiling() {
    let d = tmpdir("tile-auto");
    let plain = save_tiny_checkpoint(&d);
    let tiled = d.join("tiled.safetensors");
    let hint = r#"{"tile":64,"overlap":0.0,"full_pass":false}"#;
    citrus_model::checkpoint::save(
        &tiny_model(),
        &tiled,
        &[(citrus_model::checkpoint::TILING_KEY, hint.to_string())],
    )
    .unwrap();
    let img = d.join("wide.png");
    citrus_data::imageio::save_rgb(&RgbImage::new(256, 128), &img, 90).unwrap();
    let src = img.to_str().unwrap();
    let out = d.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_predict"))
        .arg("--weights")
        .arg(&tiled)
        .args([
            "--source",
            src,
            "--imgsz",
            "64",
            "--tile",
            "auto",
            "--save-dir",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    // 256 x 128 in tiles of 64 without overlap: 4 x 2 tiles.
    let json = std::fs::read_to_string(out.join("wide.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["tiles"], 8, "{json}");
    assert_eq!(v["tiling"]["tile"], 64, "{json}");
    let (code, err) = predict(
        &plain,
        &["--source", src, "--imgsz", "64", "--tile", "auto"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("records no tiling") && err.contains("tiny.safetensors"),
        "{err}"
    );
    let (code, err) = predict(&plain, &["--source", src, "--tile", "big"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("neither a tile side in pixels nor `auto`"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// `--save-labels` in every format reads back through `dataset convert`'s readers with the
/// boxes of the JSON `predict` writes beside them.
#[test]
fn save_labels_round_trips_through_every_format() {
    use citrus_data::convert::{ConvertOptions, Format, read_any};
    let d = tmpdir("prelabels");
    let w = save_tiny_checkpoint(&d);
    let imgs = d.join("imgs");
    std::fs::create_dir_all(&imgs).unwrap();
    for (name, k) in [("a.png", 2), ("b.png", 5)] {
        let img = RgbImage::from_fn(120, 90, |x, y| Rgb([(x * k) as u8, (y * 3) as u8, 80]));
        citrus_data::imageio::save_rgb(&img, &imgs.join(name), 90).unwrap();
    }
    let json = d.join("json");
    let base = |out: &Path, format: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_predict"))
            .arg("--weights")
            .arg(&w)
            .arg("--source")
            .arg(&imgs)
            .args(["--imgsz", "64", "--conf", "0.00001", "--max-det", "20"])
            .args(["--names", "orange", "--format", format])
            .arg("--save-dir")
            .arg(&json)
            .arg("--save-labels")
            .arg(out)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(
            o.status.success(),
            "{format}: {stdout}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(stdout.contains("pre-labels"), "{stdout}");
    };
    // The detections as predict's own JSON has them, per image name, less the boxes that
    // clipping made the same as an earlier one (within citrus_data::prelabels::SAME_BOX_PX;
    // pre-labels keep the first).
    let predicted = |stem: &str| -> Vec<[f32; 4]> {
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(json.join(format!("{stem}.json"))).unwrap(),
        )
        .unwrap();
        v["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| {
                let a: Vec<f32> = b["bbox"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap() as f32)
                    .collect();
                [a[0], a[1], a[2], a[3]]
            })
            .fold(Vec::new(), |mut kept: Vec<[f32; 4]>, b| {
                let near = |k: &[f32; 4]| k.iter().zip(&b).all(|(u, v)| (u - v).abs() < 0.5);
                if !kept.iter().any(near) {
                    kept.push(b);
                }
                kept
            })
    };
    let names = Some(vec!["orange".to_string()]);
    let mut total = 0;
    for format in Format::ALL {
        let out = d.join(format!("labels-{format}"));
        base(&out, format.name());
        let (input, opts) = match format {
            Format::Yolo => (out.join("data.yaml"), ConvertOptions::default()),
            Format::Coco => (
                out.join("annotations.json"),
                ConvertOptions {
                    images: Some(imgs.clone()),
                    ..Default::default()
                },
            ),
            Format::Voc => (
                out.clone(),
                ConvertOptions {
                    images: Some(imgs.clone()),
                    names: names.clone(),
                    ..Default::default()
                },
            ),
            Format::Labelme => (
                out.clone(),
                ConvertOptions {
                    names: names.clone(),
                    ..Default::default()
                },
            ),
            Format::Cvat => (
                out.join("annotations.xml"),
                ConvertOptions {
                    images: Some(imgs.clone()),
                    ..Default::default()
                },
            ),
        };
        let splits = read_any(format, &input, &opts).unwrap();
        let (_, ds, report) = &splits[0];
        assert!(report.issues.is_empty(), "{format}: {report}");
        assert_eq!(ds.samples.len(), 2, "{format}");
        for s in &ds.samples {
            let stem = s.image.file_stem().unwrap().to_string_lossy();
            let want = predicted(&stem);
            assert_eq!(s.labels.len(), want.len(), "{format} {stem}");
            total += want.len();
            for (l, b) in s.labels.iter().zip(&want) {
                let got = l.xyxy();
                let scale = [120.0, 90.0, 120.0, 90.0];
                for i in 0..4 {
                    let err = (got[i] * scale[i] - b[i]).abs();
                    assert!(err <= 2e-3, "{format} {stem}: {got:?} vs {b:?}");
                }
            }
        }
    }
    assert!(total > 0, "the random model found nothing to write");
    // labelme files would land on predict's own JSON: refused before any work.
    let (code, err) = predict(
        &w,
        &[
            "--source",
            imgs.to_str().unwrap(),
            "--save-dir",
            json.to_str().unwrap(),
            "--save-labels",
            json.to_str().unwrap(),
            "--format",
            "labelme",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("over the detections"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
