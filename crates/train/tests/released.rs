//! Released weights keep their figures: every file in `checkpoints/` is evaluated by the `eval`
//! binary on the data its row of `checkpoints/README.md` names, and must score the figures that
//! row records (to [`TOL`]); every file carries its training size and class names.
//!
//! Data: `synth` regenerates the test split of the built-in synthetic orchard from the synth
//! settings of `configs/default.toml` (only the test images: each scene depends only on the
//! seed and its index); `shared:NAME` reads `../shared/datasets/NAME` (a copy with the photos
//! of [`TURN`] turned) and skips, saying so, where that is absent. Checkpoints that record a
//! tiling are evaluated with it (`--tile auto`), as whole photos.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use citrus_data::synth::{SceneConfig, SynthOptions, render_scene, scene_seed, write_dataset};
use citrus_train::config::RunConfig;
use rayon::prelude::*;

/// Largest accepted |measured - recorded| of a figure (the README records 4 decimals).
const TOL: f64 = 0.002;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-released-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One row of the README's "Figures the tests check" table.
#[derive(Debug)]
struct Row {
    file: String,
    data: String,
    split: String,
    images: u64,
    imgsz: u32,
    /// metrics.json key -> recorded value.
    figures: BTreeMap<String, f64>,
}

/// The table's columns after `file | data | split | images | imgsz`: metrics.json keys.
const FIGURES: [&str; 4] = ["precision", "recall", "map50", "map50_95"];

fn rows() -> Vec<Row> {
    let text = std::fs::read_to_string(repo().join("checkpoints/README.md")).unwrap();
    let table = text
        .split("## Figures the tests check")
        .nth(1)
        .expect("checkpoints/README.md has a `## Figures the tests check` section");
    table
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let c: Vec<&str> = l.trim_matches('|').split('|').map(|c| c.trim()).collect();
            assert_eq!(c.len(), 5 + FIGURES.len(), "bad row: {l}");
            Row {
                file: c[0].trim_matches('`').to_string(),
                data: c[1].trim_matches('`').to_string(),
                split: c[2].to_string(),
                images: c[3].parse().unwrap(),
                imgsz: c[4].parse().unwrap(),
                figures: FIGURES
                    .iter()
                    .zip(&c[5..])
                    .map(|(k, v)| (k.to_string(), v.parse().unwrap()))
                    .collect(),
            }
        })
        .collect()
}

/// The released files, sorted.
fn released() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(repo().join("checkpoints"))
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".safetensors"))
        .collect();
    v.sort();
    v
}

/// Writes images `range` of the synthetic dataset `opts` exactly as `write_dataset` does
/// (image and label files only; checked by `subset_writer_matches_write_dataset`) and lists
/// them in `list`.
fn write_subset(out: &Path, opts: &SynthOptions, range: std::ops::Range<usize>, list: &str) {
    std::fs::create_dir_all(out.join("images")).unwrap();
    std::fs::create_dir_all(out.join("labels")).unwrap();
    // Scenes render in parallel, as in `write_dataset`; each depends only on seed and index.
    range.clone().into_par_iter().for_each(|i| {
        let name = format!("synth_{i:06}");
        let scene = render_scene(&opts.scene, scene_seed(opts.seed, i));
        citrus_data::imageio::save_rgb(
            &scene.rgb,
            &out.join(format!("images/{name}.jpg")),
            opts.jpeg_quality,
        )
        .unwrap();
        std::fs::write(
            out.join(format!("labels/{name}.txt")),
            citrus_data::label::format_labels(&scene.labels()),
        )
        .unwrap();
    });
    let names: String = range
        .map(|i| format!("images/synth_{i:06}.jpg\n"))
        .collect();
    std::fs::write(out.join(list), names).unwrap();
}

/// `write_dataset`'s split sizes: (train, val, test).
fn split_sizes(opts: &SynthOptions) -> (usize, usize, usize) {
    let n = opts.images;
    let n_val = (n as f64 * opts.val_fraction).round() as usize;
    let n_test = ((n as f64 * opts.test_fraction).round() as usize).min(n - n_val);
    (n - n_val - n_test, n_val, n_test)
}

/// The default job's synth settings.
fn default_synth() -> SynthOptions {
    let cfg = RunConfig::from_file(repo().join("configs/default.toml")).unwrap();
    let s = &cfg.train.synth;
    SynthOptions {
        images: s.images,
        seed: s.seed,
        val_fraction: s.val_fraction,
        test_fraction: s.test_fraction,
        scene: SceneConfig::default(),
        ..Default::default()
    }
}

/// The regenerated split `split` of the default job's synthetic orchard: its data.yaml.
fn synth_split(dir: &Path, split: &str) -> PathBuf {
    let opts = default_synth();
    let (train, val, test) = split_sizes(&opts);
    let range = match split {
        "train" => 0..train,
        "val" => train..train + val,
        "test" => train + val..train + val + test,
        _ => panic!("no split {split}"),
    };
    write_subset(dir, &opts, range, &format!("{split}.txt"));
    let yaml = dir.join("data.yaml");
    std::fs::write(
        &yaml,
        format!("path: .\n{split}: {split}.txt\nnames:\n  0: citrus\n"),
    )
    .unwrap();
    yaml
}

