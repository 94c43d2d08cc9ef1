//! The GPU backends against Flex: `ac-yolo-n` and `ca-yolov7-n`, a forward pass at 64x64 and
//! one training step (loss and every parameter's gradient) with the same weights (drawn on
//! Flex, copied to the GPU), within 1e-3 relative.
//!
//! Built only with a GPU feature (CI builds none), run by `benches/gpu/check.sh`:
//!
//! ```text
//! CITRUS_GPU_DEVICE=wgpu cargo test --release -p citrus-train --features wgpu --test gpu_agreement -- --nocapture
//! ```
//!
//! `CITRUS_GPU_DEVICE` (`wgpu` or `cuda`) picks the device; by default the one compiled in
//! (CUDA where both are). The figures printed are the relative differences: the largest
//! absolute difference over the tensor divided by the largest absolute value of Flex's
//! tensor (element-wise ratios blow up where a value crosses zero).
#![cfg(any(feature = "wgpu", feature = "cuda"))]

// The bench's training row builds its batch this way; the test reuses its synthetic boxes
// rather than drawing others.
#[allow(dead_code)]
#[path = "../src/bin/bench/rows.rs"]
mod rows;

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::{Distribution, Gradients};
use citrus_model::Detector;
use citrus_train::config::RunConfig;
use citrus_train::loss::{Assigner, YoloLoss};

const NETS: [&str; 2] = ["ac-yolo-n", "ca-yolov7-n"];
const IMGSZ: usize = 64;
const BATCH: usize = 2;
const TOL: f64 = 1e-3;
/// Gradients are measured against at least this fraction of the network's largest one.
const GRAD_FLOOR: f64 = 1e-3;
/// Training-mode passes that set BN's running statistics before the inference comparison
/// (momentum 0.03: 150 passes leave 1% of the initial statistics).
const CALIBRATION_PASSES: usize = 150;

fn gpu() -> Device {
    let default = if cfg!(feature = "cuda") {
        "cuda"
    } else {
        "wgpu"
    };
    let name = std::env::var("CITRUS_GPU_DEVICE").unwrap_or_else(|_| default.into());
    citrus_model::device::device(Some(&name)).unwrap_or_else(|e| panic!("{e:#}"))
}

fn run_config(name: &str) -> RunConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../configs/{name}.toml"));
    let mut cfg = RunConfig::from_file(&p).unwrap();
    cfg.train.imgsz = IMGSZ;
    cfg.train.batch = BATCH;
    // The bench's training row and the PyTorch mirror use YOLOv5's assignment too.
    cfg.loss.assigner = Some(Assigner::Yolov5);
    cfg
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

fn max_abs(a: &[f32]) -> f64 {
    a.iter().fold(0f64, |m, &v| m.max(f64::from(v).abs()))
}

/// `max |a - b| / max(max |a|, floor)`, `a` the reference (Flex).
fn rel_diff_floor(a: &[f32], b: &[f32], floor: f64) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = max_abs(a).max(floor);
    let diff = a.iter().zip(b).fold(0f64, |m, (&x, &y)| {
        m.max((f64::from(x) - f64::from(y)).abs())
    });
    if scale == 0.0 { diff } else { diff / scale }
}

fn rel_diff(a: &[f32], b: &[f32]) -> f64 {
    rel_diff_floor(a, b, 0.0)
}

/// Every trained parameter's gradient (`None`: not reached), in the module's visiting order.
type Grads = Vec<Option<Vec<f32>>>;

struct GradVisitor<'a> {
    grads: &'a Gradients,
    out: Grads,
}

impl ModuleVisitor for GradVisitor<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // BatchNorm running statistics are visited too but are not trained.
        if param.val().is_require_grad() {
            self.out.push(param.val().grad(self.grads).map(values));
        }
    }
}

/// Output maps, loss and gradients of one step on `model`'s device.
fn step(model: &Detector, cfg: &RunConfig, x: Tensor<4>) -> (f32, Vec<Vec<f32>>, Grads) {
    let loss = YoloLoss::for_family(model.spec(), &cfg.loss, cfg.model.family, IMGSZ);
    let maps = model.forward(x);
    let values_of_maps = maps.iter().map(|m| values(m.clone())).collect();
    let out = loss.forward(maps, &rows::synthetic_targets(BATCH));
    let total = out.total.clone().into_scalar::<f32>();
    let grads = out.total.backward();
    let mut v = GradVisitor {
        grads: &grads,
        out: Vec::new(),
    };
    model.visit(&mut v);
    (total, values_of_maps, v.out)
}

