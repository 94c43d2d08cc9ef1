//! Box geometry: boxes are `[x1, y1, x2, y2]` (xyxy) unless a name says xywh (centre, size).
//! Generic over `f32` (the detector) and `f64` (the robot, the metrics).
//!
//! COCO's crowd IoU (intersection over the detection's area for `iscrowd` ground truth) stays
//! in `citrus_metrics::coco`, beside the rest of pycocotools' semantics.

use std::ops::{Add, Div, Mul, Sub};

use serde::{Deserialize, Serialize};

/// One detection: box `[x1, y1, x2, y2]` in pixels (the model's input, or the original image
/// once mapped back), score `obj * p(class)`, class index.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// xyxy box, pixels.
    pub bbox: [f32; 4],
    /// `obj * p(class)` in 0..=1.
    pub score: f32,
    /// Class index.
    pub class: usize,
}

/// A box coordinate type: `f32` or `f64`.
pub trait Coord:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
{
    /// Zero.
    const ZERO: Self;
    /// Two.
    const TWO: Self;
    /// The larger of two values (IEEE `max`: a NaN loses).
    fn max_c(self, o: Self) -> Self;
    /// The smaller of two values.
    fn min_c(self, o: Self) -> Self;
}

macro_rules! coord {
    ($t:ty) => {
        impl Coord for $t {
            const ZERO: Self = 0.0;
            const TWO: Self = 2.0;
            fn max_c(self, o: Self) -> Self {
                self.max(o)
            }
            fn min_c(self, o: Self) -> Self {
                self.min(o)
            }
        }
    };
}
coord!(f32);
coord!(f64);

/// Area of an xyxy box; 0 for an empty or inverted one.
pub fn area<T: Coord>(b: &[T; 4]) -> T {
    (b[2] - b[0]).max_c(T::ZERO) * (b[3] - b[1]).max_c(T::ZERO)
}

/// Area of the intersection of two xyxy boxes.
pub fn intersection<T: Coord>(a: &[T; 4], b: &[T; 4]) -> T {
    let iw = (a[2].min_c(b[2]) - a[0].max_c(b[0])).max_c(T::ZERO);
    let ih = (a[3].min_c(b[3]) - a[1].max_c(b[1])).max_c(T::ZERO);
    iw * ih
}

/// Intersection over union; 0 when the union is empty.
pub fn iou<T: Coord>(a: &[T; 4], b: &[T; 4]) -> T {
    let inter = intersection(a, b);
    let union = area(a) + area(b) - inter;
    if union > T::ZERO {
        inter / union
    } else {
        T::ZERO
    }
}

/// Intersection over union with `eps` added to the union (ultralytics' `box_iou`, used by
/// the confusion matrix so it matches ultralytics to the last digit).
pub fn iou_eps<T: Coord>(a: &[T; 4], b: &[T; 4], eps: T) -> T {
    let inter = intersection(a, b);
    inter / (area(a) + area(b) - inter + eps)
}

/// Intersection over the smaller box's area (SAHI's IOS); 0 when either box is empty.
pub fn ios<T: Coord>(a: &[T; 4], b: &[T; 4]) -> T {
    let smaller = area(a).min_c(area(b));
    if smaller > T::ZERO {
        intersection(a, b) / smaller
    } else {
        T::ZERO
    }
}

/// Smallest box holding both.
pub fn union_box<T: Coord>(a: &[T; 4], b: &[T; 4]) -> [T; 4] {
    [
        a[0].min_c(b[0]),
        a[1].min_c(b[1]),
        a[2].max_c(b[2]),
        a[3].max_c(b[3]),
    ]
}

/// The box of an image `width` wide, mirrored left-right (a horizontal flip of the image).
pub fn mirror_x<T: Coord>(b: &[T; 4], width: T) -> [T; 4] {
    [width - b[2], b[1], width - b[0], b[3]]
}

/// `[cx, cy, w, h]` -> `[x1, y1, x2, y2]`.
pub fn xywh_to_xyxy<T: Coord>(b: &[T; 4]) -> [T; 4] {
    let (hw, hh) = (b[2] / T::TWO, b[3] / T::TWO);
    [b[0] - hw, b[1] - hh, b[0] + hw, b[1] + hh]
}

/// `[x1, y1, x2, y2]` -> `[cx, cy, w, h]`.
pub fn xyxy_to_xywh<T: Coord>(b: &[T; 4]) -> [T; 4] {
    [
        (b[0] + b[2]) / T::TWO,
        (b[1] + b[3]) / T::TWO,
        b[2] - b[0],
        b[3] - b[1],
    ]
}

/// The box clipped to `[0, w] x [0, h]`.
pub fn clip<T: Coord>(b: &[T; 4], w: T, h: T) -> [T; 4] {
    let c = |v: T, hi: T| v.max_c(T::ZERO).min_c(hi);
    [c(b[0], w), c(b[1], h), c(b[2], w), c(b[3], h)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_x_closed_form_and_involution() {
        let b = [10.0f32, 5.0, 30.0, 25.0];
        assert_eq!(mirror_x(&b, 100.0), [70.0, 5.0, 90.0, 25.0]);
        assert_eq!(mirror_x(&mirror_x(&b, 100.0), 100.0), b);
        assert_eq!(area(&mirror_x(&b, 100.0)), area(&b));
    }

    #[test]
    fn iou_closed_form() {
        let (a, b) = ([0.0f32, 0.0, 10.0, 10.0], [5.0f32, 0.0, 15.0, 10.0]);
        assert_eq!(iou(&a, &b), 50.0 / 150.0);
        assert_eq!(iou(&[0.0f64, 0.0, 1.0, 1.0], &[2.0, 2.0, 3.0, 3.0]), 0.0);
        assert_eq!(iou(&a, &a), 1.0);
        // Empty boxes: no union, no overlap.
        assert_eq!(iou(&[1.0f32, 1.0, 1.0, 1.0], &[1.0, 1.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn iou_eps_is_ultralytics_box_iou() {
        let v = iou_eps(&[0.0f64, 0.0, 10.0, 10.0], &[5.0, 0.0, 15.0, 10.0], 1e-7);
        assert_eq!(v, 50.0 / (150.0 + 1e-7));
    }

    #[test]
    fn ios_closed_form() {
        // A 2x2 box inside a 10x10 one: IoS 1, IoU 4/100.
        let (small, big) = ([1.0f32, 1.0, 3.0, 3.0], [0.0f32, 0.0, 10.0, 10.0]);
        assert_eq!(ios(&small, &big), 1.0);
        assert_eq!(ios(&big, &small), 1.0);
        assert_eq!(iou(&small, &big), 0.04);
        assert_eq!(ios(&[0.0f32, 0.0, 0.0, 5.0], &big), 0.0);
    }

    #[test]
    fn conversions_round_trip() {
        let b = [2.0f64, 4.0, 10.0, 8.0];
        let c = xyxy_to_xywh(&b);
        assert_eq!(c, [6.0, 6.0, 8.0, 4.0]);
        assert_eq!(xywh_to_xyxy(&c), b);
        assert_eq!(union_box(&b, &[0.0, 5.0, 3.0, 9.0]), [0.0, 4.0, 10.0, 9.0]);
        assert_eq!(
            clip(&[-1.0f32, 2.0, 12.0, 30.0], 10.0, 20.0),
            [0.0, 2.0, 10.0, 20.0]
        );
        assert_eq!(area(&[3.0f32, 3.0, 1.0, 5.0]), 0.0);
    }
}
