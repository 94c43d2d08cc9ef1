//! Optimizer, learning-rate schedule and weight EMA, the YOLOv5/v7 recipe on burn's
//! `ModuleOptimizer`:
//! - two parameter groups: conv weights get weight decay, BatchNorm parameters and biases do not;
//! - warm-up: every group's lr rises linearly from 0 (biases: fall from `warmup_bias_lr`) to the
//!   schedule's value over the first `warmup_epochs`, then a cosine or linear decay to
//!   `lr0 * lrf`;
//! - an exponential moving average of the weights (and BN statistics) for validation and saving.

use burn::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::lr_scheduler::{LrScheduler, LrSchedulerRecord};
use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamGroup};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{AdamWConfig, ModuleOptimizer, SgdConfig};
use burn::prelude::*;
use citrus_model::Detector;

use crate::config::{OptimizerKind, RunConfig, Schedule};
use crate::error::Error;

/// Parameters that take weight decay: conv (and transposed conv) kernels.
pub const DECAY_PATTERN: &str = r"\.weight$";
/// Parameters with the bias warm-up.
pub const BIAS_PATTERN: &str = r"\.bias$";

/// Builds the optimizer with its two parameter groups. `weight_decay` is already scaled to
/// the nominal batch (YOLOv5: `wd * batch * accumulate / nbs`).
pub fn build_optimizer(cfg: &RunConfig) -> Result<ModuleOptimizer, Error> {
    let t = &cfg.train;
    let wd = t.weight_decay * (t.batch * cfg.accumulate()) as f64 / t.nbs as f64;
    let decay =
        ParamGroup::from_regex(DECAY_PATTERN).map_err(|e| Error::ParamGroup(format!("{e:?}")))?;
    Ok(match t.optimizer {
        OptimizerKind::Sgd => {
            let momentum = MomentumConfig::new()
                .with_momentum(t.momentum)
                .with_dampening(0.0)
                .with_nesterov(true);
            let plain = SgdConfig::new().with_momentum(Some(momentum.clone()));
            let decayed = SgdConfig::new()
                .with_momentum(Some(momentum))
                .with_weight_decay(Some(WeightDecayConfig::new(wd as f32)));
            plain.init().with_group(decay, decayed.build(), None)
        }
        OptimizerKind::AdamW => {
            // AdamW's decay is decoupled (applied to the weights, not the gradient).
            let plain = AdamWConfig::new()
                .with_beta_1(t.momentum as f32)
                .with_weight_decay(0.0);
            let decayed = AdamWConfig::new()
                .with_beta_1(t.momentum as f32)
                .with_weight_decay(wd as f32);
            plain.init().with_group(decay, decayed.build(), None)
        }
    })
}

/// Learning rate of one group as a function of the optimizer step, YOLOv5's rule.
#[derive(Debug, Clone)]
pub struct YoloLr {
    /// Peak learning rate.
    pub lr0: f64,
    /// Final learning rate as a fraction of `lr0`.
    pub lrf: f64,
    /// Epochs of the run.
    pub epochs: usize,
    /// Batches per epoch.
    pub batches_per_epoch: usize,
    /// Batches per optimizer step.
    pub accumulate: usize,
    /// Warm-up length, batches.
    pub warmup_batches: usize,
    /// Where warm-up starts (0 for weights, `warmup_bias_lr` for biases).
    pub warmup_start: f64,
    /// Decay after warm-up.
    pub schedule: Schedule,
    /// Optimizer steps taken so far.
    pub step: usize,
}

impl YoloLr {
    /// The rule for one group (`bias`: the bias group's warm-up) from optimizer step `step`.
    pub fn new(cfg: &RunConfig, batches_per_epoch: usize, bias: bool, step: usize) -> Self {
        let t = &cfg.train;
        Self {
            lr0: t.lr0,
            lrf: t.lrf,
            epochs: t.epochs,
            batches_per_epoch: batches_per_epoch.max(1),
            accumulate: cfg.accumulate(),
            // YOLOv5 warms up for at least 100 batches; a short run keeps that floor under a
            // tenth of its batches so most of it runs at the schedule's rate.
            warmup_batches: ((t.warmup_epochs * batches_per_epoch as f64).round() as usize)
                .max(100.min(batches_per_epoch * t.epochs / 10)),
            warmup_start: if bias { t.warmup_bias_lr } else { 0.0 },
            schedule: t.schedule,
            step,
        }
    }

