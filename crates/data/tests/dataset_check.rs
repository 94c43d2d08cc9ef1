//! Loading and checking YOLO splits through `data.yaml`: every problem of a sample is
//! reported with its file and line and the rest is kept; the label cache gives the same
//! result and sees edits; the real datasets beside the repo load as they are.

use citrus_data::imageio::save_rgb;
use citrus_data::{CacheMode, DataConfig, LoadOptions};
use image::RgbImage;
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-dscheck-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Real datasets live beside the repo; `None` (with a skip line) when absent.
fn shared_dataset(name: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/datasets")
        .join(name)
        .join("data.yaml");
    if p.is_file() {
        Some(p)
    } else {
        citrus_core::skip_test(name, &format!("real dataset {} not present", p.display()));
        None
    }
}

/// A small dataset with one problem of each kind; returns the yaml path.
fn broken_dataset(d: &Path) -> PathBuf {
    std::fs::create_dir_all(d.join("images")).unwrap();
    std::fs::create_dir_all(d.join("labels")).unwrap();
    let img = RgbImage::from_pixel(64, 64, image::Rgb([10, 200, 30]));
    let rows: &[(&str, Option<&str>)] = &[
        ("ok", Some("0 0.5 0.5 0.2 0.2\n1 0.2 0.2 0.1 0.1\n")),
        ("background", None),
        ("empty", Some("\n")),
        ("fields", Some("0 0.5 0.5 0.2\n")),
        ("nan", Some("0 0.5 x 0.2 0.2\n")),
        ("class", Some("7 0.5 0.5 0.2 0.2\n")),
        ("far", Some("0 1.5 0.5 0.2 0.2\n")),
        ("clip", Some("0 0.95 0.5 0.11 0.2\n")),
        ("zero", Some("0 0.5 0.5 0.0 0.2\n0 0.3 0.3 0.1 0.1\n")),
        ("dup", Some("0 0.5 0.5 0.2 0.2\n0 0.5 0.5 0.2 0.2\n")),
    ];
    let mut list = String::new();
    for (name, label) in rows {
        save_rgb(&img, &d.join(format!("images/{name}.png")), 90).unwrap();
        if let Some(l) = label {
            std::fs::write(d.join(format!("labels/{name}.txt")), l).unwrap();
        }
        list.push_str(&format!("images/{name}.png\n"));
    }
    std::fs::write(d.join("images/corrupt.jpg"), b"\xFF\xD8garbage").unwrap();
    list.push_str("images/corrupt.jpg\nimages/missing.jpg\nimages/ok.png\n");
    std::fs::write(d.join("train.txt"), list).unwrap();
    std::fs::write(
        d.join("data.yaml"),
        "path: .\ntrain: train.txt\nval: images\nnames: [a, b]\n",
    )
    .unwrap();
    d.join("data.yaml")
}

