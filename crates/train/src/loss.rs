//! The YOLOv4/v7 anchor-based loss (YOLOv5/v7's `ComputeLoss`): CIoU box regression,
//! objectness BCE against the (detached) IoU, class BCE, per-level objectness weights.
//!
//! Assignment ([`build_targets`]): a ground-truth box goes to every anchor of every level whose
//! width and height ratios to the box are within `anchor_t` (4), at its own cell and at the two
//! neighbouring cells nearest to its centre (YOLOv5/v7), which the decoder's centre range
//! `(-0.5, 1.5)` can reach.

use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, sigmoid};
use citrus_core::bounds::{self, BoundsError};
use citrus_model::HeadSpec;
use serde::{Deserialize, Serialize};

pub use citrus_data::Target;

/// Loss hyper-parameters (YOLOv5's hyp.scratch defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LossConfig {
    /// Weight of the CIoU box loss.
    pub box_gain: f32,
    /// Weight of the objectness loss.
    pub obj_gain: f32,
    /// Weight of the class loss.
    pub cls_gain: f32,
    /// Anchor matching: max(w/aw, aw/w, h/ah, ah/h) must be below this.
    pub anchor_t: f32,
    /// Objectness weight per level, lowest level first (YOLOv5: 4.0, 1.0, 0.4).
    pub balance: Vec<f32>,
    /// Objectness target = (1 - r) + r * IoU (YOLOv5's `model.gr`, 1.0).
    pub iou_ratio: f32,
    /// Class-target smoothing: targets `1 - eps/2` and `eps/2`.
    pub label_smoothing: f32,
    /// Hold CIoU's trade-off weight alpha constant in the gradient, as YOLOv5 does.
    pub detach_alpha: bool,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            box_gain: 0.05,
            obj_gain: 1.0,
            cls_gain: 0.5,
            anchor_t: 4.0,
            balance: vec![4.0, 1.0, 0.4],
            iou_ratio: 1.0,
            label_smoothing: 0.0,
            detach_alpha: true,
        }
    }
}

/// Largest loss gain or objectness weight accepted (YOLOv5's hyp ranges stay under 10).
pub const MAX_GAIN: f64 = 1000.0;

impl LossConfig {
    /// Every value finite and in range, and one `balance` weight per detection level
    /// (`levels`: the model's level count). Errors name the field (`loss.box_gain`).
    pub fn validate(&self, levels: usize) -> Result<(), BoundsError> {
        bounds::float_in("loss.box_gain", self.box_gain as f64, 0.0, MAX_GAIN)?;
        bounds::float_in("loss.obj_gain", self.obj_gain as f64, 0.0, MAX_GAIN)?;
        bounds::float_in("loss.cls_gain", self.cls_gain as f64, 0.0, MAX_GAIN)?;
        // A ratio threshold of 1 or less matches no anchor: nothing would be learned.
        bounds::float_in("loss.anchor_t", self.anchor_t as f64, 1.0, 100.0)?;
        bounds::rule(
            "loss.anchor_t",
            self.anchor_t > 1.0,
            format!("{} must be above 1", self.anchor_t),
        )?;
        bounds::rule(
            "loss.balance",
            self.balance.len() == levels,
            format!(
                "{} weights for {levels} levels (one per detection level, lowest first)",
                self.balance.len()
            ),
        )?;
        for &b in &self.balance {
            bounds::float_in("loss.balance", b as f64, 0.0, MAX_GAIN)?;
        }
        bounds::float_in("loss.iou_ratio", self.iou_ratio as f64, 0.0, 1.0)?;
        bounds::float_in(
            "loss.label_smoothing",
            self.label_smoothing as f64,
            0.0,
            1.0,
        )?;
        Ok(())
    }
}

/// One prediction slot assigned to a ground-truth box, in grid units of its level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assigned {
    /// Image of the batch.
    pub batch: usize,
    /// Anchor index within the level.
    pub anchor: usize,
    /// Cell row.
    pub gj: usize,
    /// Cell column.
    pub gi: usize,
    /// Box centre relative to cell (gi, gj), in `[-0.5, 1.5)`, and size, in cells.
    pub tbox: [f32; 4],
    /// The anchor's size in cells.
    pub anchor_wh: [f32; 2],
    /// Ground-truth class.
    pub class: usize,
}

