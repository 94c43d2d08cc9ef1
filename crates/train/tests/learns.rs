//! Training learns: a tiny AC-YOLO trained for a few epochs on a small synthetic orchard
//! (seeded, so the run is the same every time) must lower its loss and reach a val mAP50
//! that the same network untrained does not; and one optimizer step moves the weights by
//! the amount the SGD rule says, while a step at learning rate 0 moves none.
//!
//! A regression anywhere in the training path (a kernel's gradient, the loss, the target
//! assignment, the optimizer, the EMA, decoding) stops the learning and fails here, where
//! `pinned_default.rs` would only say that some number changed.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use citrus_model::Detector;
use citrus_train::config::RunConfig;
use citrus_train::optim::build_optimizer;
use citrus_train::trainer::{TrainOptions, train};

fn tmp_dir(name: &str) -> PathBuf {
    common::tmp_dir("learns", name)
}

use common::TINY_MODEL as MODEL;

const IMGSZ: u32 = 128;
const EPOCHS: usize = 12;

fn run_config(yaml: &Path) -> RunConfig {
    let text = format!(
        r#"{MODEL}
[train]
name = "learns"
data = "{}"
imgsz = {IMGSZ}
epochs = {EPOCHS}
batch = 4
nbs = 4
optimizer = "adamw"
lr0 = 0.01
lrf = 0.1
warmup_epochs = 0.0
close_mosaic = 0
cache_images = true
patience = 0
seed = 1

[augment]
mosaic = 0.0
"#,
        yaml.display()
    );
    let cfg: RunConfig = toml::from_str(&text).unwrap();
    cfg.validate().unwrap();
    cfg
}

/// `metrics/mAP50` of the `eval` binary on the val split, at the training size.
fn eval_map50(weights: &Path, yaml: &Path, out: &Path, name: &str) -> f64 {
    let o = Command::new(env!("CARGO_BIN_EXE_eval"))
        .arg("--weights")
        .arg(weights)
        .arg("--data")
        .arg(yaml)
        .args([
            "--split",
            "val",
            "--imgsz",
            &IMGSZ.to_string(),
            "--name",
            name,
        ])
        .arg("--project")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(name).join("metrics.json")).unwrap(),
    )
    .unwrap();
    m["map50"].as_f64().unwrap()
}

#[test]
fn a_tiny_net_learns_the_synthetic_orchard() {
    let root = tmp_dir("train");
    // Fruit at 0.3-0.6 m (13-33 px at 128) before a sparser canopy: large and plain enough
    // for a few epochs to find them.
    let scene = citrus_data::synth::SceneConfig {
        distance_mm: (300.0, 600.0),
        canopy_leaves: (10, 20),
        ..Default::default()
    };
    let synth = citrus_data::synth::write_dataset(
        &root.join("data"),
        &citrus_data::synth::SynthOptions {
            images: 40,
            seed: 21,
            val_fraction: 0.2,
            test_fraction: 0.0,
            scene,
            ..Default::default()
        },
    )
    .unwrap();
    // Untrained: the network with fresh weights (the anchors are the config's; autoanchor
    // keeps them, BPR 1.0).
    let device = Device::flex();
    device.seed(1);
    let untrained = root.join("untrained.safetensors");
    let model_cfg = run_config(&synth.yaml).model;
    citrus_model::checkpoint::save(&Detector::new(&model_cfg, &device), &untrained, &[]).unwrap();
    let evals = root.join("eval");
    let before = eval_map50(&untrained, &synth.yaml, &evals, "untrained");
    assert!(
        before < 0.05,
        "an untrained net scores mAP50 {before}: the test is too easy"
    );
    // Five seeds, and the rule asserts the majority: on 32 images one run's final mAP50 moves
    // by +-0.2 with the last bits of the arithmetic (burn's ops and the fused training ops
    // gave seed 1: 0.42 / 0.43, seed 2: 0.65 / 0.60, seed 3: 0.51 / 0.54 on one machine), and
    // at lr0 0.01 a seed can fail to take off at all: on a Zen 5 machine (AVX-512) the fused
    // ops' seed 1 ends at 0.03 while seeds 2-8 reach 0.52-0.83 (burn's ops there: 0.36 on
    // seed 1). So every seed's loss must fall, at least 4 of the 5 must gain 0.15, and the
    // median must gain 0.3: a broken training path fails all of these, one unlucky start
    // none.
    let mut gains = Vec::new();
    for seed in [1u64, 2, 3, 4, 5] {
        let mut cfg = run_config(&synth.yaml);
        cfg.train.seed = seed;
        cfg.train.name = format!("learns-{seed}");
        let t0 = std::time::Instant::now();
        let out = train(
            cfg,
            None,
            &TrainOptions {
                runs_root: root.join("runs"),
                ..Default::default()
            },
        )
        .unwrap();
        let train_s = t0.elapsed().as_secs_f64();

        // The loss falls: the last epoch's box + objectness loss well under the first's.
        let csv = std::fs::read_to_string(out.run_dir.join("results.csv")).unwrap();
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), EPOCHS, "{csv}");
        let loss = |r: &[f64]| r[1] + r[2] + r[3];
        let (first, last) = (loss(&rows[0]), loss(&rows[EPOCHS - 1]));
        assert!(
            last < 0.8 * first,
            "seed {seed}: the loss did not fall: {first} -> {last}\n{csv}"
        );
        let after = eval_map50(&out.best, &synth.yaml, &evals, &format!("trained-{seed}"));
        eprintln!(
            "learns (seed {seed}): loss {first:.4} -> {last:.4}, val mAP50 untrained {before:.4} \
             -> trained {after:.4} ({train_s:.1} s of training)"
        );
        gains.push(after - before);
    }
    let learnt = gains.iter().filter(|&&g| g > 0.15).count();
    assert!(
        learnt >= 4,
        "only {learnt} of 5 seeds gained 0.15 mAP50: gains {gains:?} (untrained {before})"
    );
    let mut sorted = gains.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(
        sorted[2] > 0.3,
        "median mAP50 gain {} <= 0.3: gains {gains:?} (untrained {before})",
        sorted[2]
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// Every float parameter, flattened, in visit order, with its name-independent id.
struct Flat(Vec<(burn::module::ParamId, Vec<f32>)>);

impl ModuleVisitor for Flat {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let v = param.val().into_data().try_to_vec::<f32>().unwrap();
        self.0.push((param.id, v));
    }
}

