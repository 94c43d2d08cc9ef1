//! The `[loss]` table ([`LossConfig`]) and the settings a loss runs with ([`LossSettings`]):
//! every key the table leaves out takes the default of the model's family and assigner.
//!
//! | family   | assigner default | gains (box, obj, cls) default            |
//! | -------- | ---------------- | ---------------------------------------- |
//! | ac-yolo  | `yolov5`         | 0.05, 1.0, 0.5 (YOLOv5's hyp.scratch)    |
//! | yolov7   | `ota`            | 0.05, 0.7, 0.3 (YOLOv7's hyp.scratch.p5) |
//!
//! The gains follow the assigner (an ac-yolo run with `assigner = "ota"` gets YOLOv7's, a
//! yolov7 run with `assigner = "yolov5"` YOLOv5's), because each set was tuned with its own
//! assignment. They are scaled by levels, classes and image size in one place,
//! [`LossSettings::scaled_gains`].

use citrus_core::bounds::{self, BoundsError};
use citrus_model::config::Family;
use serde::{Deserialize, Serialize};

/// Largest loss gain or objectness weight accepted (YOLOv5's hyp ranges stay under 10).
pub const MAX_GAIN: f64 = 1000.0;

/// How ground-truth boxes are assigned to prediction slots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Assigner {
    /// YOLOv5/v7's `ComputeLoss`: every anchor within `anchor_t` at the box's cell and its
    /// two nearest neighbour cells ([`super::build_targets`]).
    Yolov5,
    /// YOLOv7's `ComputeLossOTA`: those candidates, then SimOTA's dynamic-k matching on the
    /// predictions ([`super::ota`]).
    Ota,
}

impl Assigner {
    /// The family's assigner: OTA for yolov7 (as YOLOv7 trains), YOLOv5's for ac-yolo.
    pub fn default_for(family: Family) -> Self {
        match family {
            Family::AcYolo => Self::Yolov5,
            Family::Yolov7 => Self::Ota,
        }
    }

    /// Box, objectness and class gains before scaling: YOLOv5's hyp.scratch for its
    /// assigner, YOLOv7's hyp.scratch.p5 for OTA.
    pub fn default_gains(self) -> [f32; 3] {
        match self {
            Self::Yolov5 => [0.05, 1.0, 0.5],
            Self::Ota => [0.05, 0.7, 0.3],
        }
    }
}

/// Where the per-level objectness weights come from when `balance` is not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BalanceRule {
    /// By position, lowest level first: `[4.0, 1.0, 0.4]` for three levels, else the first
    /// of `[4.0, 1.0, 0.25, 0.06, 0.02]` (YOLOv5's lists), whatever the strides.
    ///
    /// The default, also for AC-YOLO's P2-P4. Why: the objectness loss of a level is a mean
    /// over its cells, so a cell's weight is `balance / cells`; by position, P2-P4 get the
    /// same cell-to-cell ratios as YOLOv5's P3-P5 (1 : 1 : 1.6 from the finest level up),
    /// and the objectness term keeps YOLOv5's size next to the box and class terms. The
    /// pinned default job (ac-yolo-n) trains with it.
    #[default]
    LevelOrder,
    /// By stride, as YOLOv5 weighs its levels: stride 8 -> 4.0, 16 -> 1.0, 32 -> 0.4, and
    /// stride 4 -> 16.0 (stride 2 -> 64.0): a level with 4x the cells of the next gets 4x
    /// its weight, as from stride 16 to 8 and as the `(imgsz / 640)^2` rule of `obj_gain`.
    /// For P2-P4 that is `[16, 4, 1]`: each cell weighs what a YOLOv5 cell of that stride
    /// does, about 3.9x the objectness term of `level-order`. Off by default (not measured
    /// here yet; the ablation runner can).
    Stride,
}

impl BalanceRule {
    /// One weight per level of the given strides, lowest first.
    pub fn weights(self, strides: &[usize]) -> Vec<f32> {
        match self {
            Self::LevelOrder if strides.len() == 3 => vec![4.0, 1.0, 0.4],
            Self::LevelOrder => [4.0, 1.0, 0.25, 0.06, 0.02]
                .into_iter()
                .cycle()
                .take(strides.len())
                .collect(),
            Self::Stride => strides
                .iter()
                .map(|&s| match s {
                    0..=2 => 64.0,
                    3..=4 => 16.0,
                    5..=8 => 4.0,
                    9..=16 => 1.0,
                    _ => 0.4,
                })
                .collect(),
        }
    }
}