/// Assigns targets to `(level, anchor, cell)` slots. `grids[i] = (H_i, W_i)`; target
/// coordinates are normalised to the input image.
pub fn build_targets(
    targets: &[Target],
    spec: &HeadSpec,
    grids: &[(usize, usize)],
    anchor_t: f32,
) -> Vec<Vec<Assigned>> {
    const G: f32 = 0.5;
    let mut out = vec![Vec::new(); grids.len()];
    for (i, &(h, w)) in grids.iter().enumerate() {
        let s = spec.strides[i] as f32;
        for t in targets {
            let (gx, gy) = (t.cx * w as f32, t.cy * h as f32);
            let (tw, th) = (t.w * w as f32, t.h * h as f32);
            if tw <= 0.0 || th <= 0.0 {
                continue;
            }
            for (a, anc) in spec.anchors[i].iter().enumerate() {
                let (aw, ah) = (anc[0] / s, anc[1] / s);
                let r = (tw / aw).max(aw / tw).max((th / ah).max(ah / th));
                if r >= anchor_t {
                    continue;
                }
                // The own cell, plus the horizontal and vertical neighbours on the side of the
                // centre's nearer edge (not across the image border).
                let (fx, fy) = (gx.fract(), gy.fract());
                let (gxi, gyi) = (w as f32 - gx, h as f32 - gy);
                let mut offsets = vec![(0.0f32, 0.0f32)];
                if fx < G && gx > 1.0 {
                    offsets.push((G, 0.0));
                }
                if fy < G && gy > 1.0 {
                    offsets.push((0.0, G));
                }
                if gxi.fract() < G && gxi > 1.0 {
                    offsets.push((-G, 0.0));
                }
                if gyi.fract() < G && gyi > 1.0 {
                    offsets.push((0.0, -G));
                }
                for (ox, oy) in offsets {
                    let gi = ((gx - ox).floor().max(0.0) as usize).min(w - 1);
                    let gj = ((gy - oy).floor().max(0.0) as usize).min(h - 1);
                    out[i].push(Assigned {
                        batch: t.batch_index,
                        anchor: a,
                        gj,
                        gi,
                        tbox: [gx - gi as f32, gy - gj as f32, tw, th],
                        anchor_wh: [aw, ah],
                        class: t.class,
                    });
                }
            }
        }
    }
    out
}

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

/// The YOLO loss for a head layout and input size.
pub struct YoloLoss {
    /// The head's layout (strides, anchors, classes).
    pub spec: HeadSpec,
    /// Hyper-parameters.
    pub cfg: LossConfig,
    /// Gains after YOLOv5's scaling by number of levels, classes and image size.
    gains: [f32; 3],
}

impl YoloLoss {
    /// The loss of a head at input size `imgsz` (the gains scale with it, as in YOLOv5).
    pub fn new(spec: HeadSpec, cfg: LossConfig, imgsz: usize) -> Self {
        let nl = spec.strides.len() as f32;
        let nc = spec.num_classes as f32;
        let gains = [
            cfg.box_gain * 3.0 / nl,
            cfg.obj_gain * (imgsz as f32 / 640.0).powi(2) * 3.0 / nl,
            cfg.cls_gain * nc / 80.0 * 3.0 / nl,
        ];
        Self { spec, cfg, gains }
    }

