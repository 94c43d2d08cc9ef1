//! The default job's numbers are pinned: `configs/default.toml` trained for two epochs on a
//! tiny synthetic orchard at 64 px must write exactly the losses and metrics it wrote when the
//! pin was taken (`fixtures/default_tiny_results.csv`, timing columns left out). A refactor
//! that changes any number in the training path (data order, augmentation, loss, optimizer,
//! EMA, validation) fails here; a deliberate change re-pins with `CITRUS_REPIN=1`.

use std::path::{Path, PathBuf};

use citrus_train::config::RunConfig;
use citrus_train::trainer::{TrainOptions, train};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The CSV without its timing columns (their names end in `_s`).
fn csv_without_timing(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].ends_with("_s"))
        .collect();
    std::iter::once(header)
        .chain(lines.map(|l| l.split(',').collect()))
        .map(|f: Vec<&str>| keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(","))
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

#[test]
fn default_job_first_epochs_are_pinned() {
    let tmp = std::env::temp_dir().join(format!("citrus-pinned-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let synth = citrus_data::synth::write_dataset(
        &tmp.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 16,
            seed: 11,
            val_fraction: 0.25,
            test_fraction: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let mut cfg = RunConfig::from_file(root().join("configs/default.toml")).unwrap();
    cfg.train.data = synth.yaml.display().to_string();
    cfg.train.imgsz = 64;
    cfg.train.epochs = 2;
    cfg.train.close_mosaic = 1;
    cfg.validate().unwrap();
    let opts = TrainOptions {
        runs_root: tmp.join("runs"),
        ..Default::default()
    };
    let out = train(cfg, None, &opts).unwrap();
    let got = csv_without_timing(&out.run_dir.join("results.csv"));
    let pin = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/default_tiny_results.csv");
    if std::env::var_os("CITRUS_REPIN").is_some() {
        std::fs::write(&pin, &got).unwrap();
    }
    let want = std::fs::read_to_string(&pin).unwrap();
    std::fs::remove_dir_all(&tmp).unwrap();
    assert_eq!(got, want, "the default job's first epochs changed");
}