fn flat(m: &Detector) -> Vec<(burn::module::ParamId, Vec<f32>)> {
    let mut f = Flat(Vec::new());
    m.visit(&mut f);
    f.0
}

fn optim_config(optimizer: &str) -> RunConfig {
    let text = format!(
        r#"{MODEL}
[train]
data = "unused"
imgsz = 32
batch = 1
nbs = 1
optimizer = "{optimizer}"
momentum = 0.9
weight_decay = 0.01
"#
    );
    toml::from_str(&text).unwrap()
}

/// One SGD step (Nesterov momentum `m`, first step, decay `wd` on conv kernels only) is
/// `w - lr * (1 + m) * (g + wd * w)` for a conv kernel and `w - lr * (1 + m) * g` for a bias;
/// a step at lr 0 changes no weight, for SGD and AdamW alike.
#[test]
fn one_optimizer_step_moves_the_weights_by_the_rule() {
    let device = Device::flex().autodiff();
    device.seed(5);
    let input = || Tensor::<4>::ones([1, 3, 32, 32], &device) * 0.3;
    let grads = |m: &Detector| {
        let loss = m
            .forward(input())
            .into_iter()
            .map(|t| t.powi_scalar(2).sum())
            .reduce(|a, b| a + b)
            .unwrap();
        GradientsParams::from_grads(loss.backward(), m)
    };
    for optimizer in ["sgd", "adamw"] {
        let cfg = optim_config(optimizer);
        let model = Detector::new(&cfg.model, &device);
        let before = flat(&model);
        let mut optim = build_optimizer(&cfg).unwrap();
        let g = grads(&model);
        let still = optim.step(0.0, model.clone(), g);
        assert!(
            flat(&still) == before,
            "{optimizer}: a step at lr 0 changed the weights"
        );
        let mut optim = build_optimizer(&cfg).unwrap();
        let g = grads(&model);
        let head_w = model.head.outs[0].weight.clone();
        let head_b = model.head.outs[0].bias.clone().unwrap();
        let gw = g
            .get::<4>(head_w.id)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let gb = g
            .get::<1>(head_b.id)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let lr = 1e-2;
        let moved = optim.step(lr, model, g);
        let after = flat(&moved);
        let changed = before
            .iter()
            .zip(&after)
            .filter(|(a, b)| a.1 != b.1)
            .count();
        // Every trainable tensor has a gradient here; only BN running statistics (not
        // parameters of the optimizer) may stay.
        assert!(
            changed * 10 >= before.len() * 6,
            "{optimizer}: only {changed} of {} tensors moved",
            before.len()
        );
        if optimizer != "sgd" {
            continue;
        }
        let (m, wd) = (0.9f64, 0.01f64);
        let w0 = head_w.val().into_data().try_to_vec::<f32>().unwrap();
        let w1 = moved.head.outs[0]
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for i in 0..w0.len() {
            let want = w0[i] as f64 - lr * (1.0 + m) * (gw[i] as f64 + wd * w0[i] as f64);
            assert!(
                (w1[i] as f64 - want).abs() <= 1e-6 * (1.0 + want.abs()),
                "head weight {i}: {} -> {} (want {want}, grad {})",
                w0[i],
                w1[i],
                gw[i]
            );
        }
        let b0 = head_b.val().into_data().try_to_vec::<f32>().unwrap();
        let b1 = moved.head.outs[0]
            .bias
            .as_ref()
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for i in 0..b0.len() {
            let want = b0[i] as f64 - lr * (1.0 + m) * gb[i] as f64;
            assert!(
                (b1[i] as f64 - want).abs() <= 1e-6 * (1.0 + want.abs()),
                "head bias {i} (no decay): {} -> {} (want {want})",
                b0[i],
                b1[i]
            );
        }
    }
}
