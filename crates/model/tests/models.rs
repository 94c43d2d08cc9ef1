//! Whole-model checks over every shipped config: output shapes, one backward pass reaching
//! every parameter, and checkpoint round trips.

use std::path::{Path, PathBuf};

use burn::module::{ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;
use citrus_model::{Detector, ModelConfig, checkpoint};

const CONFIGS: [&str; 7] = [
    "ac-yolo-n",
    "ac-yolo",
    "yolov4",
    "ca-yolov7-n",
    "ca-yolov7",
    "ca-yolov7-mobilenet",
    "yolov7",
];

fn config(name: &str) -> ModelConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../configs/{name}.toml"));
    ModelConfig::from_file(p).unwrap()
}

struct GradCheck<'a> {
    grads: &'a Gradients,
    seen: usize,
    missing: usize,
    zero: usize,
}

impl ModuleVisitor for GradCheck<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // BatchNorm running statistics are visited too but are not trained.
        if !param.val().is_require_grad() {
            return;
        }
        self.seen += 1;
        match param.val().grad(self.grads) {
            None => self.missing += 1,
            Some(g) => {
                let s: f32 = g.abs().sum().into_scalar::<f32>();
                if !(s > 0.0) {
                    self.zero += 1;
                }
            }
        }
    }
}

/// Burn's seeded generator is global: the tests of this file that draw weights or inputs
/// hold this lock, so the seeded test's draw does not depend on how threads interleave.
static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn rng_lock() -> std::sync::MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn every_model_backward_reaches_every_parameter() {
    let _rng = rng_lock();
    let device = Device::flex().autodiff();
    // Seeded: at nano width CBAM's channel MLP has one hidden ReLU unit, which an unlucky
    // random init can leave dead for a given input (exactly zero gradients upstream of it):
    // a fact of the init, not a broken graph, so the check uses a fixed draw.
    device.seed(7);
    for name in CONFIGS {
        let cfg = config(name);
        let model = Detector::new(&cfg, &device);
        let x = Tensor::<4>::random([2, 3, 64, 64], burn::tensor::Distribution::Default, &device);
        let maps = model.forward(x);
        // Output shapes: 3 * (5 + nc) channels at each stride.
        for (m, s) in maps.iter().zip(cfg.strides()) {
            assert_eq!(
                m.dims(),
                [2, 3 * (5 + cfg.num_classes), 64 / s, 64 / s],
                "{name}"
            );
        }
        // A loss touching every output element, weighted so no symmetry cancels a gradient.
        let loss = maps
            .into_iter()
            .map(|m| (m.clone() * m).mean())
            .reduce(|a, b| a + b)
            .unwrap();
        let grads = loss.backward();
        let mut v = GradCheck {
            grads: &grads,
            seen: 0,
            missing: 0,
            zero: 0,
        };
        model.visit(&mut v);
        assert!(v.seen > 10, "{name}: only {} params visited", v.seen);
        assert_eq!(
            v.missing, 0,
            "{name}: {} of {} params got no gradient",
            v.missing, v.seen
        );
        assert_eq!(
            v.zero, 0,
            "{name}: {} of {} params got a zero gradient",
            v.zero, v.seen
        );
    }
}

/// Widths between the shipped ones (whose channel counts round differently per level) still
/// give a network whose layers fit together, in every family and backbone: at width 0.35 the
/// yolov7 neck once panicked on a channel mismatch.
#[test]
fn odd_widths_build_and_run() {
    // Its inits draw from burn's global generator too: without the lock they interleave with
    // the seeded backward test's draws and make its init depend on thread timing.
    let _rng = rng_lock();
    let device = Device::flex();
    for name in ["ca-yolov7-n", "ca-yolov7-mobilenet", "ac-yolo-n"] {
        for width in [0.1, 0.35, 0.45, 0.6] {
            let mut cfg = config(name);
            cfg.width = width;
            cfg.depth = 0.33;
            let model = Detector::new(&cfg, &device);
            let maps = model.forward(Tensor::<4>::zeros([1, 3, 64, 64], &device));
            assert_eq!(maps.len(), cfg.levels.len(), "{name} at width {width}");
        }
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-model-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn checkpoint_round_trip_gives_identical_outputs() {
    let _rng = rng_lock();
    let ad = Device::flex().autodiff();
    let cfg = config("ac-yolo-n");
    // A training-mode forward moves the BatchNorm running statistics off their initial values,
    // so the round trip also proves they are saved.
    let model = Detector::new(&cfg, &ad);
    let x = Tensor::<4>::random([2, 3, 64, 64], burn::tensor::Distribution::Default, &ad);
    let _ = model.forward(x);
    let model = model.valid();
    let path = tmp("rt.safetensors");
    checkpoint::save(&model, &path, &[("epoch", "3".into())]).unwrap();
    assert_eq!(checkpoint::read_metadata(&path).unwrap()["epoch"], "3");

    let device = Device::flex();
    let loaded = checkpoint::load(&path, &device).unwrap();
    let x = Tensor::<4>::random([1, 3, 64, 64], burn::tensor::Distribution::Default, &device);
    let a = model.forward(x.clone());
    let b = loaded.forward(x.clone());
    let fresh = Detector::new(&cfg, &device).forward(x);
    for ((a, b), f) in a.into_iter().zip(b).zip(fresh) {
        let a: Vec<f32> = a.into_data().try_into_vec_as::<f32>().unwrap();
        let b: Vec<f32> = b.into_data().try_into_vec_as::<f32>().unwrap();
        let f: Vec<f32> = f.into_data().try_into_vec_as::<f32>().unwrap();
        assert_eq!(a, b, "loaded model differs");
        assert_ne!(a, f, "a fresh model should differ (test would be vacuous)");
    }
}

#[test]
fn wrong_architecture_is_a_clear_error() {
    let _rng = rng_lock();
    let device = Device::flex();
    let path = tmp("arch.safetensors");
    checkpoint::save(&Detector::new(&config("ac-yolo-n"), &device), &path, &[]).unwrap();
    let mut other = Detector::new(&config("ca-yolov7-n"), &device);
    let err = checkpoint::load_into(&mut other, &path)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("different architecture") && err.contains("ac-yolo-n"),
        "{err}"
    );

    // Same config name but a tampered width: still refused, by the weight shapes.
    let mut cfg = config("ac-yolo-n");
    cfg.num_classes = 3;
    let mut m = Detector::new(&cfg, &device);
    assert!(checkpoint::load_into(&mut m, &path).is_err());

    // Not a checkpoint at all.
    let junk = tmp("junk.safetensors");
    std::fs::write(&junk, b"hello").unwrap();
    let err = checkpoint::load(&junk, &device).unwrap_err().to_string();
    assert!(err.contains("junk.safetensors"), "{err}");
}
