//! The leave-one-photo-out protocol end to end on three small synthetic "photos": each fold
//! trains on tiles of the other two only (its tile list never names the held-out photo), the
//! held-out photo is evaluated whole, the pooled evaluation covers every photo once, and a
//! second call reuses the finished folds instead of retraining them.

mod common;

use citrus_data::DataConfig;
use citrus_data::tile_cut::TileCut;
use citrus_train::config::RunConfig;
use citrus_train::fewshot::{FewShot, FewShotConfig, Mix, Shots, Unit};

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
        shots: None,
        device: None,
        mix: None,
        augment: false,
        unit: Unit::Image,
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
    assert!(m.folds[0].convention.is_none());
    // Drawn the grower's way (`match_convention`): the start model (here a fold's weights)
    // measures both conventions, and the mix is listed as links under the fold's tiles with
    // labels of their own, the measurement kept in convention.json and the fold's report.
    let mut matched_run = fs.run.clone();
    matched_run.fewshot = Some(FewShotConfig {
        match_convention: true,
        ..FewShotConfig::default()
    });
    let no_start = FewShot {
        run: matched_run.clone(),
        work: root.join("work-convention-nostart"),
        ..mixed.clone()
    };
    assert!(
        no_start
            .run()
            .unwrap_err()
            .to_string()
            .contains("needs [train] pretrained")
    );
    matched_run.train.pretrained = Some(report.folds[0].weights.clone());
    let matched = FewShot {
        run: matched_run,
        work: root.join("work-convention"),
        ..mixed.clone()
    };
    let c = matched.run().unwrap();
    let conv = c.folds[0]
        .convention
        .expect("the fold reports its convention");
    assert!((0.5..=2.0).contains(&conv.scale), "{conv:?}");
    let tiles = std::path::absolute(root.join("work-convention/fold-0/tiles")).unwrap();
    assert!(tiles.join("convention.json").exists());
    let list = std::fs::read_to_string(tiles.join("train.txt")).unwrap();
    let linked: Vec<&str> = list
        .lines()
        .filter(|l| std::path::Path::new(l).is_absolute())
        .collect();
    assert_eq!(linked.len(), 3, "{list}");
    for l in linked {
        assert!(
            l.starts_with(tiles.join("mix/images").to_str().unwrap()),
            "{l}"
        );
        let label = citrus_data::label::label_path_for(std::path::Path::new(l));
        assert!(label.exists(), "{}", label.display());
    }
    assert!(c.markdown().contains("held-out photo"));
    // Holding out a photo that does not exist is an error.
    let bad = FewShot {
        only: vec![5],
        ..fs.clone()
    };
    assert!(bad.run().unwrap_err().to_string().contains("only 3"));

    // K-shot: K = 1 and 2, one draw each. Every draw trains on its K photos only and is
    // scored on all the others; the curve has one point per K.
    let shots = Shots {
        ks: vec![1, 2],
        repeats: 1,
        seed: 3,
    };
    let kshot = FewShot {
        work: root.join("work-kshot"),
        shots: Some(shots.clone()),
        ..fs.clone()
    };
    let splits = kshot.splits().unwrap();
    assert_eq!(splits.len(), 2);
    for s in &splits {
        assert_eq!(s.train.len(), s.shots);
        assert_eq!(s.train.len() + s.held.len(), 3);
        assert!(s.held.iter().all(|h| !s.train.contains(h)));
    }
    let r = kshot.run().unwrap();
    assert_eq!(r.protocol, "k-shot");
    assert_eq!(r.curve.len(), 2);
    assert_eq!((r.curve[0].shots, r.curve[0].draws), (1, 1));
    assert_eq!(
        r.curve[0].pooled.images, 2,
        "K = 1 scores the other 2 photos"
    );
    assert_eq!(r.curve[1].pooled.images, 1);
    assert_eq!(
        r.pooled.images, 3,
        "pooled over every held-out photo of every draw"
    );
    assert_eq!(r.curve[0].map50.mean, r.folds[0].summary.map50);
    assert_eq!(r.curve[0].map50.std, 0.0, "one draw has no spread");
    for (f, s) in r.folds.iter().zip(&splits) {
        let list =
            std::fs::read_to_string(root.join(format!("work-kshot/{}/tiles/train.txt", s.name)))
                .unwrap();
        for held in &f.held_out {
            let stem = held.rsplit_once('.').map_or(held.as_str(), |(a, _)| a);
            assert!(
                !list.contains(&format!("{stem}_s")),
                "{} trained on {held}",
                s.name
            );
        }
        assert_eq!(f.trained_on.len(), f.shots);
    }
    assert!(r.markdown().contains("Learning curve"), "{}", r.markdown());
    // fruit_px: a run's tiles follow its own photos' median fruit.
    let hint = fs.run.train.tiling.unwrap();
    let (cut, same, median) = fs.split_tiling(&[0, 1], &hint);
    assert_eq!(
        (cut.sides.clone(), same, median),
        (fs.cut.sides.clone(), hint, None)
    );
    let mut sized = fs.clone();
    sized.run.fewshot = Some(FewShotConfig {
        fruit_px: Some(4.0),
        ..Default::default()
    });
    let mut sides: Vec<f64> = [0usize, 1]
        .iter()
        .flat_map(|&i| {
            let s = &photos.samples[i];
            s.labels.iter().map(move |l| {
                ((l.w * s.width as f32) as f64 * (l.h * s.height as f32) as f64).sqrt()
            })
        })
        .collect();
    sides.sort_by(f64::total_cmp);
    let m = sides[sides.len() / 2];
    let (cut, h, median) = sized.split_tiling(&[0, 1], &hint);
    assert!((median.unwrap() - m).abs() < 1e-3 * m, "{median:?} vs {m}");
    let tile = (((m * 64.0 / 4.0) / 32.0).round() * 32.0).max(64.0);
    assert_eq!(h.tile as f64, tile);
    assert_eq!(
        (h.overlap, h.full_pass, h.scales),
        (hint.overlap, hint.full_pass, hint.scales)
    );
    assert_eq!(*cut.sides.last().unwrap() as f64, tile);
    assert_eq!(cut.out_size, 64);
    // Crops of one parent photo (`a_0`, `a_1`) are one unit: held out and trained together.
    let mut crops = fs.clone();
    crops.unit = Unit::Parent;
    for (s, name) in crops
        .photos
        .samples
        .iter_mut()
        .zip(["a_0.jpg", "b_0.jpg", "a_1.jpg"])
    {
        s.image = s.image.with_file_name(name);
    }
    let units = crops.units();
    assert_eq!(
        units,
        [("a".to_string(), vec![0, 2]), ("b".to_string(), vec![1])]
    );
    let loo = crops.splits().unwrap();
    assert_eq!(loo.len(), 2);
    assert_eq!(
        (loo[0].held.clone(), loo[0].train.clone()),
        (vec![0, 2], vec![1])
    );
    assert_eq!(
        (loo[0].held_units.clone(), loo[0].shots),
        (vec!["a".to_string()], 1)
    );
    let k1 = FewShot {
        shots: Some(Shots {
            ks: vec![1],
            ..shots.clone()
        }),
        ..crops.clone()
    };
    for s in k1.splits().unwrap() {
        assert_eq!(s.train.len() + s.held.len(), 3);
        assert_eq!(s.train_units.len(), 1);
    }

    // Draws are a function of (seed, K, draw) alone; K out of 1..photos is refused.
    assert_eq!(shots.draw(3, 2, 0), shots.draw(3, 2, 0));
    for ks in [vec![0], vec![3]] {
        let bad = FewShot {
            shots: Some(Shots {
                ks,
                ..shots.clone()
            }),
            ..fs.clone()
        };
        assert!(
            bad.splits()
                .unwrap_err()
                .to_string()
                .contains("K must be 1..2")
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// The draws cover the photos: over many draws of K of n, every photo is drawn, each draw
/// has K distinct sorted photos, and another seed gives another sequence.
#[test]
fn kshot_draws_are_seeded_distinct_and_cover_the_photos() {
    let s = Shots {
        ks: vec![3],
        repeats: 1,
        seed: 0,
    };
    let mut seen = [0usize; 10];
    for r in 0..50 {
        let d = s.draw(10, 3, r);
        assert_eq!(d.len(), 3);
        assert!(d.windows(2).all(|w| w[0] < w[1]), "{d:?}");
        for i in d {
            seen[i] += 1;
        }
    }
    assert!(seen.iter().all(|&c| c > 0), "{seen:?}");
    let other = Shots {
        seed: 1,
        ..s.clone()
    };
    assert!((0..10).any(|r| other.draw(10, 3, r) != s.draw(10, 3, r)));
}