#[test]
fn check_reports_every_problem_and_keeps_the_rest() {
    let d = tmpdir("broken");
    let yaml = broken_dataset(&d);
    let cfg = DataConfig::from_yaml(&yaml).unwrap();
    let opts = LoadOptions {
        cache: CacheMode::Off,
        ..Default::default()
    };
    let (ds, r) = cfg.split_with("train", &opts).unwrap();
    println!("{r}");
    // 10 png + corrupt + missing (duplicate ok.png is not counted again)
    assert_eq!(r.images, 12, "{r}");
    assert_eq!(
        r.skipped, 6,
        "fields, nan, class, far, corrupt, missing: {r}"
    );
    assert_eq!(r.kept, 6);
    assert_eq!(ds.len(), 6);
    assert_eq!(r.backgrounds, 1);
    assert_eq!(r.empty, 1);
    assert_eq!(r.fixed, 3, "clip, zero, dup");
    assert_eq!(r.boxes, 2 + 1 + 1 + 1);
    let text = r.to_string();
    for want in [
        "labels/fields.txt:1: expected 5 fields",
        "labels/nan.txt:1:",
        "labels/class.txt:1: class id 7 out of range",
        "labels/far.txt:1:",
        "labels/clip.txt:1:",
        "labels/zero.txt:1: zero-size",
        "labels/dup.txt:2: duplicate of line 1",
        "images/corrupt.jpg:",
        "train.txt:12: image",
        "train.txt:13: image",
    ] {
        assert!(text.contains(want), "missing {want:?} in\n{text}");
    }
    // The folder split finds the same 11 files (sorted), no list issues.
    let (ds2, r2) = cfg.split_with("val", &opts).unwrap();
    assert_eq!(r2.images, 11);
    assert_eq!(ds2.len(), 6);
    assert!(cfg.split("test").is_err());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn cache_hit_gives_same_result_and_sees_changes() {
    let d = tmpdir("cache");
    let yaml = broken_dataset(&d);
    let cfg = DataConfig::from_yaml(&yaml).unwrap();
    let cache_dir = d.join("cache");
    let opts = LoadOptions {
        cache: CacheMode::Dir(cache_dir.clone()),
        ..Default::default()
    };
    let (ds1, r1) = cfg.split_with("train", &opts).unwrap();
    assert!(!r1.from_cache);
    let (ds2, r2) = cfg.split_with("train", &opts).unwrap();
    assert!(r2.from_cache, "{:?}", r2.notes);
    assert_eq!(ds1, ds2);
    assert_eq!(r1.issues, r2.issues);
    assert_eq!(
        r1.summary().replace(" (from cache)", ""),
        r2.summary().replace(" (from cache)", "")
    );
    // Editing a label file (size changes) invalidates the cache.
    std::fs::write(d.join("labels/fields.txt"), "0 0.5 0.5 0.2 0.2\n").unwrap();
    let (ds3, r3) = cfg.split_with("train", &opts).unwrap();
    assert!(!r3.from_cache);
    assert_eq!(ds3.len(), ds1.len() + 1);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn missing_split_source_is_an_error_naming_it() {
    let d = tmpdir("nosrc");
    std::fs::write(d.join("data.yaml"), "train: nothere.txt\nnames: [a]\n").unwrap();
    let e = DataConfig::from_yaml(d.join("data.yaml"))
        .unwrap()
        .split("train")
        .unwrap_err();
    let msg = format!("{e:#}");
    assert!(
        msg.contains("nothere.txt") && msg.contains("data.yaml"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn applebbch81_loads_as_it_is() {
    let Some(yaml) = shared_dataset("applebbch81") else {
        return;
    };
    let cfg = DataConfig::from_yaml(&yaml).unwrap();
    assert_eq!(cfg.class_names, vec!["apple"]);
    let opts = LoadOptions {
        cache: CacheMode::Off,
        ..Default::default()
    };
    let mut total = 0;
    for (split, n) in [("train", 1284), ("val", 192), ("test", 181)] {
        let (ds, r) = cfg.split_with(split, &opts).unwrap();
        println!("{}", r.summary());
        assert_eq!(r.images, n);
        assert_eq!(r.skipped, 0, "{r}");
        assert!(ds.num_boxes() > ds.len(), "{}", r.summary());
        assert!(ds.samples.iter().all(|s| s.width == 640 && s.height == 640));
        total += ds.len();
    }
    assert_eq!(total, 1657);
}

#[test]
fn orangefruitnet_samples_load() {
    let Some(yaml) = shared_dataset("orangefruitnet-samples") else {
        return;
    };
    let cfg = DataConfig::from_yaml(&yaml).unwrap();
    let (ds, r) = cfg
        .split_with(
            "test",
            &LoadOptions {
                cache: CacheMode::Off,
                full_decode: true,
                ..Default::default()
            },
        )
        .unwrap();
    println!("{r}");
    assert_eq!(ds.len(), 5);
    assert_eq!(ds.num_boxes(), 132);
    assert!(ds.samples.iter().all(|s| s.width == 4032));
}