#[test]
fn gpu_agrees_with_flex() {
    let gpu = gpu();
    let flex = Device::flex();
    let mut failures = Vec::new();
    let mut check = |what: String, d: f64| {
        println!("{what:<48} max rel diff {d:.2e}");
        if !(d <= TOL) {
            failures.push(format!("{what}: {d:.2e}"));
        }
    };
    for name in NETS {
        let cfg = run_config(name);
        // Seeded: at nano width CBAM's one hidden unit can start dead for an unlucky draw.
        flex.seed(7);
        let (fad, gad) = (flex.clone().autodiff(), gpu.clone().autodiff());
        let model = Detector::new(&cfg.model, &fad);
        // BN's running statistics start at mean 0, variance 1: a fresh network's inference
        // activations shrink layer by layer until the output maps are their biases plus noise,
        // which would agree on any backend. Training-mode passes bring the statistics to the
        // activations' own, as in a trained network.
        for _ in 0..CALIBRATION_PASSES {
            let x = Tensor::<4>::random(
                [BATCH, 3, IMGSZ, IMGSZ],
                Distribution::Uniform(0.0, 1.0),
                &fad,
            );
            drop(model.forward(x));
        }

        // Inference: BN with running statistics, the deploy path.
        let inference = model.valid();
        let x = Tensor::<4>::random([1, 3, IMGSZ, IMGSZ], Distribution::Uniform(0.0, 1.0), &flex);
        let ours = inference.forward(x.clone());
        let theirs = inference.to_device(&gpu).forward(x.to_device(&gpu));
        for (i, (a, b)) in ours.into_iter().zip(theirs).enumerate() {
            check(
                format!("{name} inference level {i}"),
                rel_diff(&values(a), &values(b)),
            );
        }

        // One training step: BN on batch statistics, the loss, the backward pass.
        let x = Tensor::<4>::random(
            [BATCH, 3, IMGSZ, IMGSZ],
            Distribution::Uniform(0.0, 1.0),
            &fad,
        );
        let (loss_f, maps_f, grads_f) = step(&model, &cfg, x.clone());
        // `fork`, not `to_device`: the copy's parameters stay leaves that require gradients.
        let (loss_g, maps_g, grads_g) = step(&model.fork(&gad), &cfg, x.to_device(&gad));
        for (i, (a, b)) in maps_f.iter().zip(&maps_g).enumerate() {
            check(format!("{name} training forward level {i}"), rel_diff(a, b));
        }
        check(
            format!("{name} loss ({loss_f:.4} vs {loss_g:.4})"),
            (f64::from(loss_f) - f64::from(loss_g)).abs() / f64::from(loss_f).abs().max(1e-12),
        );
        assert_eq!(grads_f.len(), grads_g.len(), "{name}: parameter count");
        let n = grads_f.len();
        // A gradient that is zero in exact arithmetic (a conv bias in front of a BN, which
        // removes the mean) comes out as rounding noise, 1e-13 here, on both backends: each
        // tensor is measured against its own scale but no less than GRAD_FLOOR of the largest
        // gradient in the network.
        let largest = grads_f
            .iter()
            .flatten()
            .map(|g| max_abs(g))
            .fold(0.0, f64::max);
        let floor = GRAD_FLOOR * largest;
        let mut worst = (0.0f64, 0usize);
        let mut below_floor = 0;
        for (i, (a, b)) in grads_f.iter().zip(&grads_g).enumerate() {
            let (Some(a), Some(b)) = (a, b) else {
                assert_eq!(
                    a.is_some(),
                    b.is_some(),
                    "{name}: gradient {i} on one side only"
                );
                continue;
            };
            below_floor += usize::from(max_abs(a) < floor);
            let d = rel_diff_floor(a, b, floor);
            // Printed: the stem, a middle layer and the last parameter (a head output).
            if i == 0 || i == n / 2 || i == n - 1 {
                check(format!("{name} grad #{i}/{n} ({} values)", a.len()), d);
            }
            if d > worst.0 {
                worst = (d, i);
            }
        }
        println!(
            "{name}: largest gradient {largest:.3e}; {below_floor} of {n} tensors below \
             {GRAD_FLOOR:e} of it, measured against that floor"
        );
        check(
            format!("{name} grad, worst of all {n} (#{})", worst.1),
            worst.0,
        );
    }
    assert!(
        failures.is_empty(),
        "over {TOL:e} relative:\n{}",
        failures.join("\n")
    );
}