    /// The schedule's factor at an epoch.
    pub fn factor(&self, epoch: usize) -> f64 {
        let x = (epoch as f64 / self.epochs as f64).min(1.0);
        match self.schedule {
            Schedule::Cosine => {
                ((1.0 - (x * std::f64::consts::PI).cos()) / 2.0) * (self.lrf - 1.0) + 1.0
            }
            Schedule::Linear => (1.0 - x) * (1.0 - self.lrf) + self.lrf,
        }
    }

    /// Learning rate at optimizer step `step` (warm-up, then the schedule).
    pub fn lr_at(&self, step: usize) -> f64 {
        let batch = step * self.accumulate;
        let epoch = batch / self.batches_per_epoch;
        let target = self.lr0 * self.factor(epoch);
        if batch < self.warmup_batches {
            let f = batch as f64 / self.warmup_batches as f64;
            self.warmup_start + (target - self.warmup_start) * f
        } else {
            target
        }
    }
}

impl LrScheduler for YoloLr {
    fn step(&mut self) -> f64 {
        let lr = self.lr_at(self.step);
        self.step += 1;
        lr
    }

    fn to_record(&self) -> LrSchedulerRecord {
        // The state is the step count, which the trainer saves and passes back on resume.
        LrSchedulerRecord::new()
    }

    fn load_record(&mut self, _record: LrSchedulerRecord) {}
}

/// The per-group schedule for `ModuleOptimizer::step`.
pub fn build_scheduler(
    cfg: &RunConfig,
    batches_per_epoch: usize,
    step: usize,
) -> Result<ModuleLrScheduler, Error> {
    let bias =
        ParamGroup::from_regex(BIAS_PATTERN).map_err(|e| Error::ParamGroup(format!("{e:?}")))?;
    Ok(
        ModuleLrScheduler::new(YoloLr::new(cfg, batches_per_epoch, false, step))
            .with_group(bias, YoloLr::new(cfg, batches_per_epoch, true, step)),
    )
}

/// Flattened, autodiff-free copies of a module's float tensors in visit order.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().without_autodiff().detach();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

/// `ema = d * ema + (1 - d) * src`, tensor by tensor in visit order.
struct Blend {
    src: std::vec::IntoIter<Tensor<1>>,
    d: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, t, mapper) = param.consume();
        let src = self
            .src
            .next()
            .expect("EMA and model have the same structure");
        let src: Tensor<D> = src.reshape(t.shape()).to_device(&t.device());
        let blended = t * self.d + src * (1.0 - self.d);
        Param::from_mapped_value(id, blended, mapper)
    }
}

/// Model EMA (YOLOv5's ModelEMA): weights and BN statistics averaged with a decay that ramps
/// up over the first `tau` updates, kept on the plain (non-autodiff) device.
pub struct Ema {
    /// The averaged model (plain device): what is validated and saved.
    pub model: Detector,
    /// Updates so far (the decay's ramp-up position).
    pub updates: usize,
    /// Final decay.
    pub decay: f64,
    /// Ramp-up length, updates.
    pub tau: f64,
}

impl Ema {
    /// An EMA starting from `model`'s weights, `updates` into its ramp-up (0 for a new run).
    pub fn new(model: &Detector, decay: f64, tau: f64, updates: usize) -> Self {
        Self {
            model: model.valid(),
            updates,
            decay,
            tau,
        }
    }

