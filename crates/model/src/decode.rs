//! Raw head maps -> boxes. By default ([`DecodeKind::Yolov5`]) YOLOv4's scaled-sigmoid centre
//! (scale_x_y = 2, so a centre can reach the neighbouring cells that the loss assigns) and
//! YOLOv5/v7's bounded size `(2 sigmoid)^2 * anchor` (at most 4x the anchor, the loss's
//! matching ratio):
//!
//! `cx = (2 sigmoid(tx) - 0.5 + gx) * stride`, `w = (2 sigmoid(tw))^2 * anchor_w`.
//!
//! [`DecodeKind::Darknet`] is darknet's `[yolo]` layer, for imported darknet weights:
//! `cx = (s sigmoid(tx) - (s - 1) / 2 + gx) * stride` with the level's `scale_x_y` s, and
//! `w = exp(tw) * anchor_w`.
//!
//! Decoding runs on the host: objectness is tested first, so the vast majority of cells
//! (background) cost one sigmoid.

use burn::prelude::*;

use crate::config::{DecodeKind, ModelConfig};
use crate::detector::HeadSpec;

pub use citrus_core::Detection;

/// darknet's `exp(tw)` is unbounded; the exponent is clamped here so that a wild logit gives a
/// huge but finite box (e^20 is about 5e8 anchors) instead of an infinity that NMS and IoU
/// cannot order.
const MAX_EXP: f32 = 20.0;

/// The box parameterization of one level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LevelDecode {
    /// [`DecodeKind::Yolov5`].
    Yolov5,
    /// [`DecodeKind::Darknet`] with this level's `scale_x_y`.
    Darknet {
        /// darknet's `scale_x_y` (1.0: the plain sigmoid centre).
        scale_x_y: f32,
    },
}

impl LevelDecode {
    /// Every level's decoding for `cfg`, lowest level first.
    pub fn per_level(cfg: &ModelConfig) -> Vec<Self> {
        match cfg.decode {
            DecodeKind::Yolov5 => vec![Self::Yolov5; cfg.levels.len()],
            DecodeKind::Darknet => cfg
                .scale_x_y_per_level()
                .into_iter()
                .map(|scale_x_y| Self::Darknet { scale_x_y })
                .collect(),
        }
    }

