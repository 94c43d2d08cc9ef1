//! The YOLOv4/v7 anchor-based loss (YOLOv5/v7's `ComputeLoss` and YOLOv7's
//! `ComputeLossOTA`): CIoU box regression, objectness BCE against the (detached) IoU, class
//! BCE, per-level objectness weights.
//!
//! - [`config`]: the `[loss]` table and its per-family defaults, the gains' scaling.
//! - [`assign`]: YOLOv5's assignment ([`build_targets`]), also OTA's candidates.
//! - [`ota`]: YOLOv7's OTA matching on the predictions.

pub mod assign;
pub mod config;
pub mod ota;

use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, sigmoid};
use citrus_model::HeadSpec;
use citrus_model::config::Family;

pub use assign::{Assigned, build_targets};
pub use citrus_data::Target;
pub use config::{Assigner, BalanceRule, LossConfig, LossSettings, MAX_GAIN};

/// Complete IoU of boxes given as centres and sizes (`[n, 2]` each); returns `[n]`.
/// `CIoU = IoU - rho^2 / c^2 - alpha v`, `v = 4/pi^2 (atan(w2/h2) - atan(w1/h1))^2`,
/// `alpha = v / (1 - IoU + v)`.
pub fn ciou(
    pxy: Tensor<2>,
    pwh: Tensor<2>,
    txy: Tensor<2>,
    twh: Tensor<2>,
    detach_alpha: bool,
) -> Tensor<1> {
    const EPS: f32 = 1e-7;
    let n = pxy.dims()[0];
    let col = |t: &Tensor<2>, k: usize| t.clone().narrow(1, k, 1).reshape([n]);
    let (px, py, pw, ph) = (col(&pxy, 0), col(&pxy, 1), col(&pwh, 0), col(&pwh, 1));
    let (tx, ty, tw, th) = (col(&txy, 0), col(&txy, 1), col(&twh, 0), col(&twh, 1));
    let (p_x1, p_x2) = (px.clone() - pw.clone() / 2.0, px.clone() + pw.clone() / 2.0);
    let (p_y1, p_y2) = (py.clone() - ph.clone() / 2.0, py.clone() + ph.clone() / 2.0);
    let (t_x1, t_x2) = (tx.clone() - tw.clone() / 2.0, tx.clone() + tw.clone() / 2.0);
    let (t_y1, t_y2) = (ty.clone() - th.clone() / 2.0, ty.clone() + th.clone() / 2.0);
    let iw =
        (p_x2.clone().min_pair(t_x2.clone()) - p_x1.clone().max_pair(t_x1.clone())).clamp_min(0.0);
    let ih =
        (p_y2.clone().min_pair(t_y2.clone()) - p_y1.clone().max_pair(t_y1.clone())).clamp_min(0.0);
    let inter = iw * ih;
    let union = pw.clone() * ph.clone() + tw.clone() * th.clone() - inter.clone() + EPS;
    let iou = inter / union;
    let cw = p_x2.max_pair(t_x2) - p_x1.min_pair(t_x1);
    let chh = p_y2.max_pair(t_y2) - p_y1.min_pair(t_y1);
    let c2 = cw.powi_scalar(2) + chh.powi_scalar(2) + EPS;
    let rho2 = (tx - px).powi_scalar(2) + (ty - py).powi_scalar(2);
    let v = ((tw / (th + EPS)).atan() - (pw / (ph + EPS)).atan()).powi_scalar(2)
        * (4.0 / (std::f32::consts::PI * std::f32::consts::PI));
    let alpha = v.clone() / (v.clone() - iou.clone() + (1.0 + EPS));
    let alpha = if detach_alpha { alpha.detach() } else { alpha };
    iou - (rho2 / c2 + v * alpha)
}

/// `BCE(sigmoid(x), t)` element-wise, computed stably from logits.
pub fn bce_with_logits<const D: usize>(x: Tensor<D>, t: Tensor<D>) -> Tensor<D> {
    let one_minus_t = t.clone().neg() + 1.0;
    (t * log_sigmoid(x.clone()) + one_minus_t * log_sigmoid(x.neg())).neg()
}

/// The loss and its parts (parts detached, as plain numbers for logging).
pub struct LossOutput {
    /// `(box + obj + cls) * batch_size`, YOLOv5's scaling.
    pub total: Tensor<1>,
    /// Box (CIoU) part.
    pub box_loss: f32,
    /// Objectness part.
    pub obj_loss: f32,
    /// Class part.
    pub cls_loss: f32,
}