    /// `maps`: the raw head outputs `[B, A * no, H, W]`; `targets`: normalised boxes.
    pub fn forward(&self, maps: Vec<Tensor<4>>, targets: &[Target]) -> LossOutput {
        let device = maps[0].device();
        let b = maps[0].dims()[0];
        let na = self.spec.anchors_per_level();
        let no = self.spec.outputs_per_anchor();
        let nc = self.spec.num_classes;
        let grids: Vec<(usize, usize)> = maps.iter().map(|m| (m.dims()[2], m.dims()[3])).collect();
        let assigned = build_targets(targets, &self.spec, &grids, self.cfg.anchor_t);
        let zero = || Tensor::<1>::zeros([1], &device);
        let (mut lbox, mut lobj, mut lcls) = (zero(), zero(), zero());
        let (cp, cn) = (
            1.0 - 0.5 * self.cfg.label_smoothing,
            0.5 * self.cfg.label_smoothing,
        );

        for (i, map) in maps.into_iter().enumerate() {
            let (h, w) = grids[i];
            let cells = b * na * h * w;
            // [B, A*no, H, W] -> [B*A*H*W, no], row (b, a, gj, gi).
            let flat = map
                .reshape([b, na, no, h * w])
                .swap_dims(2, 3)
                .reshape([cells, no]);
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
                let ious: Vec<f32> = iou.detach().into_data().try_into_vec_as::<f32>().unwrap();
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

    fn spec() -> HeadSpec {
        HeadSpec {
            strides: vec![8, 16],
            anchors: vec![
                [[10.0, 13.0], [16.0, 30.0], [33.0, 23.0]],
                [[30.0, 61.0], [62.0, 45.0], [59.0, 119.0]],
            ],
            num_classes: 2,
        }
    }

    /// A 64x64 image, one box centred at (20, 36) px, 16x28 px.
    /// Level 0 (stride 8, 8x8 grid): centre (2.5, 4.5) cells, size (2, 3.5) cells; anchors in
    /// cells (1.25, 1.625), (2, 3.75), (4.125, 2.875): ratios 2.15, 1.07, 2.06 -> all three
    /// match. fract = (0.5, 0.5) is not < 0.5, so the left/up neighbours are not taken; the
    /// inverse fract (5.5, 3.5) -> 0.5 neither: only the own cell (2, 4) per anchor.
    /// Level 1 (stride 16): centre (1.25, 2.25), size (1, 1.75); anchors (1.875, 3.8125) ->
    /// max ratio 2.18 ok, (3.875, 2.8125) -> 3.875 ok, (3.6875, 7.4375) -> 4.25 rejected.
    /// fract (0.25, 0.25) < 0.5 and centre > 1 -> left (0, 2) and up (1, 1) neighbours too.
    #[test]
    fn assignment_on_a_small_case() {
        let t = Target {
            batch_index: 1,
            class: 1,
            cx: 20.0 / 64.0,
            cy: 36.0 / 64.0,
            w: 16.0 / 64.0,
            h: 28.0 / 64.0,
        };
        let a = build_targets(&[t], &spec(), &[(8, 8), (4, 4)], 4.0);
        assert_eq!(a[0].len(), 3);
        assert!(
            a[0].iter()
                .all(|x| (x.gi, x.gj) == (2, 4) && x.batch == 1 && x.class == 1)
        );
        assert_eq!(a[0][1].tbox, [0.5, 0.5, 2.0, 3.5]);
        assert_eq!(a[1].len(), 2 * 3);
        let cells: Vec<(usize, usize, usize)> =
            a[1].iter().map(|x| (x.anchor, x.gi, x.gj)).collect();
        for anchor in [0, 1] {
            for cell in [(1, 2), (0, 2), (1, 1)] {
                assert!(cells.contains(&(anchor, cell.0, cell.1)), "{cells:?}");
            }
        }
        let left = a[1].iter().find(|x| x.gi == 0).unwrap();
        assert_eq!(left.tbox[0], 1.25); // the centre seen from the neighbour cell
    }

    /// The loss gradient with respect to the raw head maps against central finite
    /// differences, on a tiny input (two 4x4 / 2x2 levels, 2 classes, two boxes). With
    /// `iou_ratio = 0` and alpha not detached, the loss is an ordinary function of the maps.
    #[test]
    fn gradient_matches_finite_differences() {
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
            iou_ratio: 0.0,
            detach_alpha: false,
            ..Default::default()
        };
        let loss = YoloLoss::new(spec, cfg, 32);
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
        let eval = |vals: &[Vec<f32>], grad: bool| {
            let maps: Vec<Tensor<4>> = vals
                .iter()
                .zip(shapes)
                .map(|(v, s)| {
                    let t = Tensor::<4>::from_data(TensorData::new(v.clone(), s), &dev);
                    if grad { t.require_grad() } else { t }
                })
                .collect();
            let out = loss.forward(maps.clone(), &targets);
            (out.total, maps)
        };
        let (total, maps) = eval(&values, true);
        let grads = total.backward();
        let analytic: Vec<Vec<f32>> = maps
            .iter()
            .map(|m| {
                m.grad(&grads)
                    .unwrap()
                    .into_data()
                    .try_into_vec_as::<f32>()
                    .unwrap()
            })
            .collect();
        let mut checked = 0;
        let mut nonzero = 0;
        for lvl in 0..2 {
            for k in 0..values[lvl].len() {
                let h = 1e-2f32;
                let mut plus = values.clone();
                plus[lvl][k] += h;
                let mut minus = values.clone();
                minus[lvl][k] -= h;
                let fp = eval(&plus, false).0.into_scalar::<f32>();
                let fm = eval(&minus, false).0.into_scalar::<f32>();
                let fd = (fp - fm) / (2.0 * h);
                let g = analytic[lvl][k];
                assert!(
                    (fd - g).abs() <= 2e-3 + 2e-2 * g.abs().max(fd.abs()),
                    "level {lvl} elem {k}: fd {fd} vs analytic {g}"
                );
                checked += 1;
                if g.abs() > 1e-4 {
                    nonzero += 1;
                }
            }
        }
        // Box, objectness and class channels of assigned cells all contribute.
        assert!(
            checked == 21 * 20 && nonzero > 100,
            "{checked} checked, {nonzero} nonzero"
        );
    }
}
