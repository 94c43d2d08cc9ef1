//! Raw head maps -> boxes. YOLOv4's scaled-sigmoid centre (scale_x_y = 2, so a centre can
//! reach the neighbouring cells that the loss assigns) and YOLOv5/v7's bounded size
//! `(2 sigmoid)^2 * anchor` (at most 4x the anchor, the loss's matching ratio):
//!
//! `cx = (2 sigmoid(tx) - 0.5 + gx) * stride`, `w = (2 sigmoid(tw))^2 * anchor_w`.
//!
//! Decoding runs on the host: objectness is tested first, so the vast majority of cells
//! (background) cost one sigmoid.

use burn::prelude::*;

use crate::detector::HeadSpec;

pub use citrus_core::Detection;

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// Decodes one level's map given as row-major `[B, A * no, H, W]` values.
/// Returns per image the candidates whose score `obj * cls` is at least `conf`.
pub fn decode_level(
    data: &[f32],
    dims: [usize; 4],
    stride: usize,
    anchors: &[[f32; 2]; 3],
    num_classes: usize,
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
                let cx = (2.0 * sigmoid(field(0, cell)) - 0.5 + gx) * s;
                let cy = (2.0 * sigmoid(field(1, cell)) - 0.5 + gy) * s;
                let bw = (2.0 * sigmoid(field(2, cell))).powi(2) * anchor[0];
                let bh = (2.0 * sigmoid(field(3, cell))).powi(2) * anchor[1];
                out[bi].push(Detection {
                    bbox: [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
                    score,
                    class: best,
                });
            }
        }
    }
}

/// Decodes all levels of a forward pass. Returns one candidate list per image.
pub fn decode(maps: Vec<Tensor<4>>, spec: &HeadSpec, conf: f32) -> Vec<Vec<Detection>> {
    let batch = maps.first().map_or(0, |m| m.dims()[0]);
    let mut out = vec![Vec::new(); batch];
    for (i, m) in maps.into_iter().enumerate() {
        let dims = m.dims();
        let data: Vec<f32> = m.into_data().try_into_vec_as::<f32>().expect("f32 map");
        decode_level(
            &data,
            dims,
            spec.strides[i],
            &spec.anchors[i],
            spec.num_classes,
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
        let cell = 1 * w + 0; // gy = 1, gx = 0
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