#[test]
fn subset_writer_matches_write_dataset() {
    let d = tmp_dir("subset");
    let opts = SynthOptions {
        images: 7,
        seed: default_synth().seed,
        val_fraction: 0.15,
        test_fraction: 0.3,
        ..Default::default()
    };
    let s = write_dataset(&d.join("full"), &opts).unwrap();
    assert_eq!(split_sizes(&opts), (s.train, s.val, s.test));
    let (train, val, _) = split_sizes(&opts);
    write_subset(&d.join("part"), &opts, train + val..opts.images, "test.txt");
    let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert_eq!(read(d.join("full/test.txt")), read(d.join("part/test.txt")));
    for i in train + val..opts.images {
        for f in [
            format!("images/synth_{i:06}.jpg"),
            format!("labels/synth_{i:06}.txt"),
        ] {
            assert!(
                read(d.join("full").join(&f)) == read(d.join("part").join(&f)),
                "{f}"
            );
        }
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn every_released_file_has_a_row_and_its_metadata() {
    let rows = rows();
    let files = released();
    assert!(!files.is_empty());
    let mut listed: Vec<String> = rows.iter().map(|r| r.file.clone()).collect();
    listed.sort();
    assert_eq!(
        listed, files,
        "checkpoints/README.md must give figures for each file"
    );
    for r in &rows {
        let meta =
            citrus_model::checkpoint::read_metadata(&repo().join("checkpoints").join(&r.file))
                .unwrap();
        let imgsz: u32 = meta
            .get(citrus_model::checkpoint::IMGSZ_KEY)
            .unwrap_or_else(|| panic!("{}: no training size in its metadata", r.file))
            .parse()
            .unwrap();
        assert_eq!(imgsz, r.imgsz, "{}: trained size vs the README's", r.file);
        let names: Vec<String> = serde_json::from_str(
            meta.get(citrus_model::checkpoint::NAMES_KEY)
                .unwrap_or_else(|| panic!("{}: no class names in its metadata", r.file)),
        )
        .unwrap();
        match r.data.strip_prefix("shared:").map(shared_yaml) {
            None => assert_eq!(names, ["citrus"], "{}", r.file),
            Some(yaml) if yaml.is_file() => {
                let data = citrus_data::DataConfig::from_yaml(&yaml).unwrap();
                assert_eq!(names, data.class_names, "{}: vs {}", r.file, yaml.display());
            }
            // Without the dataset only their presence can be checked.
            Some(_) => assert!(!names.is_empty(), "{}: no class names", r.file),
        }
    }
}

/// `../shared/datasets/NAME/data.yaml`.
fn shared_yaml(name: &str) -> PathBuf {
    repo()
        .join("../shared/datasets")
        .join(name)
        .join("data.yaml")
}

/// Shared datasets whose photos must be turned before their labels fit, and which: the
/// OrangeFruitNet samples (`benches/citrus/README.md`, `dataset turn`).
const TURN: &[(&str, &[&str])] = &[(
    "orangefruitnet-samples",
    &["IMG_20230123_112244", "IMG_20230123_113132"],
)];

/// Evaluates `weights` on split `split` of `yaml` at `imgsz` with the `eval` binary's
/// defaults (as a user would; `--tile auto` where the checkpoint records a tiling) and returns
/// its metrics.json.
fn eval(weights: &Path, yaml: &Path, split: &str, imgsz: u32, out: &Path) -> serde_json::Value {
    let tiled = citrus_model::checkpoint::tiling_hint(weights)
        .unwrap()
        .is_some();
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .args(if tiled { &["--tile", "auto"][..] } else { &[] })
        .arg("--weights")
        .arg(weights)
        .arg("--data")
        .arg(yaml)
        .args([
            "--split",
            split,
            "--imgsz",
            &imgsz.to_string(),
            "--name",
            "r",
        ])
        .arg("--project")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out.join("r/metrics.json")).unwrap()).unwrap()
}

fn check_row(r: &Row) {
    let d = tmp_dir(&r.file);
    let yaml = if r.data == "synth" {
        synth_split(&d.join("data"), &r.split)
    } else if let Some(name) = r.data.strip_prefix("shared:") {
        let yaml = shared_yaml(name);
        if !yaml.is_file() {
            citrus_core::skip_test(
                &format!("released::{}", r.file),
                &format!("{} is not present", yaml.display()),
            );
            return;
        }
        match TURN.iter().find(|(n, _)| *n == name) {
            Some((_, photos)) => {
                let photos: Vec<String> = photos.iter().map(|p| p.to_string()).collect();
                let copy = d.join("turned");
                citrus_data::turn::turned_copy(yaml.parent().unwrap(), &copy, &photos).unwrap();
                copy.join("data.yaml")
            }
            None => yaml,
        }
    } else {
        panic!("{}: unknown data `{}`", r.file, r.data);
    };
    let weights = repo().join("checkpoints").join(&r.file);
    let t = std::time::Instant::now();
    let m = eval(&weights, &yaml, &r.split, r.imgsz, &d.join("eval"));
    let got: BTreeMap<&str, f64> = FIGURES
        .iter()
        .map(|&k| (k, m[k].as_f64().unwrap()))
        .collect();
    eprintln!(
        "released {}: {} images in {:.1} s: {got:?}",
        r.file,
        m["images"],
        t.elapsed().as_secs_f64()
    );
    assert_eq!(m["images"].as_u64(), Some(r.images), "{}", r.file);
    for (k, want) in &r.figures {
        let v = got[k.as_str()];
        assert!(
            (v - want).abs() <= TOL,
            "{}: {k} {v:.4}, README says {want} (all: {got:?})",
            r.file
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn synthetic_orchard_weights_keep_their_figures() {
    let rows: Vec<Row> = rows().into_iter().filter(|r| r.data == "synth").collect();
    assert!(!rows.is_empty());
    rows.iter().for_each(check_row);
}

#[test]
fn shared_dataset_weights_keep_their_figures() {
    let rows: Vec<Row> = rows().into_iter().filter(|r| r.data != "synth").collect();
    assert!(!rows.is_empty());
    rows.iter().for_each(check_row);
}
