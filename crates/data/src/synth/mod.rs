//! The synthetic orchard: [`render_scene`] (one scene in memory, for the simulated robot
//! camera) and [`write_dataset`] (a complete ultralytics dataset with depth and 3D truth, the
//! built-in default training data).

mod draw;
mod error;
pub mod render;
mod stages;
pub mod v2;

pub use error::SynthError;
pub use render::{DepthMap, FruitSpec, FruitTruth, Scene, SceneConfig, render_scene};

use crate::config::write_data_yaml;
use crate::imageio::save_rgb;
use crate::label::format_labels;
use crate::rng::derive_seed;
use citrus_core::camera::Intrinsics;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthOptions {
    /// Images to render.
    pub images: usize,
    /// Seed of the whole dataset (scene `i` uses [`scene_seed`]`(seed, i)`).
    pub seed: u64,
    /// Fraction of images in val.txt (the held-out split for mAP).
    pub val_fraction: f64,
    /// Fraction of images in test.txt.
    pub test_fraction: f64,
    /// What the scenes look like.
    pub scene: SceneConfig,
    /// JPEG quality of the images, 0..=100.
    pub jpeg_quality: u8,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            images: 500,
            seed: 0,
            val_fraction: 0.2,
            test_fraction: 0.1,
            scene: SceneConfig::default(),
            jpeg_quality: 92,
        }
    }
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSummary {
    /// The data.yaml written.
    pub yaml: PathBuf,
    /// Images in train.txt.
    pub train: usize,
    /// Images in val.txt.
    pub val: usize,
    /// Images in test.txt.
    pub test: usize,
    /// Fruit rendered, and of those labelled (visible enough).
    pub fruits: usize,
    /// Fruit labelled.
    pub labelled: usize,
}

/// Per-image truth file (`truth/NAME.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthFile {
    /// The image, relative to the dataset folder.
    pub image: String,
    /// The depth map, relative to the dataset folder.
    pub depth: String,
    /// Seed of [`render_scene`] that reproduces this image.
    pub scene_seed: u64,
    /// The camera the scene was rendered through.
    pub intrinsics: Intrinsics,
    /// Every fruit of the scene, labelled or not.
    pub fruits: Vec<FruitTruth>,
}

/// Seed of image `index` of a dataset generated with `seed`.
pub fn scene_seed(seed: u64, index: usize) -> u64 {
    derive_seed(seed, &[index as u64])
}

