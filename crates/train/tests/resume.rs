//! `--resume` continues an interrupted run to the same result: a tiny run trained straight
//! through and the same run stopped after its first epoch, then resumed, end with identical
//! weights and identical per-epoch losses and metrics.

use std::path::{Path, PathBuf};

use citrus_train::config::RunConfig;
use citrus_train::trainer::{TrainOptions, train};

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-resume-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config(yaml: &Path) -> RunConfig {
    let text = format!(
        r#"
[model]
name = "tiny"
family = "ac-yolo"
num_classes = 1
width = 0.125
depth = 0.33
act = "mish"
backbone_act = "mish"
levels = [2, 3, 4]
anchors = [[[4.0, 4.0], [6.0, 6.0], [8.0, 8.0]], [[10.0, 10.0], [12.0, 12.0], [16.0, 16.0]], [[20.0, 20.0], [26.0, 26.0], [32.0, 32.0]]]

[train]
name = "r"
data = "{}"
imgsz = 64
epochs = 3
batch = 4
nbs = 8
lr0 = 0.01
warmup_epochs = 0.0
close_mosaic = 1
cache_images = false
seed = 3

[augment]
mosaic = 1.0
"#,
        yaml.display()
    );
    let cfg: RunConfig = toml::from_str(&text).unwrap();
    cfg.validate().unwrap();
    cfg
}

/// The CSV without its timing columns (epoch_s, images_per_s).
fn csv_without_timing(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("results.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            f[..f.len() - 2].join(",")
        })
        .collect()
}

#[test]
fn resumed_run_ends_where_a_straight_run_does() {
    let root = tmp_dir("root");
    let synth = citrus_data::synth::write_dataset(
        &root.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 12,
            seed: 5,
            val_fraction: 0.25,
            test_fraction: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let cfg = config(&synth.yaml);

    let straight_opts = TrainOptions {
        runs_root: root.join("straight"),
        ..Default::default()
    };
    let straight = train(cfg.clone(), None, &straight_opts).unwrap();

    let resumed_opts = TrainOptions {
        runs_root: root.join("resumed"),
        stop_after: Some(1),
        ..Default::default()
    };
    let first = train(cfg, None, &resumed_opts).unwrap();
    assert_eq!(first.epochs_run, 1, "stop_after must stop after one epoch");
    let resume_opts = TrainOptions {
        runs_root: root.join("resumed"),
        ..Default::default()
    };
    let cfg_saved = RunConfig::from_file(first.run_dir.join("config.toml")).unwrap();
    let resumed = train(cfg_saved, Some(&first.run_dir), &resume_opts).unwrap();
    assert_eq!(resumed.epochs_run, 3);

    let (a, b) = (
        csv_without_timing(&straight.run_dir),
        csv_without_timing(&resumed.run_dir),
    );
    assert_eq!(a.len(), 4, "header + 3 epochs: {a:?}");
    assert_eq!(a, b, "per-epoch losses and metrics differ after resuming");
    // Same weights: the same outputs, bit for bit (the files' metadata order may differ).
    let device = burn::prelude::Device::flex();
    let out = |p: &Path| -> Vec<f32> {
        let m = citrus_model::checkpoint::load(p, &device).unwrap();
        let x = burn::prelude::Tensor::<4>::ones([1, 3, 64, 64], &device) * 0.5;
        m.forward(x)
            .into_iter()
            .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap())
            .collect()
    };
    assert!(
        out(&straight.last) == out(&resumed.last),
        "last weights differ after resuming"
    );
    std::fs::remove_dir_all(&root).unwrap();
}
