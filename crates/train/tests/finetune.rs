//! Fine-tuning: `[train] pretrained` starts a run from another run's weights (by name and
//! shape; a head for another class count stays fresh), `freeze` keeps the stem and the first
//! backbone stages at the pretrained values for `freeze_epochs` and then trains them, and
//! `[train.tiling]` lands in the checkpoints' metadata for `--tile auto`.

mod common;

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use citrus_model::checkpoint;
use citrus_model::weights::{NamedTensor, tensors_of};
use citrus_train::config::RunConfig;
use citrus_train::trainer::{TrainOptions, train};

fn config(yaml: &Path, name: &str, extra: &str, model: &str) -> RunConfig {
    let text = format!(
        r#"{model}

[train]
name = "{name}"
data = "{}"
imgsz = 64
epochs = 2
batch = 4
nbs = 4
lr0 = 0.01
warmup_epochs = 0.0
close_mosaic = 0
cache_images = false
seed = 3
{extra}

[augment]
mosaic = 0.0
"#,
        yaml.display()
    );
    let cfg: RunConfig = toml::from_str(&text).unwrap();
    cfg.validate().unwrap();
    cfg
}

fn synth(root: &Path) -> PathBuf {
    citrus_data::synth::write_dataset(
        &root.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 8,
            seed: 5,
            val_fraction: 0.25,
            test_fraction: 0.0,
            ..Default::default()
        },
    )
    .unwrap()
    .yaml
}

fn tensors(path: &Path) -> Vec<NamedTensor> {
    let m = checkpoint::load(path, &Device::flex()).unwrap();
    tensors_of(&m).unwrap()
}

fn get<'a>(ts: &'a [NamedTensor], name: &str) -> &'a NamedTensor {
    ts.iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no tensor {name}"))
}

/// Training weights of the run's epoch `n` checkpoint (not the EMA: the EMA moves even when
/// the weights it follows do not, from its initial copy toward them).
fn epoch_weights(run: &Path, n: usize) -> Vec<(String, Vec<f32>)> {
    let reader =
        burn::store::burn_pack::Reader::from_file(run.join(format!("ckpt/epoch-{n}/model.bpk")))
            .unwrap();
    reader
        .into_tensors()
        .unwrap()
        .into_iter()
        .filter(|t| t.dtype.is_float())
        .map(|t| {
            let d = burn::store::bridge::to_data(&t).unwrap();
            (
                t.name.clone(),
                d.convert::<f32>().try_to_vec::<f32>().unwrap(),
            )
        })
        .collect()
}

#[test]
fn pretrained_weights_start_the_run_and_frozen_stages_stay_until_released() {
    let root = common::tmp_dir("finetune", "all");
    let yaml = synth(&root);
    let opts = TrainOptions {
        runs_root: root.join("runs"),
        ..Default::default()
    };
    let base = train(config(&yaml, "base", "", common::TINY_MODEL), None, &opts).unwrap();

    // Fine-tune with the stem and first stage frozen for both epochs, and for the first only.
    let extra = |freeze_epochs: usize| {
        format!(
            "pretrained = \"{}\"\nfreeze = 1\nfreeze_epochs = {freeze_epochs}\n\n[train.tiling]\ntile = 256\noverlap = 0.25\nfull_pass = true",
            base.last.display()
        )
    };
    let frozen = train(
        config(&yaml, "frozen", &extra(2), common::TINY_MODEL),
        None,
        &opts,
    )
    .unwrap();
    let ft = train(
        config(&yaml, "ft", &extra(1), common::TINY_MODEL),
        None,
        &opts,
    )
    .unwrap();

    let start = tensors(&base.last);
    let (w_frozen, w_ft) = (
        epoch_weights(&frozen.run_dir, 2),
        epoch_weights(&ft.run_dir, 2),
    );
    let find = |ts: &[(String, Vec<f32>)], n: &str| {
        ts.iter()
            .find(|(k, _)| k == n)
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| panic!("no {n} in the checkpoint"))
    };
    let stem = "net.AcYolo.backbone.stem.conv.weight";
    let stem_start = &get(&start, stem).values;
    // Frozen throughout: exactly the pretrained values (base's `last` is what both start
    // from).
    assert_eq!(
        &find(&w_frozen, stem),
        stem_start,
        "stem moved while frozen"
    );
    // Released after epoch 1: it trains.
    assert_ne!(&find(&w_ft, stem), stem_start, "stem never released");
    // A layer after the frozen stages trained while they were frozen.
    let head = start
        .iter()
        .find(|t| t.name.starts_with("head.") && t.name.ends_with("weight"))
        .unwrap();
    assert_ne!(
        find(&w_frozen, &head.name),
        head.values,
        "the head did not train"
    );

    // The tiling is in the metadata, where --tile auto reads it.
    let hint = checkpoint::tiling_hint(&ft.last).unwrap().unwrap();
    assert_eq!((hint.tile, hint.overlap, hint.full_pass), (256, 0.25, true));
    assert_eq!(checkpoint::tiling_hint(&base.last).unwrap(), None);

    // Another class count: the head is left fresh (and reported), the rest loads.
    let two = common::TINY_MODEL.replace("num_classes = 1", "num_classes = 2");
    let mut cfg = config(&yaml, "two", "", &two);
    let device = Device::flex();
    cfg.model.num_classes = 2;
    let mut m = citrus_model::Detector::new(&cfg.model, &device);
    let report = citrus_model::weights::load_pretrained(&mut m, &base.last).unwrap();
    assert!(!report.skipped.is_empty(), "{:?}", report.lines());
    assert!(
        report.skipped.iter().all(|s| s.name.starts_with("head.")),
        "only the head differs: {:?}",
        report.skipped
    );
    assert!(
        report.missing.is_empty() && report.unknown.is_empty(),
        "{:?}",
        report.lines()
    );
    assert!(report.loaded.len() > 100);

    // A pretrained file that is not a checkpoint is refused, naming it.
    let bogus = root.join("bogus.safetensors");
    std::fs::write(&bogus, b"not a checkpoint").unwrap();
    let err = citrus_model::weights::load_pretrained(&mut m, &bogus).unwrap_err();
    assert!(err.to_string().contains("bogus.safetensors"), "{err}");
}
