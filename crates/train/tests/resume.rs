//! `--resume` continues an interrupted run to the same result: a tiny run trained straight
//! through and the same run stopped after its first epoch, then resumed, end with identical
//! per-epoch losses and metrics and, bit for bit, identical training weights, optimizer state
//! (AdamW's moments and step counts) and EMA weights in their last checkpoints.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::store::burn_pack::Reader;

use citrus_train::config::RunConfig;
use citrus_train::trainer::{TrainOptions, train};

fn tmp_dir(name: &str) -> PathBuf {
    common::tmp_dir("resume", name)
}

fn config(yaml: &Path) -> RunConfig {
    let text = format!(
        r#"{}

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
        common::TINY_MODEL,
        yaml.display()
    );
    let cfg: RunConfig = toml::from_str(&text).unwrap();
    cfg.validate().unwrap();
    cfg
}

/// The CSV without its timing columns (epoch_s, images_per_s, val_s, val_images_per_s).
fn csv_without_timing(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("results.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            f[..f.len() - 4].join(",")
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
    // The last checkpoints, tensor by tensor, bit for bit.
    let ck = |out: &citrus_train::trainer::TrainOutcome| out.run_dir.join("ckpt/epoch-3");
    let (a, b) = (ck(&straight), ck(&resumed));
    let (ma, mb) = (
        burnpack(&a.join("model.bpk")),
        burnpack(&b.join("model.bpk")),
    );
    assert!(ma.len() > 100, "{} tensors in model.bpk", ma.len());
    same_tensors("training weights (model.bpk)", &by_name(&ma), &by_name(&mb));
    // Optimizer state is keyed by parameter id, and ids are random per run: compare it under
    // the names of the parameters the ids belong to (model.bpk maps one to the other).
    let (oa, ob) = (
        optimizer_state(&ma, &a.join("optim.bpk")),
        optimizer_state(&mb, &b.join("optim.bpk")),
    );
    assert!(oa.len() > 100, "{} optimizer tensors", oa.len());
    same_tensors("optimizer state (optim.bpk)", &oa, &ob);
    let (ea, eb) = (
        safetensors(&a.join("ema.safetensors")),
        safetensors(&b.join("ema.safetensors")),
    );
    assert!(ea.len() > 100);
    same_tensors("EMA weights (ema.safetensors)", &ea, &eb);
    same_tensors(
        "EMA weights (last.safetensors)",
        &safetensors(&straight.last),
        &ea,
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// One tensor: dtype and shape as text, and its little-endian bytes.
type Tensors = BTreeMap<String, (String, Vec<u8>)>;

/// The tensors of a burnpack file: (name, parameter id, dtype and shape, bytes).
fn burnpack(path: &Path) -> Vec<(String, Option<u64>, String, Vec<u8>)> {
    let r = Reader::from_file(path).unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
    r.into_tensors()
        .unwrap()
        .into_iter()
        .map(|t| {
            let kind = format!("{:?} {:?}", t.dtype, t.shape);
            let (name, id) = (t.name.clone(), t.param_id);
            (name, id, kind, t.to_bytes().unwrap().to_vec())
        })
        .collect()
}

fn by_name(t: &[(String, Option<u64>, String, Vec<u8>)]) -> Tensors {
    t.iter()
        .map(|(n, _, k, b)| (n.clone(), (k.clone(), b.clone())))
        .collect()
}

/// The optimizer's tensors with each parameter id in their names replaced by the name of the
/// parameter it identifies in `model` (a burnpack of the same run).
fn optimizer_state(model: &[(String, Option<u64>, String, Vec<u8>)], path: &Path) -> Tensors {
    let names: Vec<(String, &str)> = model
        .iter()
        .filter_map(|(n, id, _, _)| Some((id.as_ref()?.to_string(), n.as_str())))
        .collect();
    by_name(&burnpack(path))
        .into_iter()
        .map(|(n, v)| {
            let mapped = names
                .iter()
                .find(|(id, _)| n.contains(id.as_str()))
                .map(|(id, name)| n.replace(id.as_str(), name));
            (
                mapped.unwrap_or_else(|| panic!("optimizer tensor {n} names no parameter")),
                v,
            )
        })
        .collect()
}

/// The tensors of a SafeTensors file (its metadata left out: its order may differ).
fn safetensors(path: &Path) -> Tensors {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    header
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let o = &v["data_offsets"];
            let (lo, hi) = (
                o[0].as_u64().unwrap() as usize,
                o[1].as_u64().unwrap() as usize,
            );
            let kind = format!("{} {}", v["dtype"], v["shape"]);
            (k.clone(), (kind, data[lo..hi].to_vec()))
        })
        .collect()
}

fn same_tensors(what: &str, a: &Tensors, b: &Tensors) {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{what}: different tensors"
    );
    let differ: Vec<&String> = a
        .iter()
        .filter(|(k, v)| b[*k] != **v)
        .map(|(k, _)| k)
        .collect();
    assert!(
        differ.is_empty(),
        "{what}: {} of {} tensors differ after resuming, first {:?}",
        differ.len(),
        a.len(),
        &differ[..differ.len().min(5)]
    );
}