/// Loss hyper-parameters, the `[loss]` table. A key left out takes the default of the
/// model's family and assigner ([`LossConfig::resolve`]).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// Target assignment (default: the family's, see [`Assigner::default_for`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub assigner: Option<Assigner>,
    /// Weight of the CIoU box loss (default: the assigner's, see [`Assigner::default_gains`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub box_gain: Option<f32>,
    /// Weight of the objectness loss (default: the assigner's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub obj_gain: Option<f32>,
    /// Weight of the class loss (default: the assigner's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cls_gain: Option<f32>,
    /// Anchor matching: max(w/aw, aw/w, h/ah, ah/h) must be below this (default 4).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anchor_t: Option<f32>,
    /// Objectness weight per level, lowest level first (default: from `balance_rule`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub balance: Option<Vec<f32>>,
    /// Where the default `balance` comes from.
    pub balance_rule: BalanceRule,
    /// Objectness target = (1 - r) + r * IoU (YOLOv5's `model.gr`, default 1.0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iou_ratio: Option<f32>,
    /// Class-target smoothing: targets `1 - eps/2` and `eps/2` (default 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label_smoothing: Option<f32>,
    /// Hold CIoU's trade-off weight alpha constant in the gradient, as YOLOv5 does
    /// (default true).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detach_alpha: Option<bool>,
}

/// The settings a loss runs with: a [`LossConfig`] with every default filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct LossSettings {
    /// Target assignment.
    pub assigner: Assigner,
    /// Weight of the CIoU box loss, before scaling.
    pub box_gain: f32,
    /// Weight of the objectness loss, before scaling.
    pub obj_gain: f32,
    /// Weight of the class loss, before scaling.
    pub cls_gain: f32,
    /// Anchor-ratio threshold of the candidates.
    pub anchor_t: f32,
    /// Objectness weight per level, lowest first.
    pub balance: Vec<f32>,
    /// Objectness target = (1 - r) + r * IoU.
    pub iou_ratio: f32,
    /// Class-target smoothing.
    pub label_smoothing: f32,
    /// Hold CIoU's alpha constant in the gradient.
    pub detach_alpha: bool,
}

impl LossConfig {
    /// Every value given finite and in range, and one `balance` weight per detection level
    /// (`levels`: the model's level count) when given. Errors name the field
    /// (`loss.box_gain`).
    pub fn validate(&self, levels: usize) -> Result<(), BoundsError> {
        for (name, v) in [
            ("loss.box_gain", self.box_gain),
            ("loss.obj_gain", self.obj_gain),
            ("loss.cls_gain", self.cls_gain),
        ] {
            if let Some(v) = v {
                bounds::float_in(name, v as f64, 0.0, MAX_GAIN)?;
            }
        }
        if let Some(t) = self.anchor_t {
            // A ratio threshold of 1 or less matches no anchor: nothing would be learned.
            bounds::float_in("loss.anchor_t", t as f64, 1.0, 100.0)?;
            bounds::rule("loss.anchor_t", t > 1.0, format!("{t} must be above 1"))?;
        }
        if let Some(balance) = &self.balance {
            bounds::rule(
                "loss.balance",
                balance.len() == levels,
                format!(
                    "{} weights for {levels} levels (one per detection level, lowest first)",
                    balance.len()
                ),
            )?;
            for &b in balance {
                bounds::float_in("loss.balance", b as f64, 0.0, MAX_GAIN)?;
            }
        }
        if let Some(r) = self.iou_ratio {
            bounds::float_in("loss.iou_ratio", r as f64, 0.0, 1.0)?;
        }
        if let Some(e) = self.label_smoothing {
            bounds::float_in("loss.label_smoothing", e as f64, 0.0, 1.0)?;
        }
        Ok(())
    }

    /// The settings for a model of `family` detecting at `strides`: the keys given, the
    /// family's assigner, that assigner's gains and the balance rule's weights otherwise.
    pub fn resolve(&self, family: Family, strides: &[usize]) -> LossSettings {
        let assigner = self.assigner.unwrap_or(Assigner::default_for(family));
        let [b, o, c] = assigner.default_gains();
        LossSettings {
            assigner,
            box_gain: self.box_gain.unwrap_or(b),
            obj_gain: self.obj_gain.unwrap_or(o),
            cls_gain: self.cls_gain.unwrap_or(c),
            anchor_t: self.anchor_t.unwrap_or(4.0),
            balance: self
                .balance
                .clone()
                .unwrap_or_else(|| self.balance_rule.weights(strides)),
            iou_ratio: self.iou_ratio.unwrap_or(1.0),
            label_smoothing: self.label_smoothing.unwrap_or(0.0),
            detach_alpha: self.detach_alpha.unwrap_or(true),
        }
    }
}