/// A raw head map `[B, A * no, H, W]` as rows `(b, a, gj, gi)` of `no` values.
pub(crate) fn flatten_map(map: Tensor<4>, spec: &HeadSpec) -> Tensor<2> {
    let [b, _, h, w] = map.dims();
    let na = spec.anchors_per_level();
    let no = spec.outputs_per_anchor();
    map.reshape([b, na, no, h * w])
        .swap_dims(2, 3)
        .reshape([b * na * h * w, no])
}

/// The YOLO loss for a head layout and input size.
pub struct YoloLoss {
    /// The head's layout (strides, anchors, classes).
    pub spec: HeadSpec,
    /// Hyper-parameters, every default filled in.
    pub cfg: LossSettings,
    /// Gains after the scaling by number of levels, classes and image size
    /// ([`LossSettings::scaled_gains`]).
    gains: [f32; 3],
}

impl YoloLoss {
    /// The loss of a head at input size `imgsz`, keys `cfg` leaves out taking the ac-yolo
    /// family's defaults (YOLOv5's assignment and gains); [`YoloLoss::for_family`] takes
    /// the model's family.
    pub fn new(spec: HeadSpec, cfg: LossConfig, imgsz: usize) -> Self {
        Self::for_family(spec, &cfg, Family::AcYolo, imgsz)
    }

    /// The loss of a model of `family` (whose assigner and gains fill the keys `cfg` leaves
    /// out) at input size `imgsz`.
    pub fn for_family(spec: HeadSpec, cfg: &LossConfig, family: Family, imgsz: usize) -> Self {
        let settings = cfg.resolve(family, &spec.strides);
        Self::with_settings(spec, settings, imgsz)
    }

    /// The loss with explicit settings at input size `imgsz` (the gains scale with it).
    pub fn with_settings(spec: HeadSpec, cfg: LossSettings, imgsz: usize) -> Self {
        let gains = cfg.scaled_gains(spec.strides.len(), spec.num_classes, imgsz);
        Self { spec, cfg, gains }
    }

    /// The slots each box is assigned to, per level, by the configured assigner (`flats`:
    /// the maps as [`flatten_map`] rows).
    fn assign(
        &self,
        flats: &[Tensor<2>],
        grids: &[(usize, usize)],
        batch: usize,
        targets: &[Target],
    ) -> Vec<Vec<Assigned>> {
        match self.cfg.assigner {
            Assigner::Yolov5 => build_targets(targets, &self.spec, grids, self.cfg.anchor_t),
            Assigner::Ota => {
                let flats: Vec<Tensor<2>> = flats.iter().map(|f| f.clone().detach()).collect();
                ota::assign_flat(&self.spec, &flats, grids, batch, targets, self.cfg.anchor_t)
                    .into_iter()
                    .map(|level| level.into_iter().map(|m| m.slot).collect())
                    .collect()
            }
        }
    }

