//! The benchmark rows: what each one builds (outside the timing) and the closure it times.
//!
//! Block and op rows take their modules out of a built `ac-yolo-n` and feed them inputs of
//! the shapes they see inside that network at the inference size, so their figures add up to
//! (part of) the whole-network row. `benches/pytorch/bench.py` mirrors every row by name.

use std::path::PathBuf;

use anyhow::{Context, bail};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::Distribution;
use citrus_model::ac_yolo::AcYolo;
use citrus_model::ac_yolo::panet::{Panet, upsample2};
use citrus_model::detector::Net;
use citrus_model::nn::act::ActKind;
use citrus_model::nn::gemm;
use citrus_model::{Detector, ModelConfig, flops};
use citrus_train::config::RunConfig;
use citrus_train::loss::{Target, YoloLoss};
use citrus_train::optim::{build_optimizer, build_scheduler};

/// Every row, in the order the table prints them.
pub const ROWS: &[&str] = &[
    "gemm",
    "gemm/burn",
    "infer/ac-yolo-n",
    "infer/ac-yolo",
    "infer/ca-yolov7-n",
    "train/ac-yolo-n",
    "train/ca-yolov7-n",
    "train/ac-yolo",
    "block/conv-bn-act",
    "block/csp",
    "block/cbam",
    "block/ac-fusion",
    "block/upsample-concat",
    "op/batchnorm",
    "op/mish",
    "op/silu",
];

/// The network whose blocks the block and op rows time.
pub const BLOCK_MODEL: &str = "ac-yolo-n";

/// Boxes per image in the training step's synthetic batch (the loss's assignment cost grows
/// with it; a citrus orchard image holds a handful of visible fruit).
pub const TARGETS_PER_IMAGE: usize = 4;

/// Batch of the `train/ac-yolo` row (17.6M parameters: what a 2-core CPU trains it at).
pub const FULL_WIDTH_BATCH: usize = 2;

/// Sizes and places every row reads.
#[derive(Debug, Clone)]
pub struct Setup {
    pub device: Device,
    pub configs: PathBuf,
    pub imgsz: usize,
    pub train_imgsz: usize,
    pub train_batch: usize,
    /// Batch of the full-width `train/ac-yolo` row ([`FULL_WIDTH_BATCH`] by default).
    pub full_width_batch: usize,
    pub gemm_size: usize,
}

/// A row ready to time.
pub struct Prepared {
    pub run: Box<dyn FnMut()>,
    /// Parameter count of the network or block.
    pub params: Option<usize>,
    /// Convolution FLOPs of one run (multiply-add = 2), when counted.
    pub flops: Option<f64>,
    /// Input shape(s), for the table.
    pub shape: String,
}

impl Setup {
    fn config(&self, name: &str) -> anyhow::Result<ModelConfig> {
        Ok(ModelConfig::from_file(
            self.configs.join(format!("{name}.toml")),
        )?)
    }

    fn random(&self, shape: [usize; 4]) -> Tensor<4> {
        Tensor::random(shape, Distribution::Uniform(0.0, 1.0), &self.device)
    }
}

pub fn prepare(row: &str, s: &Setup) -> anyhow::Result<Prepared> {
    s.device.seed(0);
    match row.split_once('/') {
        None if row == "gemm" => gemm(s, false),
        Some(("gemm", "burn")) => gemm(s, true),
        Some(("infer", name)) => infer(s, name),
        Some(("train", name)) => train(s, name),
        Some(("block", name)) | Some(("op", name)) => block(s, name),
        _ => bail!("unknown row '{row}' (rows: {})", ROWS.join(", ")),
    }
}

/// `[n, n] x [n, n]`: the product the convolutions run on (`citrus_model::nn::gemm`, its tiles
/// on the pool's threads), or (`via_burn`, the `gemm/burn` row) the same operands through burn's
/// `Tensor::matmul` (Flex: the `gemm` crate's own threading, one fixed share of each k-panel per
/// thread), which the convolutions do not call: the row shows what the tiles change.
fn gemm(s: &Setup, via_burn: bool) -> anyhow::Result<Prepared> {
    let n = s.gemm_size;
    let a = Tensor::<2>::random([n, n], Distribution::Uniform(-1.0, 1.0), &s.device);
    let b = Tensor::<2>::random([n, n], Distribution::Uniform(-1.0, 1.0), &s.device);
    let run: Box<dyn FnMut()> = if via_burn {
        Box::new(move || drop(a.clone().matmul(b.clone())))
    } else {
        let values = |t: Tensor<2>| t.into_data().try_into_vec::<f32>().expect("an f32 tensor");
        let (a, b) = (values(a), values(b));
        let threads = rayon::current_num_threads();
        Box::new(move || {
            // A fresh destination per run, as a tensor op allocates its result.
            let mut c = Vec::with_capacity(n * n);
            gemm::matmul(
                (n, n, n),
                gemm::Dst::Write(&mut c.spare_capacity_mut()[..n * n]),
                &a,
                (n, 1),
                &b,
                (n, 1),
                threads,
            );
            // SAFETY: the product wrote all n x n values.
            unsafe { c.set_len(n * n) };
        })
    };
    Ok(Prepared {
        run,
        params: None,
        flops: Some(2.0 * (n as f64).powi(3)),
        shape: format!("{n}x{n} @ {n}x{n}"),
    })
}