impl LossSettings {
    /// Box, objectness and class gains scaled as YOLOv5's and YOLOv7's train.py scale
    /// `hyp` (`nl` levels, `nc` classes, square input side `imgsz`): box x 3/nl,
    /// cls x nc/80 x 3/nl, obj x (imgsz/640)^2 x 3/nl. The one place the gains are scaled.
    pub fn scaled_gains(&self, nl: usize, nc: usize, imgsz: usize) -> [f32; 3] {
        let (nl, nc) = (nl as f32, nc as f32);
        [
            self.box_gain * 3.0 / nl,
            self.obj_gain * (imgsz as f32 / 640.0).powi(2) * 3.0 / nl,
            self.cls_gain * nc / 80.0 * 3.0 / nl,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ac-yolo family's settings with nothing given are the numbers the loss had before
    /// the table grew defaults (the pinned job depends on them); yolov7's are YOLOv7's.
    #[test]
    fn family_defaults() {
        let cfg = LossConfig::default();
        let ac = cfg.resolve(Family::AcYolo, &[4, 8, 16]);
        assert_eq!(ac.assigner, Assigner::Yolov5);
        assert_eq!(
            [ac.box_gain, ac.obj_gain, ac.cls_gain, ac.anchor_t],
            [0.05, 1.0, 0.5, 4.0]
        );
        assert_eq!(ac.balance, vec![4.0, 1.0, 0.4]);
        assert_eq!(
            (ac.iou_ratio, ac.label_smoothing, ac.detach_alpha),
            (1.0, 0.0, true)
        );
        let v7 = cfg.resolve(Family::Yolov7, &[8, 16, 32]);
        assert_eq!(v7.assigner, Assigner::Ota);
        assert_eq!([v7.box_gain, v7.obj_gain, v7.cls_gain], [0.05, 0.7, 0.3]);
        assert_eq!(v7.balance, vec![4.0, 1.0, 0.4]);
        // Given keys win; the gains follow an explicit assigner.
        let cfg = LossConfig {
            assigner: Some(Assigner::Yolov5),
            obj_gain: Some(2.0),
            balance_rule: BalanceRule::Stride,
            ..Default::default()
        };
        let s = cfg.resolve(Family::Yolov7, &[8, 16, 32]);
        assert_eq!([s.box_gain, s.obj_gain, s.cls_gain], [0.05, 2.0, 0.5]);
        assert_eq!(s.balance, vec![4.0, 1.0, 0.4]);
        assert_eq!(
            cfg.resolve(Family::AcYolo, &[4, 8, 16]).balance,
            vec![16.0, 4.0, 1.0]
        );
        assert_eq!(BalanceRule::LevelOrder.weights(&[4, 8]), vec![4.0, 1.0]);
    }

    /// YOLOv7's train.py on a one-class model at 320 px with three levels: box 0.05,
    /// obj 0.7 x 0.25 = 0.175, cls 0.3 / 80.
    #[test]
    fn gains_scale_as_yolov7_train_py() {
        let s = LossConfig::default().resolve(Family::Yolov7, &[8, 16, 32]);
        let g = s.scaled_gains(3, 1, 320);
        let want = [0.05, 0.175, 0.3 / 80.0];
        for (a, b) in g.iter().zip(want) {
            assert!((a - b).abs() < 1e-7, "{g:?}");
        }
        let g = s.scaled_gains(4, 80, 640);
        assert!(
            (g[0] - 0.0375).abs() < 1e-7 && (g[2] - 0.225).abs() < 1e-7,
            "{g:?}"
        );
    }

    /// The config written into a run folder reads back to the same settings (resume).
    #[test]
    fn round_trips_through_toml() {
        #[derive(Debug, Serialize, Deserialize)]
        struct File {
            loss: LossConfig,
        }
        let cfg = LossConfig {
            assigner: Some(Assigner::Ota),
            balance: Some(vec![1.0, 2.0, 3.0]),
            ..Default::default()
        };
        let text = toml::to_string(&File { loss: cfg.clone() }).unwrap();
        let back: File = toml::from_str(&text).unwrap();
        assert_eq!(back.loss, cfg, "{text}");
        let e = toml::from_str::<File>("[loss]\nassigner = \"simota\"\n").unwrap_err();
        assert!(e.to_string().contains("ota"), "{e}");
    }
}