    /// `maps`: the raw head outputs `[B, A * no, H, W]`; `targets`: normalised boxes.
    pub fn forward(&self, maps: Vec<Tensor<4>>, targets: &[Target]) -> LossOutput {
        let device = maps[0].device();
        let b = maps[0].dims()[0];
        let na = self.spec.anchors_per_level();
        let nc = self.spec.num_classes;
        let grids: Vec<(usize, usize)> = maps.iter().map(|m| (m.dims()[2], m.dims()[3])).collect();
        // [B, A*no, H, W] -> [B*A*H*W, no], row (b, a, gj, gi).
        let flats: Vec<Tensor<2>> = maps
            .into_iter()
            .map(|m| flatten_map(m, &self.spec))
            .collect();
        let assigned = self.assign(&flats, &grids, b, targets);
        let zero = || Tensor::<1>::zeros([1], &device);
        let (mut lbox, mut lobj, mut lcls) = (zero(), zero(), zero());
        let (cp, cn) = (
            1.0 - 0.5 * self.cfg.label_smoothing,
            0.5 * self.cfg.label_smoothing,
        );

        for (i, flat) in flats.into_iter().enumerate() {
            let (h, w) = grids[i];
            let cells = b * na * h * w;
            let obj_logits = flat.clone().narrow(1, 4, 1).reshape([cells]);
            let mut tobj = vec![0.0f32; cells];
            let asg = &assigned[i];
            if !asg.is_empty() {
                let n = asg.len();
                let rows: Vec<i64> = asg
                    .iter()
                    .map(|a| (((a.batch * na + a.anchor) * h + a.gj) * w + a.gi) as i64)
                    .collect();
                let idx = Tensor::<1, Int>::from_data(TensorData::new(rows.clone(), [n]), &device);
                let ps = flat.select(0, idx);
                let grid2 = |f: &dyn Fn(&Assigned) -> [f32; 2]| {
                    let v: Vec<f32> = asg.iter().flat_map(f).collect();
                    Tensor::<2>::from_data(TensorData::new(v, [n, 2]), &device)
                };
                let txy = grid2(&|a| [a.tbox[0], a.tbox[1]]);
                let twh = grid2(&|a| [a.tbox[2], a.tbox[3]]);
                let anc = grid2(&|a| a.anchor_wh);
                let pxy = sigmoid(ps.clone().narrow(1, 0, 2)) * 2.0 - 0.5;
                let pwh = (sigmoid(ps.clone().narrow(1, 2, 2)) * 2.0).powi_scalar(2) * anc;
                let iou = ciou(pxy, pwh, txy, twh, self.cfg.detach_alpha);
                lbox = lbox + (iou.clone().neg() + 1.0).mean();
                // Objectness target: the IoU (detached), later assignments overwriting earlier
                // ones as in YOLOv5.
                let ious: Vec<f32> = iou.detach().into_data().iter::<f32>().collect();
                let r = self.cfg.iou_ratio;
                for (row, v) in rows.iter().zip(ious) {
                    tobj[*row as usize] = (1.0 - r) + r * v.max(0.0);
                }
                if nc > 1 {
                    let mut t = vec![cn; n * nc];
                    for (k, a) in asg.iter().enumerate() {
                        t[k * nc + a.class] = cp;
                    }
                    let t = Tensor::<2>::from_data(TensorData::new(t, [n, nc]), &device);
                    lcls = lcls + bce_with_logits(ps.narrow(1, 5, nc), t).mean().reshape([1]);
                }
            }
            let tobj = Tensor::<1>::from_data(TensorData::new(tobj, [cells]), &device);
            let bal = self.cfg.balance.get(i).copied().unwrap_or(1.0);
            lobj = lobj + bce_with_logits(obj_logits, tobj).mean() * bal;
        }
        let lbox = lbox * self.gains[0];
        let lobj = lobj * self.gains[1];
        let lcls = lcls * self.gains[2];
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        let (box_loss, obj_loss, cls_loss) = (scalar(&lbox), scalar(&lobj), scalar(&lcls));
        LossOutput {
            total: (lbox + lobj + lcls) * b as f32,
            box_loss,
            obj_loss,
            cls_loss,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t2(v: [f32; 2], device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [1, 2]), device)
    }

    /// Boxes A = centre (0, 0) size 2x2 and B = centre (1, 0) size 2x4, by hand:
    /// A = [-1,-1,1,1], B = [0,-2,2,2]; intersection 1 x 2 = 2, union 4 + 8 - 2 = 10, IoU 0.2;
    /// enclosing box [-1,-2,2,2]: c^2 = 3^2 + 4^2 = 25, rho^2 = 1; v = 4/pi^2 (atan(0.5) -
    /// atan(1))^2; alpha = v / (1 - 0.2 + v).
    #[test]
    fn ciou_matches_hand_computed_pair() {
        let d = Device::default();
        let got = ciou(
            t2([0.0, 0.0], &d),
            t2([2.0, 2.0], &d),
            t2([1.0, 0.0], &d),
            t2([2.0, 4.0], &d),
            true,
        )
        .into_scalar::<f32>();
        let pi = std::f64::consts::PI;
        let v = 4.0 / (pi * pi) * (0.5f64.atan() - 1.0f64.atan()).powi(2);
        let alpha = v / (1.0 - 0.2 + v);
        let want = 0.2 - 1.0 / 25.0 - alpha * v;
        assert!((got as f64 - want).abs() < 1e-5, "{got} vs {want}");
        // Identical boxes: CIoU = 1.
        let same = ciou(
            t2([3.0, 4.0], &d),
            t2([2.0, 5.0], &d),
            t2([3.0, 4.0], &d),
            t2([2.0, 5.0], &d),
            true,
        )
        .into_scalar::<f32>();
        assert!((same - 1.0).abs() < 1e-5);
    }

