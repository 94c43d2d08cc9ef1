//! The leave-one-photo-out protocol end to end on three small synthetic "photos": each fold
//! trains on tiles of the other two only (its tile list never names the held-out photo), the
//! held-out photo is evaluated whole, the pooled evaluation covers every photo once, and a
//! second call reuses the finished folds instead of retraining them.

mod common;

use citrus_data::DataConfig;
use citrus_data::tile_cut::TileCut;
use citrus_train::config::RunConfig;
use citrus_train::fewshot::{FewShot, Mix};

#[test]
fn every_photo_is_held_out_once_and_never_trained_on() {
    let root = common::tmp_dir("fewshot", "loo");
    let synth = citrus_data::synth::write_dataset(
        &root.join("photos"),
        &citrus_data::synth::SynthOptions {
            images: 3,
            seed: 7,
            val_fraction: 0.0,
            test_fraction: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let (photos, _) = DataConfig::from_yaml(&synth.yaml)
        .unwrap()
        .split("train")
        .unwrap();
    assert_eq!(photos.len(), 3);
    let text = format!(
        r#"{}

[train]
imgsz = 64
epochs = 1
batch = 4
nbs = 4
warmup_epochs = 0.0
close_mosaic = 0
cache_images = false

[train.tiling]
tile = 128
overlap = 0.2
full_pass = true

[augment]
mosaic = 0.0
"#,
        common::TINY_MODEL
    );
    let run: RunConfig = toml::from_str(&text).unwrap();
    run.validate().unwrap();
    let fs = FewShot {
        run,
        photos: photos.clone(),
        cut: TileCut {
            sides: vec![128],
            overlap: 0.0,
            out_size: 64,
            min_visible: 0.4,
            keep_empty: false,
        },
        work: root.join("work"),
        only: vec![],
        device: None,
        mix: None,
        augment: false,
    };
    let report = fs.run().unwrap();
    assert_eq!(report.folds.len(), 3);
    assert_eq!(report.pooled.images, 3, "each photo evaluated once");
    let boxes: usize = photos.samples.iter().map(|s| s.labels.len()).sum();
    assert_eq!(report.pooled.instances, boxes);
    for (k, f) in report.folds.iter().enumerate() {
        let held = photos.samples[k]
            .image
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .to_string();
        let list =
            std::fs::read_to_string(root.join(format!("work/fold-{k}/tiles/train.txt"))).unwrap();
        assert!(!list.is_empty() && f.train_tiles == list.lines().count());
        assert!(
            !list.contains(&format!("{held}_s")),
            "fold {k} trained on its held-out photo {held}"
        );
        assert_eq!(f.summary.images, 1);
        assert!(f.train_seconds > 0.0);
    }
    assert!(report.markdown().contains("pooled (3 photos)"));
    // Finished folds are reused, not retrained.
    let again = fs.run().unwrap();
    assert!(again.folds.iter().all(|f| f.train_seconds == 0.0));
    assert_eq!(again.pooled.map50, report.pooled.map50);
    // A mix lists each tile `tile_repeat` times, then every source's images by absolute path
    // (two sources here, 2 and 1 images); the fold still counts its tiles once.
    let mix = Mix::join(vec![Mix::evenly(&photos, 2, 3), Mix::evenly(&photos, 1, 3)]).unwrap();
    assert_eq!(mix.per_source, [2, 1]);
    assert!(Mix::join(vec![]).is_none());
    let mixed = FewShot {
        work: root.join("work-mix"),
        only: vec![0],
        mix: Some(mix),
        ..fs.clone()
    };
    let m = mixed.run().unwrap();
    let list = std::fs::read_to_string(root.join("work-mix/fold-0/tiles/train.txt")).unwrap();
    let (abs, rel): (Vec<&str>, Vec<&str>) = list
        .lines()
        .partition(|l| std::path::Path::new(l).is_absolute());
    assert_eq!(abs.len(), 3, "{list}");
    assert_eq!(rel.len(), 3 * m.folds[0].train_tiles, "{list}");
    assert_eq!(m.folds[0].train_tiles, report.folds[0].train_tiles);
    // Holding out a photo that does not exist is an error.
    let bad = FewShot {
        only: vec![5],
        ..fs.clone()
    };
    assert!(bad.run().unwrap_err().to_string().contains("only 3"));
    let _ = std::fs::remove_dir_all(&root);
}