    /// `(cx, cy, w, h)` in input pixels from the raw `t = (tx, ty, tw, th)` of the cell at
    /// column `gx`, row `gy` of a level with `stride`, for `anchor` `[w, h]` in pixels.
    pub fn cxcywh(self, t: [f32; 4], gx: f32, gy: f32, stride: f32, anchor: [f32; 2]) -> [f32; 4] {
        match self {
            Self::Yolov5 => [
                (2.0 * sigmoid(t[0]) - 0.5 + gx) * stride,
                (2.0 * sigmoid(t[1]) - 0.5 + gy) * stride,
                (2.0 * sigmoid(t[2])).powi(2) * anchor[0],
                (2.0 * sigmoid(t[3])).powi(2) * anchor[1],
            ],
            Self::Darknet { scale_x_y: s } => {
                let off = (s - 1.0) / 2.0;
                [
                    (s * sigmoid(t[0]) - off + gx) * stride,
                    (s * sigmoid(t[1]) - off + gy) * stride,
                    t[2].min(MAX_EXP).exp() * anchor[0],
                    t[3].min(MAX_EXP).exp() * anchor[1],
                ]
            }
        }
    }
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// Decodes one level's map given as row-major `[B, A * no, H, W]` values with the default
/// ([`LevelDecode::Yolov5`]) boxes; see [`decode_level_with`].
pub fn decode_level(
    data: &[f32],
    dims: [usize; 4],
    stride: usize,
    anchors: &[[f32; 2]; 3],
    num_classes: usize,
    conf: f32,
    out: &mut [Vec<Detection>],
) {
    decode_level_with(
        data,
        dims,
        stride,
        anchors,
        num_classes,
        LevelDecode::Yolov5,
        conf,
        out,
    )
}

/// Decodes one level's map given as row-major `[B, A * no, H, W]` values with the boxes of
/// `how`. Pushes per image the candidates whose score `obj * cls` is at least `conf`.
#[allow(clippy::too_many_arguments)]
pub fn decode_level_with(
    data: &[f32],
    dims: [usize; 4],
    stride: usize,
    anchors: &[[f32; 2]; 3],
    num_classes: usize,
    how: LevelDecode,
    conf: f32,
    out: &mut [Vec<Detection>],
) {
    let [b, c, h, w] = dims;
    let no = 5 + num_classes;
    let na = c / no;
    assert_eq!(
        na * no,
        c,
        "head map has {c} channels, not a multiple of {no}"
    );
    let hw = h * w;
    let s = stride as f32;
    for bi in 0..b {
        for (a, anchor) in anchors.iter().enumerate().take(na) {
            let base = (bi * c + a * no) * hw;
            let field = |k: usize, cell: usize| data[base + k * hw + cell];
            for cell in 0..hw {
                let obj = sigmoid(field(4, cell));
                if obj < conf {
                    continue;
                }
                let (mut best, mut best_p) = (0, 0.0f32);
                for k in 0..num_classes {
                    let p = sigmoid(field(5 + k, cell));
                    if p > best_p {
                        (best, best_p) = (k, p);
                    }
                }
                let score = obj * best_p;
                if score < conf {
                    continue;
                }
                let (gy, gx) = ((cell / w) as f32, (cell % w) as f32);
                let t = [
                    field(0, cell),
                    field(1, cell),
                    field(2, cell),
                    field(3, cell),
                ];
                let [cx, cy, bw, bh] = how.cxcywh(t, gx, gy, s, *anchor);
                out[bi].push(Detection {
                    bbox: [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
                    score,
                    class: best,
                });
            }
        }
    }
}

/// Decodes all levels of a forward pass with the default ([`LevelDecode::Yolov5`]) boxes.
/// Returns one candidate list per image.
pub fn decode(maps: Vec<Tensor<4>>, spec: &HeadSpec, conf: f32) -> Vec<Vec<Detection>> {
    let how = vec![LevelDecode::Yolov5; maps.len()];
    decode_with(maps, spec, &how, conf)
}

/// Decodes all levels of a forward pass, level `i` with `how[i]` (one entry per map, from
/// [`LevelDecode::per_level`] of the model's config). Returns one candidate list per image.
pub fn decode_with(
    maps: Vec<Tensor<4>>,
    spec: &HeadSpec,
    how: &[LevelDecode],
    conf: f32,
) -> Vec<Vec<Detection>> {
    let batch = maps.first().map_or(0, |m| m.dims()[0]);
    let mut out = vec![Vec::new(); batch];
    for (i, m) in maps.into_iter().enumerate() {
        let dims = m.dims();
        let data: Vec<f32> = m.into_data().try_into_vec_as::<f32>().expect("f32 map");
        decode_level_with(
            &data,
            dims,
            spec.strides[i],
            &spec.anchors[i],
            spec.num_classes,
            how[i],
            conf,
            &mut out,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logit(p: f32) -> f32 {
        (p / (1.0 - p)).ln()
    }

    /// A hand-built 2x2 map, 1 class, 3 anchors: one confident cell with chosen offsets.
    #[test]
    fn hand_built_map_decodes_to_the_closed_form() {
        let device = Device::default();
        let (h, w, no) = (2, 2, 6);
        let mut v = vec![-20.0f32; 3 * no * h * w]; // every objectness ~0
        let hw = h * w;
        let cell = w; // gy = 1, gx = 0
        let a = 1; // second anchor
        let set = |v: &mut Vec<f32>, k: usize, val: f32| v[(a * no + k) * hw + cell] = val;
        set(&mut v, 0, logit(0.75)); // 2*0.75 - 0.5 = 1.0 -> cx = (1 + 0) * 8
        set(&mut v, 1, 0.0); // 2*0.5 - 0.5 = 0.5 -> cy = (0.5 + 1) * 8
        set(&mut v, 2, 0.0); // (2*0.5)^2 = 1 -> w = anchor_w
        set(&mut v, 3, logit(0.75)); // (1.5)^2 = 2.25 -> h = 2.25 * anchor_h
        set(&mut v, 4, logit(0.9));
        set(&mut v, 5, logit(0.8));
        let map = Tensor::<4>::from_data(TensorData::new(v, [1, 3 * no, h, w]), &device);
        let spec = HeadSpec {
            strides: vec![8],
            anchors: vec![[[4.0, 4.0], [10.0, 20.0], [30.0, 30.0]]],
            num_classes: 1,
        };
        let dets = decode(vec![map], &spec, 0.25);
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].len(), 1, "{:?}", dets[0]);
        let d = dets[0][0];
        let (cx, cy, bw, bh) = (8.0, 12.0, 10.0, 45.0);
        let want = [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0];
        for k in 0..4 {
            assert!(
                (d.bbox[k] - want[k]).abs() < 1e-4,
                "{:?} vs {want:?}",
                d.bbox
            );
        }
        assert!((d.score - 0.72).abs() < 1e-5);
        assert_eq!(d.class, 0);
    }

    /// darknet's `[yolo]` box: `(s sigmoid - (s - 1) / 2 + g) * stride`, `exp(t) * anchor`.
    #[test]
    fn darknet_boxes_follow_its_closed_form() {
        let how = LevelDecode::Darknet { scale_x_y: 1.2 };
        let t = [logit(0.75), 0.0, 0.5f32.ln(), 0.0];
        let b = how.cxcywh(t, 3.0, 1.0, 16.0, [10.0, 20.0]);
        let want = [
            (1.2 * 0.75 - 0.1 + 3.0) * 16.0,
            (1.2 * 0.5 - 0.1 + 1.0) * 16.0,
            5.0,
            20.0,
        ];
        for k in 0..4 {
            assert!((b[k] - want[k]).abs() < 1e-4, "{b:?} vs {want:?}");
        }
        // scale_x_y = 1 is the plain sigmoid centre; a wild size logit stays finite.
        let b = LevelDecode::Darknet { scale_x_y: 1.0 }.cxcywh(
            [0.0, 0.0, 1e4, -1e4],
            0.0,
            0.0,
            8.0,
            [1.0, 1.0],
        );
        assert_eq!(b[0], 4.0);
        assert!(b[2].is_finite() && b[2] > 1e8 && b[3] == 0.0, "{b:?}");
        // The default decoding is unchanged by the option.
        let y = LevelDecode::Yolov5.cxcywh(t, 3.0, 1.0, 16.0, [10.0, 20.0]);
        assert!((y[0] - (2.0 * 0.75 - 0.5 + 3.0) * 16.0).abs() < 1e-4);
        assert!((y[2] - (2.0 * sigmoid(t[2])).powi(2) * 10.0).abs() < 1e-4);
    }

    #[test]
    fn per_level_reads_the_config() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/yolov4.toml");
        let mut cfg = ModelConfig::from_file(path).unwrap();
        assert_eq!(LevelDecode::per_level(&cfg), vec![LevelDecode::Yolov5; 3]);
        cfg.decode = DecodeKind::Darknet;
        assert_eq!(
            LevelDecode::per_level(&cfg),
            vec![LevelDecode::Darknet { scale_x_y: 1.0 }; 3]
        );
        cfg.scale_x_y = vec![1.2, 1.1, 1.05];
        assert_eq!(
            LevelDecode::per_level(&cfg)[2],
            LevelDecode::Darknet { scale_x_y: 1.05 }
        );
    }

    #[test]
    fn best_class_and_batch_index() {
        let (h, w, no) = (1, 1, 7);
        let mut v = vec![-20.0f32; 2 * 3 * no];
        // Image 1, anchor 0: classes p = (0.3, 0.9).
        let base = 3 * no;
        v[base + 4] = logit(0.99);
        v[base + 5] = logit(0.3);
        v[base + 6] = logit(0.9);
        let mut out = vec![vec![]; 2];
        decode_level(
            &v,
            [2, 3 * no, h, w],
            32,
            &[[1.0, 1.0]; 3],
            2,
            0.5,
            &mut out,
        );
        assert!(out[0].is_empty());
        assert_eq!(out[1].len(), 1);
        assert_eq!(out[1][0].class, 1);
    }
}