/// Batch-1 forward pass at the inference size, BN with running statistics.
fn infer(s: &Setup, name: &str) -> anyhow::Result<Prepared> {
    let cfg = s.config(name)?;
    let model = Detector::new(&cfg, &s.device);
    let shape = [1, 3, s.imgsz, s.imgsz];
    let x = s.random(shape);
    let (_, f) = flops::count(|| model.forward(x.clone()));
    Ok(Prepared {
        params: Some(model.num_params()),
        flops: Some(f),
        run: Box::new(move || drop(model.forward(x.clone()))),
        shape: format!("{shape:?}"),
    })
}

/// The synthetic boxes of the training batch; `bench.py` computes the same list.
pub fn synthetic_targets(batch: usize) -> Vec<Target> {
    let frac = |v: f64| v - v.floor();
    (0..batch * TARGETS_PER_IMAGE)
        .map(|i| {
            let k = i as f64;
            // Low-discrepancy fractions spread the boxes over the image and the anchor sizes.
            let size = 0.04 + 0.12 * frac(k * 0.569_840_291);
            Target {
                batch_index: i / TARGETS_PER_IMAGE,
                class: 0,
                cx: (0.1 + 0.8 * frac(k * 0.618_033_988_7)) as f32,
                cy: (0.1 + 0.8 * frac(k * 0.754_877_666_2)) as f32,
                w: size as f32,
                h: (size * 1.2) as f32,
            }
        })
        .collect()
}

/// One optimizer step as the trainer takes it: forward, YOLO loss, backward, SGD update
/// (the config's optimizer and parameter groups; no EMA, no gradient accumulation).
///
/// The full-width `ac-yolo` steps batch `full_width_batch` ([`FULL_WIDTH_BATCH`] unless
/// told); every row uses YOLOv5's
/// assignment (`ComputeLoss`), which `bench.py`'s loss implements, so both sides time the same
/// step (the yolov7 family trains with OTA by default).
fn train(s: &Setup, name: &str) -> anyhow::Result<Prepared> {
    let path = s.configs.join(format!("{name}.toml"));
    let mut cfg = RunConfig::from_file(&path)?;
    let batch = if name == "ac-yolo" {
        s.full_width_batch
    } else {
        s.train_batch
    };
    cfg.train.batch = batch;
    cfg.loss.assigner = Some(citrus_train::loss::Assigner::Yolov5);
    cfg.train.imgsz = s.train_imgsz;
    cfg.validate().context("training size")?;
    let ad = s.device.clone().autodiff();
    let model = Detector::new(&cfg.model, &ad);
    let params = model.num_params();
    let loss = YoloLoss::for_family(model.spec(), &cfg.loss, cfg.model.family, s.train_imgsz);
    let mut optim = build_optimizer(&cfg)?;
    // Far from the end of an epoch, so the schedule never wraps during the benchmark.
    let mut sched = build_scheduler(&cfg, usize::MAX / 2, 0)?;
    let shape = [batch, 3, s.train_imgsz, s.train_imgsz];
    let x: Tensor<4> = Tensor::random(shape, Distribution::Uniform(0.0, 1.0), &ad);
    let (_, f) = flops::count(|| model.forward(x.clone()));
    let targets = synthetic_targets(batch);
    let mut model = Some(model);
    let run = move || {
        let m = model
            .take()
            .expect("the model is put back after every step");
        let out = loss.forward(m.forward(x.clone()), &targets);
        let grads = GradientsParams::from_grads(out.total.backward(), &m);
        model = Some(optim.step(sched.step(), m, grads));
    };
    Ok(Prepared {
        run: Box::new(run),
        params: Some(params),
        // Backward costs about twice the forward's multiply-adds (input and weight gradients).
        flops: Some(3.0 * f),
        shape: format!("{shape:?}"),
    })
}