/// Writes `opts.images` scenes under `out`: `images/*.jpg`, `labels/*.txt` (visible part of
/// each labelled fruit, class 0), `depth/*.png` (16-bit mm), `truth/*.json` (3D centres and
/// radii), `train.txt`/`val.txt`/`test.txt` and `data.yaml` (`names: {0: citrus}`).
/// Scenes render in parallel; the output depends only on the options.
pub fn write_dataset(out: &Path, opts: &SynthOptions) -> Result<SynthSummary, SynthError> {
    let n = opts.images;
    opts.scene
        .validate()
        .map_err(|source| SynthError::Settings {
            what: "scene settings",
            source,
        })?;
    if n == 0 {
        return Err(SynthError::NoImages);
    }
    if !(0.0..=1.0).contains(&opts.val_fraction)
        || !(0.0..=1.0).contains(&opts.test_fraction)
        || opts.val_fraction + opts.test_fraction > 1.0
    {
        return Err(SynthError::Fractions {
            val: opts.val_fraction,
            test: opts.test_fraction,
        });
    }
    for d in ["images", "labels", "depth", "truth"] {
        std::fs::create_dir_all(out.join(d)).map_err(SynthError::create_dir(out.join(d)))?;
    }
    let n_val = (n as f64 * opts.val_fraction).round() as usize;
    let n_test = ((n as f64 * opts.test_fraction).round() as usize).min(n - n_val);
    let n_train = n - n_val - n_test;
    let counts: Vec<(usize, usize)> = (0..n)
        .into_par_iter()
        .map(|i| -> Result<(usize, usize), SynthError> {
            let name = format!("synth_{i:06}");
            let seed = scene_seed(opts.seed, i);
            let scene = render_scene(&opts.scene, seed);
            save_rgb(
                &scene.rgb,
                &out.join(format!("images/{name}.jpg")),
                opts.jpeg_quality,
            )?;
            let depth_path = out.join(format!("depth/{name}.png"));
            scene
                .depth
                .save(&depth_path)
                .map_err(|source| SynthError::Depth {
                    path: depth_path.clone(),
                    source,
                })?;
            let labels = scene.labels();
            let lp = out.join(format!("labels/{name}.txt"));
            std::fs::write(&lp, format_labels(&labels)).map_err(SynthError::write(lp.clone()))?;
            let truth = TruthFile {
                image: format!("images/{name}.jpg"),
                depth: format!("depth/{name}.png"),
                scene_seed: seed,
                intrinsics: scene.intrinsics,
                fruits: scene.fruits.clone(),
            };
            let tp = out.join(format!("truth/{name}.json"));
            std::fs::write(&tp, serde_json::to_string_pretty(&truth)?)
                .map_err(SynthError::write(tp.clone()))?;
            Ok((scene.fruits.len(), labels.len()))
        })
        .collect::<Result<_, SynthError>>()?;
    let list = |r: std::ops::Range<usize>| {
        r.map(|i| format!("images/synth_{i:06}.jpg\n"))
            .collect::<String>()
    };
    for (file, r) in [
        ("train.txt", 0..n_train),
        ("val.txt", n_train..n_train + n_val),
        ("test.txt", n_train + n_val..n),
    ] {
        std::fs::write(out.join(file), list(r)).map_err(SynthError::write(out.join(file)))?;
    }
    let yaml = out.join("data.yaml");
    let comment = format!(
        "Synthetic citrus orchard, {n} images, seed {} (citrus-data synth).\nDepth maps (16-bit PNG, mm) in depth/, 3D fruit truth (camera frame, mm) in truth/.",
        opts.seed
    );
    write_data_yaml(
        &yaml,
        &[
            ("train", "train.txt"),
            ("val", "val.txt"),
            ("test", "test.txt"),
        ],
        &["citrus".to_string()],
        &comment,
    )?;
    Ok(SynthSummary {
        yaml,
        train: n_train,
        val: n_val,
        test: n - n_train - n_val,
        fruits: counts.iter().map(|c| c.0).sum(),
        labelled: counts.iter().map(|c| c.1).sum(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DataConfig;
    use crate::dataset::{CacheMode, LoadOptions};

    #[test]
    fn written_dataset_loads_with_our_loader_and_is_deterministic() {
        let d = crate::testutil::tmpdir("synth");
        let opts = SynthOptions {
            images: 10,
            seed: 7,
            ..Default::default()
        };
        let s = write_dataset(&d.join("a"), &opts).unwrap();
        assert_eq!((s.train, s.val, s.test), (7, 2, 1));
        assert!(s.labelled > 10 && s.labelled <= s.fruits, "{s:?}");
        let cfg = DataConfig::from_yaml(&s.yaml).unwrap();
        assert_eq!(cfg.class_names, vec!["citrus"]);
        let lo = LoadOptions {
            cache: CacheMode::Off,
            full_decode: true,
            ..Default::default()
        };
        let mut boxes = 0;
        for split in ["train", "val", "test"] {
            let (ds, r) = cfg.split_with(split, &lo).unwrap();
            assert!(r.is_clean() && r.issues.is_empty(), "{r}");
            boxes += ds.num_boxes();
            for smp in &ds.samples {
                assert_eq!((smp.width, smp.height), (640, 480));
                for l in &smp.labels {
                    // 8 px at least, about 20-130 px at 0.4-1.5 m.
                    assert!(
                        l.w * 640.0 >= 7.9 && l.h * 480.0 >= 7.9 && l.w * 640.0 < 140.0,
                        "{l:?}"
                    );
                }
            }
        }
        assert_eq!(boxes, s.labelled);
        // Truth and depth files parse and agree with the labels.
        let t: TruthFile = serde_json::from_str(
            &std::fs::read_to_string(d.join("a/truth/synth_000000.json")).unwrap(),
        )
        .unwrap();
        let depth = image::open(d.join("a").join(&t.depth)).unwrap();
        assert!(matches!(depth, image::DynamicImage::ImageLuma16(_)));
        let scene = render_scene(&opts.scene, t.scene_seed);
        assert_eq!(scene.fruits, t.fruits);
        // Same options, same bytes.
        write_dataset(&d.join("b"), &opts).unwrap();
        for f in [
            "images/synth_000003.jpg",
            "labels/synth_000003.txt",
            "depth/synth_000003.png",
            "truth/synth_000003.json",
            "val.txt",
        ] {
            assert_eq!(
                std::fs::read(d.join("a").join(f)).unwrap(),
                std::fs::read(d.join("b").join(f)).unwrap(),
                "{f}"
            );
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn refusals_name_the_settings_and_keep_the_cause() {
        let d = crate::testutil::tmpdir("synth-refused");
        let mut opts = SynthOptions {
            images: 0,
            ..Default::default()
        };
        let e = write_dataset(&d, &opts).unwrap_err();
        assert_eq!(
            e.to_string(),
            "images = 0: a dataset needs at least one image"
        );
        opts.images = 1;
        opts.val_fraction = 0.8;
        opts.test_fraction = 0.3;
        let e = write_dataset(&d, &opts).unwrap_err();
        assert_eq!(
            e.to_string(),
            "val fraction 0.8 and test fraction 0.3 must be in [0, 1] and sum to at most 1"
        );
        opts.scene.fruit_count = (5, 2);
        let e = write_dataset(&d, &opts).unwrap_err();
        assert_eq!(e.to_string(), "scene settings");
        let cause = std::error::Error::source(&e).expect("the bound that failed");
        assert!(cause.is::<citrus_core::BoundsError>(), "{cause}");
        // A file where a folder must go: the OS error follows the path.
        std::fs::write(d.join("images"), b"").unwrap();
        let e = write_dataset(&d, &SynthOptions::default()).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("cannot create {}", d.join("images").display())
        );
        assert!(std::error::Error::source(&e).is_some());
        let _ = std::fs::remove_dir_all(&d);
    }
}