    /// The loss gradient with respect to the raw head maps against central finite
    /// differences, on a tiny input (two 4x4 / 2x2 levels, 2 classes, two boxes), for both
    /// assigners. With `iou_ratio = 0` and alpha not detached, the loss is an ordinary
    /// function of the maps wherever the assignment stays put; OTA's matching moves with
    /// the predictions, so an element whose nudge changes it is left out (and counted).
    fn check_gradient(assigner: Assigner) {
        let dev = Device::flex().autodiff();
        let spec = HeadSpec {
            strides: vec![8, 16],
            anchors: vec![
                [[6.0, 8.0], [10.0, 14.0], [14.0, 10.0]],
                [[20.0, 24.0], [30.0, 18.0], [26.0, 30.0]],
            ],
            num_classes: 2,
        };
        let cfg = LossConfig {
            assigner: Some(assigner),
            iou_ratio: Some(0.0),
            detach_alpha: Some(false),
            ..Default::default()
        };
        let loss = YoloLoss::new(spec.clone(), cfg, 32);
        let targets = vec![
            Target {
                batch_index: 0,
                class: 0,
                cx: 0.4,
                cy: 0.55,
                w: 0.3,
                h: 0.35,
            },
            Target {
                batch_index: 0,
                class: 1,
                cx: 0.7,
                cy: 0.3,
                w: 0.5,
                h: 0.45,
            },
        ];
        let shapes = [[1usize, 21, 4, 4], [1, 21, 2, 2]];
        let mut rng = 12345u64;
        let mut rand = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        let values: Vec<Vec<f32>> = shapes
            .iter()
            .map(|s| (0..s.iter().product::<usize>()).map(|_| rand()).collect())
            .collect();
        let to_maps = |vals: &[Vec<f32>], grad: bool| -> Vec<Tensor<4>> {
            vals.iter()
                .zip(shapes)
                .map(|(v, s)| {
                    let t = Tensor::<4>::from_data(TensorData::new(v.clone(), s), &dev);
                    if grad { t.require_grad() } else { t }
                })
                .collect()
        };
        let matching = |vals: &[Vec<f32>]| match assigner {
            Assigner::Ota => ota::assign(&spec, &to_maps(vals, false), &targets, 4.0),
            Assigner::Yolov5 => Vec::new(),
        };
        let eval = |vals: &[Vec<f32>]| {
            loss.forward(to_maps(vals, false), &targets)
                .total
                .into_scalar::<f32>()
        };
        let maps = to_maps(&values, true);
        let grads = loss.forward(maps.clone(), &targets).total.backward();
        let analytic: Vec<Vec<f32>> = maps
            .iter()
            .map(|m| m.grad(&grads).unwrap().into_data().iter::<f32>().collect())
            .collect();
        let base = matching(&values);
        if assigner == Assigner::Ota {
            let n: usize = base.iter().map(Vec::len).sum();
            assert!(n >= 2, "OTA matched {n} slots: {base:?}");
        }
        let (mut checked, mut nonzero, mut moved) = (0, 0, 0);
        for lvl in 0..2 {
            for k in 0..values[lvl].len() {
                // OTA's matches reach boxes outside their cell, where CIoU's min/max kinks
                // lie closer: a smaller step keeps the difference on one side of them.
                let h = if assigner == Assigner::Ota {
                    2e-3f32
                } else {
                    1e-2
                };
                let mut plus = values.clone();
                plus[lvl][k] += h;
                let mut minus = values.clone();
                minus[lvl][k] -= h;
                if matching(&plus) != base || matching(&minus) != base {
                    moved += 1;
                    continue;
                }
                let fd = (eval(&plus) - eval(&minus)) / (2.0 * h);
                let g = analytic[lvl][k];
                assert!(
                    (fd - g).abs() <= 2e-3 + 2e-2 * g.abs().max(fd.abs()),
                    "{assigner:?} level {lvl} elem {k}: fd {fd} vs analytic {g}"
                );
                checked += 1;
                if g.abs() > 1e-4 {
                    nonzero += 1;
                }
            }
        }
        // Box, objectness and class channels of assigned cells all contribute. OTA matches
        // fewer slots here (random predictions: k = 1 per box), so fewer channels carry
        // more than the objectness gradient of an unmatched cell.
        let want = if assigner == Assigner::Ota { 50 } else { 100 };
        assert!(
            checked + moved == 21 * 20 && moved <= 10 && nonzero > want,
            "{assigner:?}: {checked} checked, {moved} moved the matching, {nonzero} nonzero"
        );
    }

    #[test]
    fn gradient_matches_finite_differences() {
        check_gradient(Assigner::Yolov5);
    }

    #[test]
    fn ota_gradient_matches_finite_differences() {
        check_gradient(Assigner::Ota);
    }
}