/// The modules of `BLOCK_MODEL` the block rows time, with their inputs' shapes.
fn block(s: &Setup, name: &str) -> anyhow::Result<Prepared> {
    let cfg = s.config(BLOCK_MODEL)?;
    let model = Detector::new(&cfg, &s.device);
    let Net::AcYolo(AcYolo { backbone, neck }) = model.net else {
        bail!("{BLOCK_MODEL} is expected to be an AC-YOLO");
    };
    // The lowest detection level (stride 4 in AC-YOLO) is where the maps are largest.
    let l0 = cfg.levels[0];
    let side = |l: usize| s.imgsz >> l;
    let conv = backbone.stages[l0 - 1].blocks[0].cv2.clone();
    let conv_in = [1, conv.conv.weight.dims()[1], side(l0), side(l0)];
    let conv_out = [1, conv.out_channels(), side(l0), side(l0)];
    let counted = |f: &dyn Fn()| flops::count(f).1;
    let p = match name {
        "conv-bn-act" => {
            let x = s.random(conv_in);
            let f = counted(&|| drop(conv.forward(x.clone())));
            Prepared {
                params: Some(conv.num_params()),
                flops: Some(f),
                shape: format!("{conv_in:?} k{}", conv.conv.weight.dims()[2]),
                run: Box::new(move || drop(conv.forward(x.clone()))),
            }
        }
        "csp" => {
            // The stage that brings the lowest level down to the next one.
            let stage = backbone.stages[l0].clone();
            let shape = [
                1,
                backbone.stages[l0 - 1].fuse.out_channels(),
                side(l0),
                side(l0),
            ];
            let x = s.random(shape);
            let f = counted(&|| drop(stage.forward(x.clone())));
            Prepared {
                params: Some(stage.num_params()),
                flops: Some(f),
                shape: format!("{shape:?}, {} res units", stage.blocks.len()),
                run: Box::new(move || drop(stage.forward(x.clone()))),
            }
        }
        "cbam" => {
            let cbam = neck.cbam.clone().context("the block model has CBAM")?;
            let shape = [
                1,
                backbone.stages[l0 - 1].fuse.out_channels(),
                side(l0),
                side(l0),
            ];
            let x = s.random(shape);
            let f = counted(&|| drop(cbam.forward(x.clone())));
            Prepared {
                params: Some(cbam.num_params()),
                flops: Some(f),
                shape: format!("{shape:?}"),
                run: Box::new(move || drop(cbam.forward(x.clone()))),
            }
        }
        "ac-fusion" => {
            // The middle level, which takes context from both sides.
            let (l, fusion) = (cfg.levels[1], neck.ac.get(1).context("AC on")?.clone());
            let w = |l| Panet::width(&cfg, l);
            let shapes = [
                [1, w(l), side(l), side(l)],
                [1, w(l - 1), side(l - 1), side(l - 1)],
                [1, w(l + 1), side(l + 1), side(l + 1)],
            ];
            let [t, b, a] = shapes.map(|sh| s.random(sh));
            let go = move || drop(fusion.forward(t.clone(), Some(b.clone()), Some(a.clone())));
            let f = counted(&go);
            Prepared {
                params: Some(neck.ac[1].num_params()),
                flops: Some(f),
                shape: format!("{:?} + {:?} + {:?}", shapes[0], shapes[1], shapes[2]),
                run: Box::new(go),
            }
        }
        "upsample-concat" => {
            // The top-down step into the lowest level: the reduced map above, upsampled, next
            // to the lateral map.
            let c = Panet::width(&cfg, l0);
            let (up, lat) = (
                [1, c, side(l0 + 1), side(l0 + 1)],
                [1, c, side(l0), side(l0)],
            );
            let (u, x) = (s.random(up), s.random(lat));
            Prepared {
                params: Some(0),
                flops: Some(0.0),
                shape: format!("up {up:?}, cat {lat:?}"),
                run: Box::new(move || drop(Tensor::cat(vec![x.clone(), upsample2(u.clone())], 1))),
            }
        }
        "batchnorm" | "mish" | "silu" => {
            let x = s.random(conv_out);
            let bn = conv.bn.clone();
            let run: Box<dyn FnMut()> = match name {
                "batchnorm" => Box::new(move || drop(bn.forward(x.clone()))),
                "mish" => Box::new(move || drop(ActKind::Mish.forward(x.clone()))),
                _ => Box::new(move || drop(ActKind::Silu.forward(x.clone()))),
            };
            Prepared {
                params: Some(0),
                flops: Some(0.0),
                shape: format!("{conv_out:?}"),
                run,
            }
        }
        other => bail!("unknown block row '{other}'"),
    };
    Ok(p)
}