    /// Blends `model`'s current weights in.
    pub fn update(&mut self, model: &Detector) {
        self.updates += 1;
        let d = self.decay * (1.0 - (-(self.updates as f64) / self.tau).exp());
        let mut c = Collect(Vec::new());
        // `valid()` folds the BatchNorm running statistics' pending per-thread updates into
        // their values (a plain visit reads them one step stale) and so also makes the
        // training model's checkpoint current: without it a resumed run drifts.
        model.valid().visit(&mut c);
        let mut blend = Blend {
            src: c.0.into_iter(),
            d,
        };
        self.model = self.model.clone().map(&mut blend);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RunConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/ac-yolo-n.toml"
        ))
        .unwrap();
        let mut c: RunConfig = toml::from_str(&text).unwrap();
        c.train.epochs = 10;
        c.train.lr0 = 0.01;
        c.train.lrf = 0.1;
        c.train.warmup_epochs = 1.0;
        c.train.batch = 16;
        c.train.nbs = 64;
        c
    }

    #[test]
    fn warmup_then_cosine() {
        let c = cfg();
        // 400 batches per epoch, accumulate 4: 100 steps per epoch; warm-up 400 batches.
        let w = YoloLr::new(&c, 400, false, 0);
        let b = YoloLr::new(&c, 400, true, 0);
        assert_eq!(w.lr_at(0), 0.0);
        assert!((b.lr_at(0) - 0.1).abs() < 1e-12);
        // Half-way through warm-up both are half-way to the epoch-0 target lr0.
        assert!((w.lr_at(50) - 0.005).abs() < 1e-12);
        assert!((b.lr_at(50) - 0.055).abs() < 1e-12);
        // After warm-up the groups agree and follow the cosine: epoch 5 of 10 -> midpoint.
        assert_eq!(w.lr_at(500), b.lr_at(500));
        assert!((w.lr_at(500) - 0.01 * (0.5 * (0.1 - 1.0) + 1.0)).abs() < 1e-12);
        assert!((w.lr_at(999) - 0.01 * w.factor(9)).abs() < 1e-12);
        assert_eq!(c.accumulate(), 4);
    }

    #[test]
    fn ema_moves_towards_the_model() {
        let device = Device::default();
        let c = cfg();
        let a = Detector::new(&c.model, &device);
        let b = Detector::new(&c.model, &device);
        let mut ema = Ema::new(&a, 0.5, 1e-9, 0); // d = 0.5 from the first update
        ema.update(&b);
        let first = |m: &Detector| -> Vec<f32> {
            m.head.outs[0]
                .weight
                .val()
                .into_data()
                .try_into_vec_as::<f32>()
                .unwrap()
        };
        let (wa, wb, we) = (first(&a), first(&b), first(&ema.model));
        for i in 0..wa.len() {
            assert!((we[i] - 0.5 * (wa[i] + wb[i])).abs() < 1e-6);
        }
    }

    /// A step after saving and reloading the model and the optimizer equals the step taken
    /// without the round trip (what `--resume` relies on: momentum kept, ids matched).
    #[test]
    fn optimizer_and_model_state_survive_a_checkpoint() {
        use burn::optim::GradientsParams;
        use burn::store::{BurnpackStore, ModuleSnapshot};
        let mut c = cfg();
        c.model.width = 0.125;
        c.train.batch = 1;
        c.train.nbs = 1;
        let device = Device::flex().autodiff();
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
        let out = |m: &Detector| -> Vec<f32> {
            m.forward(input())
                .into_iter()
                .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap())
                .collect()
        };
        let mut model = Detector::new(&c.model, &device);
        let mut optim = build_optimizer(&c).unwrap();
        let g = grads(&model);
        model = optim.step(1e-3, model, g);
        let dir = std::env::temp_dir().join(format!("citrus-optim-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        model
            .save_into(&mut BurnpackStore::from_file(dir.join("m.bpk")).overwrite(true))
            .unwrap();
        optim.save(dir.join("o.bpk")).unwrap();
        // Straight on.
        let g = grads(&model);
        let straight = optim.step(1e-3, model, g);
        // Reloaded into a fresh model and optimizer.
        let mut fresh = Detector::new(&c.model, &device);
        fresh
            .load_from(&mut BurnpackStore::from_file(dir.join("m.bpk")))
            .unwrap();
        let mut optim2 = build_optimizer(&c)
            .unwrap()
            .load(dir.join("o.bpk"))
            .unwrap();
        let g = grads(&fresh);
        let resumed = optim2.step(1e-3, fresh, g);
        let (a, b) = (out(&straight), out(&resumed));
        let d = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(d == 0.0, "outputs differ by {d} after the round trip");
    }
}
